"""What a session tells its user: the truth after a commit, the tilted circle's tilt, step numbers that never
repeat, the block to approve on a 40-column terminal, and the help texts' word on SIGTERM."""

import io
import re
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from devices import open_board
from devices.errors import DeviceDisconnected
from magcal.calibration import Calibration
from magcal.cli import cli
from magcal.cli_calibrate import TerminalView, offsets_lines
from magcal.session import GuidedSession, Progress, SessionOptions, virtual_hand_for
from magcal.session.hand import GOOD_TURN, SimulatedHand
from magcal.session.machine import MIN_TILTED_DEG, TILTED_TURN_DEG


class GoneAfterTheWrite:
    """A sim board whose cable is pulled once the calibration was committed (during the verify stream)."""

    def __init__(self, board):
        self.board = board
        self.committed = False

    def __getattr__(self, name):
        return getattr(self.board, name)

    def commit(self):
        self.board.commit()
        self.committed = True

    def read_samples(self, timeout=0.5):
        if self.committed:
            raise DeviceDisconnected("the port vanished")
        return self.board.read_samples(timeout)


@pytest.mark.slow
def test_a_board_gone_while_verifying_is_told_that_the_new_calibration_is_in_force(tmp_path):
    sim = open_board("sim://?seed=6")
    result = GuidedSession(GoneAfterTheWrite(sim), SessionOptions(out_dir=tmp_path, yes=True, plot=False,
                                                                  earth_field=None, address="sim://?seed=6"),
                           hand=virtual_hand_for(sim)).run()
    assert result.exit_code == 3
    message = result.message
    assert "went away" in message and "this happened after the write" in message
    assert "the new calibration is committed" in message and "in force" in message
    assert result.write["backup"] in message and "magcal restore" in message
    assert "nothing half-written" not in message and "nothing was written" not in message
    sim.close()


@pytest.mark.slow
def test_ctrl_c_while_verifying_says_the_new_calibration_is_in_force_and_where_the_backup_is(tmp_path):
    sim = open_board("sim://?seed=6")

    def ctrl_c_in_verify(event):
        if isinstance(event, Progress) and event.step == "verify":
            raise KeyboardInterrupt

    result = GuidedSession(sim, SessionOptions(out_dir=tmp_path, yes=True, plot=False), listener=ctrl_c_in_verify,
                           hand=virtual_hand_for(sim)).run()
    assert result.exit_code == 130 and result.interrupted
    assert result.message.startswith("Interrupted after the write; the new calibration is committed")
    assert result.write["backup"] in result.message
    assert sim.firmware.stored_record() is not None
    sim.close()


class ShallowTilt(SimulatedHand):
    """A user who tips the board up only `roll` degrees for the tilted circle (30 was asked)."""

    def __init__(self, virtual_hand, roll):
        super().__init__(virtual_hand)
        self.roll = roll

    def __call__(self, prompt):
        if prompt.action == "tilted_turn":
            self._do("tilt", roll=self.roll, pitch=0.0, seconds=1.5)
            self._tilted = True
            self._do("turn", **GOOD_TURN)
            return
        super().__call__(prompt)


def test_the_rule_for_the_tilt_comes_from_the_geometry():
    # the vertical hard iron's uncertainty grows as 1/sin(tilt): at most twice the asked 30° circle's
    assert np.isclose(np.sin(np.radians(MIN_TILTED_DEG)), np.sin(np.radians(TILTED_TURN_DEG)) / 2)
    assert 14.0 < MIN_TILTED_DEG < 15.0


@pytest.mark.slow
def test_a_circle_tipped_up_4_degrees_leaves_the_vertical_undetermined_and_steps_never_repeat(tmp_path):
    board = open_board("sim://?seed=3")
    out = io.StringIO()
    view = TerminalView(out, live=False)
    result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False), listener=view,
                           hand=ShallowTilt(board.hand, roll=4.0)).run()
    board.close()
    assert result.exit_code == 0, result.message
    assert result.steps["tilted_turn"]["vertical"] == "undetermined"
    assert result.steps["tilted_turn"]["tilt_median_deg"] < 8.0
    warned = [w for w in result.warnings if w["kind"] == "tilt_short"]
    assert len(warned) == 1 and warned[0]["text"].startswith("Vertical undetermined")
    assert "1/sin(tilt)" in warned[0]["text"] and "30° was asked" in warned[0]["text"]
    quality = result.fit.quality
    assert quality.get("vertical_undetermined") == 1.0 and "vertical_from_tilted_circle" not in quality
    headers = [line.split()[1] for line in out.getvalue().splitlines() if line.startswith("Step ")]
    assert headers == ["1/8", "2/8", "3/8", "4/8", "4.1/8", "4.2/8", "5/8", "6/8", "7/8", "8/8"], headers


def _fit(**cal):
    values = dict(hard_iron=[-123.45, 67.89, -250.5], soft_iron=[[1.0234, -0.0123, 0.0045], [-0.0123, 0.9876, 0.0],
                                                                 [0.0045, 0.0, 1.0011]],
                  deviation=[0.51, -1.23, 0.0, 2.5, -0.75], field_uT=48.5, dip_deg=60.0, heading_mode="tilt",
                  method="joint")
    values.update(cal)
    return SimpleNamespace(calibration=Calibration(**values))


@pytest.mark.parametrize("width", [40, 50, 59])
def test_the_block_to_approve_never_breaks_a_number_on_a_narrow_terminal(width):
    fit = _fit()
    lines = offsets_lines(fit, width)
    assert all(len(line) <= width for line in lines), [len(line) for line in lines]
    numbers = re.findall(r"-?\d+\.\d+", " ".join(lines))
    wide = re.findall(r"-?\d+\.\d+", " ".join(offsets_lines(fit, 80)))
    assert numbers == wide   # every number is there, whole, in the same order
    assert "hard iron" in " ".join(lines) and "soft iron" in " ".join(lines)


@pytest.mark.parametrize("command", ["calibrate", "flash", "restore"])
def test_the_help_of_every_writing_command_says_what_sigterm_does(command):
    result = CliRunner().invoke(cli, [command, "--help"])
    assert result.exit_code == 0
    text = " ".join(result.output.split())
    assert "SIGTERM" in text and "exit 130" in text
