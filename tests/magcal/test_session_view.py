"""The terminal view of `magcal calibrate` and the smaller defects found on real boards, each with its test."""

import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest
from click.testing import CliRunner

from devices import open_board
from tests.doubles.motioncal_board import FakeMotionCalBoard
from devices.simulated.board import RecordingSource
from devices.simulated.simulate import simulate
from magcal.calibration import Calibration
from magcal.cli import cli
from magcal.cli_calibrate import describe_calibration, progress_lines
from magcal.errors import BoardError
from magcal.session import GuidedSession, Progress, SessionOptions, virtual_hand_for


def calibrate(*args):
    return CliRunner().invoke(cli, ["calibrate", *map(str, args)], prog_name="magcal")


@pytest.mark.slow
def test_step_6_is_shown_with_yes_and_the_files_are_named_after_the_board(tmp_path):
    result = calibrate("sim://?place=A&seed=1", "--yes", "--out", tmp_path, "--verify-time", "1")
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "Step 6/8  confirm\n  to write   hard iron" in out   # the offsets being written, at the confirm step
    assert "  ok confirmed by --yes\nStep 7/8  write to the board" in out
    assert "\n  verdict    " in out and "good ≤ 2°, acceptable ≤ 5°" in out
    uid = "53494d3030303031"   # the simulated board's uid, not the address it was opened by
    names = sorted(p.name for p in tmp_path.iterdir())
    assert len(names) >= 3 and all(f"-{uid}-" in name for name in names), names


def test_the_final_failure_sentence_is_printed_once(tmp_path):
    result = calibrate("sim://?place=A&seed=1", "--yes", "--out", tmp_path,
                       "--sim-hand", "rate_dps=120;rate_dps=120;rate_dps=120")
    assert result.exit_code == 1
    assert (result.stdout + result.stderr).count("No calibration was made after 3 attempts") == 1
    assert result.stderr.startswith("magcal: The turn was too fast")


def test_holds_now_an_external_calibration():
    cal = Calibration.identity()
    cal.method = "external"
    assert describe_calibration(cal).startswith("an external calibration")
    cal.method = "joint"
    assert describe_calibration(cal).startswith("a joint calibration")


def test_a_full_ring_at_yaw_340_says_how_far_the_board_turned():
    """342° of turn from yaw -1° touches all 36 ten-degree sectors; the figure beside the ring is the turn's."""
    e = Progress("turn", 20.0, yaw_deg=340.6, coverage=(True,) * 36, rate_dps=13.1, tilt_deg=2.1, mx=1.0, my=2.0,
                 swept_deg=341.6)
    for width in (100, 80, 40):
        text = "\n".join(progress_lines(e, width))
        assert "342" in text and "360/360" not in text and " 360°" not in text
        assert "340.6°" in text
        assert all(len(line) < width for line in text.splitlines())


@pytest.mark.slow
def test_a_board_frozen_at_the_confirm_prompt_is_not_called_the_wrong_firmware(tmp_path):
    board = open_board("sim://?place=A&seed=1")
    board.request_timeout = 0.05

    def freeze(fit):
        board.firmware.receive = lambda data: None   # the board stops answering while the user reads the table
        return True

    result = GuidedSession(board, SessionOptions(out_dir=tmp_path, plot=False), confirm=freeze,
                           hand=virtual_hand_for(board)).run()
    board.close()
    assert result.exit_code == BoardError.exit_code
    assert "magcal firmware" not in result.message
    assert result.message.startswith("magcal sim stopped answering after it had identified and streamed; nothing "
                                     "was written")


def test_read_on_a_motioncal_board_shows_its_imu_offsets_and_an_unknown_dip(run_cli):
    sim = simulate("A", seed=3, still_s=3.0, turn_s=5.0)
    columns = {k: sim.columns[k] for k in ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")}
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=200.0) as fake:
        result = run_cli("read", f"serial://{fake.port}?protocol=motioncal")
    assert result.exit_code == 0, result.output
    assert "dip unknown" in result.stdout and "dip 0.00" not in result.stdout
    assert "accel          0.120    -0.050     0.200 m/s²" in result.stdout
    assert "gyro           0.004    -0.002     0.001 rad/s" in result.stdout


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")
def test_the_live_view_redraws_in_place_at_40_columns(tmp_path):
    """A real terminal 40 columns wide (tmux): the turn's live lines are overwritten, not scrolled."""
    socket = f"magcal-test-{uuid.uuid4().hex[:8]}"
    command = (f"{sys.executable} -m magcal calibrate 'sim://?place=A&seed=1' --yes --verify-time 1 "
               f"--out {tmp_path}; echo EXIT=$?; sleep 60")
    tmux = ["tmux", "-L", socket]
    # COLUMNS and LINES would override the terminal's own size (shutil.get_terminal_size reads them first), and a
    # test runner may set them (pytest-xdist's workers do).
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    subprocess.run(tmux + ["new-session", "-d", "-x", "40", "-y", "30", command], check=True,
                   env={**env, "TERM": "xterm"})
    try:
        screen = ""
        deadline = time.monotonic() + 180
        while "EXIT=" not in screen and time.monotonic() < deadline:
            time.sleep(0.5)
            screen = subprocess.run(tmux + ["capture-pane", "-p", "-S", "-", "-E", "-"], capture_output=True,
                                    text=True).stdout
    finally:
        subprocess.run(tmux + ["kill-server"], capture_output=True)
    assert "EXIT=0" in screen, screen
    lines = screen.splitlines()
    # one live line per circle (the level one and the tilted one) and per still, each redrawn in place
    assert sum(1 for line in lines if line.lstrip().startswith("yaw ")) == 2, screen
    assert sum(1 for line in lines if "still  [" in line) == 3, screen
    assert all(len(line) <= 40 for line in lines)


def test_verdict_thresholds():
    from magcal.session.verdict import verdict

    assert verdict(1.5).label == "good" and verdict(3.0).label == "acceptable" and verdict(7.2).label == "poor"
    assert verdict(1.5, 2.0).label == "acceptable" and "ArduPilot" in verdict(1.5, 2.0).reason
    assert verdict(None).label == "unknown" and verdict(float("nan")).label == "unknown"
    assert "good ≤ 2°, acceptable ≤ 5°" in verdict(3.0).reason


def test_the_method_table_puts_units_in_their_own_columns():
    from magcal.cli_calibrate import fit_table
    from magcal.session import FitDone
    from magcal.session.verdict import verdict

    rows = [{"method": "joint", "est_heading_rms_deg": 3.3, "fit_residual": 2.3, "fit_residual_unit": "uT",
             "refused": False, "chosen": True, "board_can_hold": True},
            {"method": "linear", "est_heading_rms_deg": 5.1, "fit_residual": 15.33, "fit_residual_unit": "deg",
             "refused": False, "chosen": False, "board_can_hold": True},
            {"method": "ellipsoid", "est_heading_rms_deg": None, "fit_residual": None, "fit_residual_unit": None,
             "refused": True, "chosen": False, "board_can_hold": True}]
    lines = fit_table(FitDone(Calibration.identity(), "joint", "why", {}, rows, 1, verdict=verdict(3.3, 2.3)))
    header, joint, linear, ellipsoid = lines[1:5]
    unit_col = joint.index("°")
    assert linear.index("°") == unit_col and joint[unit_col - 1] == " " and joint[unit_col - 4:unit_col - 1] == "3.3"
    assert joint.split()[1:5] == ["3.3", "°", "2.30", "µT"] and linear.split()[1:5] == ["5.1", "°", "15.33", "°"]
    assert joint.index("µT") == linear.rindex("°")        # the residual's unit column lines up too
    assert "uT" not in "\n".join(lines) and lines[-1].startswith("  verdict    acceptable")
