"""The exit-code contract: the README's table is magcal.exit_codes.CONTRACT,
and each command, run into each situation that can happen to it, ends with that situation's code.

Situations that need a real cause get one (a missing serial port, a malformed file, a refused write, Ctrl-C while
streaming); a crash, Ctrl-C and a closed pipe in commands that have no natural place for them are raised inside the
command's own callback, which is where the group's one mapping applies.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from magcal.cli import cli
from magcal.exit_codes import CODES, CONTRACT, ExitCode, readme_table

from tests.magcal.test_writeback import cal_a

REPO = Path(__file__).resolve().parents[2]
NO_PORT = "/dev/ttyNOSUCH9"


def test_the_readme_table_is_the_contract():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("### Exit codes", 1)[1]
    table = "\n".join(line for line in section.split("\n\n")[2].splitlines())
    assert table == readme_table()
    assert len({code for _, _, code in CONTRACT}) == len(ExitCode)  # every code is in the table


@pytest.fixture(scope="module")
def files(short_turn_files):
    """Inputs every case can use: a short simulated turn and its fit (tests/conftest.py), a still recording,
    calibrations, broken files."""
    d = short_turn_files
    n = 400  # a board that never turns: no calibration can come of it
    t = np.arange(n) / 100.0
    rows = ["t,ax,ay,az,gx,gy,gz,mx,my,mz"] + [f"{ti:.2f},0,0,-9.81,0,0,0,20,0,40" for ti in t]
    (d / "still.csv").write_text("\n".join(rows) + "\n")
    (d / "broken.csv").write_text("t,ax\n1,2\n")
    (d / "broken.json").write_text("{")
    cal_a().save(d / "cal.json")
    cal_a(hard_iron=[900, -900, 900]).save(d / "huge.json")
    return d


def run(*args, input=None):
    return CliRunner().invoke(cli, [str(a) for a in args], input=input, prog_name="magcal", env={"CI": None})


# command -> situation key (or key:variant) -> function(inputs folder, scratch folder) -> argv
CASES = {
    "simulate": {
        "ok": lambda i, o: ["simulate", "-o", o / "s.csv", "--still-time", "1", "--turn-time", "6"],
        "usage": lambda i, o: ["simulate", "-o", o / "s.csv", "--place", "Z"],
        "output": lambda i, o: ["simulate", "-o", "/dev/null"],
        "output:folder": lambda i, o: ["simulate", "-o", o / "no" / "such.csv"],
    },
    "fit": {
        "ok": lambda i, o: ["fit", i / "turn.csv", "--method", "conventional", "-o", o / "c.json"],
        "refused": lambda i, o: ["fit", i / "still.csv", "--method", "conventional"],
        "usage": lambda i, o: ["fit", i / "broken.csv"],
        "usage:missing": lambda i, o: ["fit", o / "none.csv"],
        "output": lambda i, o: ["fit", i / "turn.csv", "--headings", i / "turn.csv"],
        "output:device": lambda i, o: ["fit", i / "turn.csv", "-o", "/dev/full"],
    },
    "heading": {
        "ok": lambda i, o: ["heading", i / "turn.csv", "-c", i / "fit.json", "-o", o / "h.csv"],
        "usage": lambda i, o: ["heading", i / "turn.csv", "-c", i / "broken.json"],
        "output": lambda i, o: ["heading", i / "turn.csv", "-c", i / "cal.json", "-o", i / "cal.json"],
    },
    "compare": {
        "usage": lambda i, o: ["compare", i / "broken.csv"],
    },
    "convert": {
        "ok": lambda i, o: ["convert", i / "turn.csv", "-o", o / "copy.csv"],
        "usage": lambda i, o: ["convert", i / "broken.csv", "-o", o / "copy.csv"],
        "output": lambda i, o: ["convert", i / "turn.csv", "-o", i / "turn.csv"],
    },
    "evaluate": {
        "usage": lambda i, o: ["evaluate", "--seeds", "0"],
    },
    "export": {
        "ok": lambda i, o: ["export", i / "cal.json", "--format", "c", "-o", o / "cal.h"],
        "refused": lambda i, o: ["export", i / "huge.json", "--format", "ardupilot"],
        "usage": lambda i, o: ["export", i / "broken.json", "--format", "c"],
        "output": lambda i, o: ["export", i / "cal.json", "--format", "c", "-o", i / "cal.json"],
    },
    "plot": {
        "usage": lambda i, o: ["plot", i / "turn.csv", "-o", o / "p.png", "--methods", "magic"],
    },
    "calibrate": {
        "refused": lambda i, o: ["calibrate", "sim://?seed=2", "--yes", "--out", o, "--sim-hand",
                                 "degrees=200;degrees=200;degrees=200"],
        "usage": lambda i, o: ["calibrate", "sim://?foo=1", "--yes", "--out", o],
        "output": lambda i, o: ["calibrate", "sim://", "--yes", "--out", i / "cal.json"],
        "device": lambda i, o: ["calibrate", NO_PORT, "--yes", "--out", o],
        "interrupted": lambda i, o: ["calibrate", "sim://?seed=3", "--yes", "--out", o],
    },
    "devices": {
        "ok": lambda i, o: ["devices", "--json"],
    },
    "stream": {
        "ok": lambda i, o: ["stream", "sim://", "--duration", "0.2"],
        "usage": lambda i, o: ["stream", "sim://?foo=1"],
        "device": lambda i, o: ["stream", NO_PORT],
        "interrupted": lambda i, o: ["stream", "sim://"],
    },
    "record": {
        "ok": lambda i, o: ["record", "sim://", "-o", o / "r.csv", "--duration", "0.2"],
        "usage": lambda i, o: ["record", "sim://?foo=1", "-o", o / "r.csv"],
        "output": lambda i, o: ["record", "sim://", "-o", "/dev/null", "--duration", "0.2"],
        "device": lambda i, o: ["record", NO_PORT, "-o", o / "r.csv"],
        "interrupted": lambda i, o: ["record", "sim://", "-o", o / "r.csv"],
    },
    "read": {
        "ok": lambda i, o: ["read", "sim://", "-o", o / "held.json"],
        "usage": lambda i, o: ["read", "sim://?foo=1"],
        "output": lambda i, o: ["read", "sim://", "-o", "/dev/null"],
        "device": lambda i, o: ["read", NO_PORT],
    },
    "flash": {
        "ok": lambda i, o: ["flash", i / "cal.json", "sim://", "--yes", "--backup-dir", o],
        "refused": lambda i, o: ["flash", i / "huge.json", "sim://", "--yes", "--backup-dir", o],
        "usage": lambda i, o: ["flash", i / "cal.json", "sim://?foo=1", "--yes", "--backup-dir", o],
        "usage:file": lambda i, o: ["flash", i / "broken.json", "sim://", "--yes", "--backup-dir", o],
        "output": lambda i, o: ["flash", i / "cal.json", "sim://", "--yes", "--backup-dir", i / "cal.json"],
        "device": lambda i, o: ["flash", i / "cal.json", NO_PORT, "--yes", "--backup-dir", o],
        "no_terminal": lambda i, o: ["flash", i / "cal.json", "sim://", "--backup-dir", o],
        "declined": lambda i, o: ["flash", i / "cal.json", "sim://", "--backup-dir", o],
    },
    "restore": {
        "ok": lambda i, o: ["restore", _copy(i / "cal.json", o), "sim://", "--yes"],
        "refused": lambda i, o: ["restore", _copy(i / "huge.json", o), "sim://", "--yes"],
        "usage": lambda i, o: ["restore", _copy(i / "cal.json", o), "sim://?foo=1", "--yes"],
        "usage:file": lambda i, o: ["restore", i / "broken.json", "sim://", "--yes"],
        "device": lambda i, o: ["restore", _copy(i / "cal.json", o), NO_PORT, "--yes"],
        "no_terminal": lambda i, o: ["restore", _copy(i / "cal.json", o), "sim://"],
        "declined": lambda i, o: ["restore", _copy(i / "cal.json", o), "sim://"],
    },
}
# Whole guided sessions take seconds each, so these run once, in the calibrate tests named here.
ELSEWHERE = {
    ("calibrate", "ok"): "test_calibrate_cli.py::test_unattended_sim_session_with_json",
    ("calibrate", "declined"): "test_calibrate_cli.py::test_confirm_yes_writes_and_no_does_not",
    ("calibrate", "no_terminal"):
        "test_calibrate_cli.py::test_end_of_input_at_the_question_asks_for_yes_and_writes_nothing",
}
# What the user types at the confirmation question in each situation (end of input is "no terminal").
ANSWERS = {"no_terminal": "", "declined": "n\n"}
# Words the one error line must carry in each situation.
MESSAGES = {"no_terminal": "pass --yes", "declined": "declined"}
# Arguments that get each command past click's parsing into its callback.
CALLABLE = {"simulate": ["-o", "x.csv"], "fit": ["x.csv"], "heading": ["x.csv", "-c", "c.json"], "compare": ["x.csv"],
            "convert": ["x.csv", "-o", "y.csv"], "evaluate": [], "export": ["c.json", "--format", "c"],
            "plot": ["x.csv", "-o", "p.png"],
            "calibrate": ["sim://"], "devices": [], "stream": ["sim://"], "record": ["sim://", "-o", "x.csv"],
            "read": ["sim://"], "flash": ["c.json", "sim://"], "restore": ["c.json", "sim://"]}


def _copy(path, folder):
    target = Path(folder) / path.name
    target.write_bytes(path.read_bytes())
    return target


def _interrupt_streaming(monkeypatch):
    """Ctrl-C arrives while the simulated board is streaming (after a few reads)."""
    from devices.simulated.board import SimulatedBoard

    real = SimulatedBoard.read_samples
    calls = {"n": 0}

    def read_samples(self, timeout=0.5):
        calls["n"] += 1
        if calls["n"] > 30:
            raise KeyboardInterrupt
        return real(self, timeout)

    monkeypatch.setattr(SimulatedBoard, "read_samples", read_samples)


@pytest.mark.parametrize("command, case", [(c, k) for c, cases in CASES.items() for k in cases])
def test_each_command_in_each_situation(command, case, files, tmp_path, monkeypatch):
    situation = case.split(":")[0]
    if situation == "interrupted":
        _interrupt_streaming(monkeypatch)
    result = run(*CASES[command][case](files, tmp_path), input=ANSWERS.get(situation))
    assert result.exit_code == CODES[situation], (result.exit_code, result.output)
    assert "Traceback" not in result.output
    if situation == "interrupted":  # record and stream end with their summary, which says so
        assert "interrupted" in result.output.lower()
    elif situation != "ok":  # one sentence: magcal's own, or click's for an option it parses itself
        errors = [line for line in result.stderr.splitlines() if line.startswith(("magcal: ", "Error: "))]
        assert len(errors) == 1, result.stderr
        assert MESSAGES.get(situation, "") in errors[0]


def test_the_cases_cover_every_row_of_the_table_and_every_command():
    assert set(CASES) == set(CALLABLE) == set(cli.list_commands(None))
    covered = {case.split(":")[0] for cases in CASES.values() for case in cases}
    for (command, situation), test in ELSEWHERE.items():
        module, name = test.split("::")
        assert f"def {name}(" in (Path(__file__).parent / module).read_text(encoding="utf-8")
        assert situation not in CASES[command]
    covered |= {"crash", "broken_pipe"}  # every command, below
    assert covered == set(CODES)


@pytest.mark.parametrize("command", cli.list_commands(None))
@pytest.mark.parametrize("raised, situation", [(RuntimeError("boom"), "crash"), (KeyboardInterrupt(), "interrupted"),
                                               (BrokenPipeError(32, "Broken pipe"), "broken_pipe")])
def test_every_command_maps_a_crash_ctrl_c_and_a_closed_pipe(command, raised, situation, monkeypatch):
    def callback(*args, **kwargs):
        raise raised

    monkeypatch.setattr(cli.get_command(None, command), "callback", callback)
    result = run(command, *CALLABLE[command])
    assert result.exit_code == CODES[situation], result.output
    if situation == "crash":
        assert result.stderr.count("\n") == 1
        assert "unexpected error (RuntimeError: boom)" in result.stderr and "bug" in result.stderr
        assert "magcal --debug" in result.stderr
        debug = run("--debug", command, *CALLABLE[command])  # --debug shows the traceback: the exception is not caught
        assert isinstance(debug.exception, RuntimeError)
    if situation == "broken_pipe":
        assert result.stderr == ""


def test_a_closed_pipe_in_a_real_shell_pipeline_is_quiet():
    """`magcal stream sim:// --json | head -1`: exit 141, like any tool killed by SIGPIPE, and nothing on stderr."""
    proc = subprocess.Popen([sys.executable, "-m", "magcal", "stream", "sim://", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    first = proc.stdout.readline()
    proc.stdout.close()
    try:
        code = proc.wait(timeout=60)
    finally:
        proc.kill()
    assert json.loads(first)["t"] == 0.0
    assert code == ExitCode.BROKEN_PIPE and proc.stderr.read() == b""


def test_record_keeps_the_rows_when_interrupted(files, tmp_path, monkeypatch):
    from magcal.recording import read_recording

    _interrupt_streaming(monkeypatch)
    result = run("record", "sim://", "-o", tmp_path / "r.csv")
    assert result.exit_code == 130 and len(read_recording(tmp_path / "r.csv")) > 0


def test_under_ci_no_command_asks(files, tmp_path):
    for args in (["flash", files / "cal.json", "sim://", "--backup-dir", tmp_path],
                 ["restore", _copy(files / "cal.json", tmp_path), "sim://"]):
        result = CliRunner().invoke(cli, [str(a) for a in args], env={"CI": "true"}, input="y\n")
        assert result.exit_code == 2 and "CI is set" in result.stderr and "pass --yes" in result.stderr
