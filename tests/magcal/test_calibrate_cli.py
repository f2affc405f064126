"""`magcal calibrate DEVICE` as a person runs it: click's runner, a real pseudo-terminal, and tmux."""

import json
import os
import re
import select
import shutil
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from magcal.calibration import Calibration
from magcal.cli import cli
from magcal.recording import read_recording

RUN_COMMAND = "import sys; from magcal.cli import main; main(['calibrate', *sys.argv[1:]])"


def calibrate(*args, input=None):
    # CI unset: under CI magcal never asks (it says to pass --yes), and these tests answer the question
    return CliRunner().invoke(cli, ["calibrate", *map(str, args)], input=input, prog_name="magcal",
                              env={"CI": None})


@pytest.mark.slow
def test_unattended_sim_session_with_json(tmp_path):
    result = calibrate("sim://?seed=1", "--yes", "--json", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)              # stdout is nothing but the JSON
    assert out["ok"] and out["written"] and out["write"]["committed"] and out["method"] == "joint"
    assert out["attempts"] == 1 and out["retries"] == []
    assert out["quality"]["est_heading_rms_deg"] < 3.0
    assert {row["method"] for row in out["methods"]} == {"joint", "ellipsoid", "sinusoidal", "linear",
                                                         "conventional"}
    assert Calibration.load(out["calibration_file"]).to_dict()["hard_iron_uT"] == out["calibration"]["hard_iron_uT"]
    assert read_recording(out["recording"]).t.size > 1500
    assert "Step 3/8  turn slowly one full circle" in result.stderr   # the live view went to stderr


def test_plain_output_shows_every_step_the_ring_and_the_summary(tmp_path):
    result = calibrate("sim://?seed=1", "--yes", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    text = result.stdout
    for n in (1, 2, 3, 4, 5, 8):
        assert f"Step {n}/8" in text
    assert "\x1b[" not in text                      # no cursor moves when the output is not a terminal
    level_turn = text[text.index("Step 3/8"):text.index("Step 4/8")]
    rings = re.findall(r"ring  \[([#.>]{36})\]", level_turn)
    assert rings and rings[-1].count("#") + rings[-1].count(">") == 36   # the ring fills completely
    assert "one more circle, the board tipped up on one edge" in text  # no --earth-field: the tilted circle
    assert "<- chosen" in text and "auto picked joint" in text
    assert re.search(r"heading follows the gyro to \d+\.\d° RMS \(board\)", text)
    assert "Calibrated with joint" in text and "recording    " in text


@pytest.mark.slow
def test_retry_guidance_then_success(tmp_path):
    result = calibrate("sim://?seed=2", "--yes", "--out", tmp_path, "--sim-hand", "rate_dps=150;")
    assert result.exit_code == 0, result.output
    assert "x  The turn was too fast" in result.stdout and "-> Turn again more slowly" in result.stdout
    assert "(attempt 2)" in result.stdout


def test_refused_after_the_retries_is_exit_1(tmp_path):
    result = calibrate("sim://?seed=2", "--yes", "--json", "--out", tmp_path, "--sim-hand",
                       "degrees=200;degrees=200;degrees=200")
    assert result.exit_code == 1
    out = json.loads(result.stdout)
    assert not out["ok"] and out["calibration"] is None and not out["written"] and len(out["retries"]) == 3
    assert "circle is incomplete" in result.stderr and "3 attempts" in result.stderr


@pytest.mark.slow
def test_confirm_yes_writes_and_no_does_not(tmp_path):
    yes = calibrate("sim://?seed=3", "--out", tmp_path / "a", input="y\n")
    assert yes.exit_code == 0 and "Write this calibration to the board?" in yes.stdout
    assert "committed to the board" in yes.stdout
    no = calibrate("sim://?seed=3", "--json", "--out", tmp_path / "b", input="n\n")
    assert no.exit_code == 4  # README "Exit codes": declined, the same code as flash and restore
    out = json.loads(no.stdout)
    assert not out["written"] and out["write"] == {"written": False, "why": "declined"}


def test_end_of_input_at_the_question_asks_for_yes_and_writes_nothing(tmp_path):
    """Nobody to answer: refused at the start, in one sentence naming --yes, before the stills and turns."""
    started = time.monotonic()
    result = calibrate("sim://?seed=3", "--json", "--out", tmp_path / "out", input="")
    assert result.exit_code == 2
    assert result.stdout == ""   # no session ran, so there is no result to print
    errors = [line for line in result.stderr.splitlines() if line.startswith("magcal: ")]
    assert len(errors) == 1 and "no terminal to confirm the write on" in errors[0] and "--yes" in errors[0]
    assert "nothing was started" in errors[0]
    assert not (tmp_path / "out").exists()   # not even the session folder
    assert time.monotonic() - started < 5.0


def test_ci_without_yes_is_refused_at_the_start_and_a_dry_run_is_not(tmp_path):
    result = CliRunner().invoke(cli, ["calibrate", "sim://?seed=3", "--out", str(tmp_path)], env={"CI": "true"},
                                input="y\n", prog_name="magcal")
    assert result.exit_code == 2 and "CI is set" in result.stderr and "--yes" in result.stderr
    assert "Step 1/8" not in result.stdout


@pytest.mark.slow
def test_dry_run_and_no_commit(tmp_path):
    dry = json.loads(calibrate("sim://?seed=4", "--yes", "--json", "--dry-run", "--out", tmp_path).stdout)
    assert dry["ok"] and not dry["written"] and dry["write"]["why"] == "dry run"
    staged = json.loads(calibrate("sim://?seed=4", "--yes", "--json", "--no-commit", "--out", tmp_path).stdout)
    assert staged["written"] and not staged["write"]["committed"]


def test_usage_and_device_errors_have_their_exit_codes(tmp_path):
    assert calibrate("sim://", "--method", "magic").exit_code == 2
    bad = calibrate("nosuch://thing", "--out", tmp_path)
    assert bad.exit_code == 2 and bad.stderr.startswith("magcal: ") and bad.stderr.count("\n") == 1
    hand = calibrate("sim://", "--sim-hand", "speed=3", "--out", tmp_path)
    assert hand.exit_code == 2 and "--sim-hand takes" in hand.stderr


@pytest.mark.slow
def test_on_a_real_pseudo_terminal_the_view_redraws_in_place(tmp_path):
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-c", RUN_COMMAND, "sim://?seed=1", "--yes", "--out", str(tmp_path)],
                            stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    os.close(master)
    assert proc.wait(timeout=30) == 0
    text = b"".join(chunks).decode("utf-8", "replace")
    assert re.search(r"\x1b\[\dF\x1b\[J", text)        # cursor up to the live block and clear it
    assert "ring  [" in text and "Calibrated with joint" in text


def _tmux(*args):
    return subprocess.run(["tmux", *args], capture_output=True, text=True, timeout=30)


def _wait_for(session, needle, seconds=60):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        screen = _tmux("capture-pane", "-p", "-t", session).stdout
        if needle in screen:
            return screen
        time.sleep(0.2)
    raise AssertionError(f"{needle!r} never appeared on the tmux screen:\n{screen}")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
def test_interactive_session_in_tmux_answering_the_confirmation(tmp_path):
    session = f"magcal-test-{os.getpid()}"
    script = tmp_path / "run.sh"
    # a person at a terminal: CI unset (under CI magcal never asks, it refuses with "pass --yes")
    script.write_text(f"unset CI; {sys.executable} -c \"{RUN_COMMAND}\" 'sim://?seed=1' --out {tmp_path}; "
                      f"echo exit=$?; sleep 30\n")
    started = _tmux("new-session", "-d", "-s", session, "-x", "130", "-y", "60", f"sh {script}")
    assert started.returncode == 0, started.stderr
    try:
        _wait_for(session, "Write this calibration to the board?")
        _tmux("send-keys", "-t", session, "y", "Enter")
        screen = _wait_for(session, "exit=")
    finally:
        _tmux("kill-session", "-t", session)
    assert "exit=0" in screen and "committed to the board" in screen
    assert "Step 8/8  verify" in screen and "heading follows the gyro" in screen
