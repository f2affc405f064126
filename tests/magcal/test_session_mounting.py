"""Any mounting: gravity at the first still says how the board lies; the quarter-turn map that makes it level."""

import numpy as np
import pytest

from devices import open_board
from magcal.session import GuidedSession, SessionOptions, virtual_hand_for
from magcal.session.mounting import mag_turns_with_gyro, mount_from_gravity

G = 9.81


@pytest.mark.parametrize("down, text", [((0, 0, 1), "lies face up"), ((0, 0, -1), "lies face down"),
                                        ((0, 1, 0), "lies on its right edge"), ((0, -1, 0), "lies on its left edge"),
                                        ((1, 0, 0), "stands on its front edge"),
                                        ((-1, 0, 0), "stands on its back edge")])
def test_every_face_is_turned_to_level_by_a_proper_quarter_turn_map(down, text):
    tilt = np.radians(8.0)  # held by hand, a little off the face
    down = np.asarray(down, float)
    other = np.roll(down, 1)
    d = np.cos(tilt) * down + np.sin(tilt) * other
    mount = mount_from_gravity(-G * d)
    assert mount.description == text and abs(mount.off_axis_deg - 8.0) < 1e-6
    r = mount.matrix
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r @ down, (0, 0, 1))


def test_gravity_between_the_axes_gives_no_mount():
    assert mount_from_gravity(-G * np.array([0.0, np.sin(0.7), np.cos(0.7)])) is None  # 40 degrees off


def test_a_mirrored_magnetometer_turns_with_the_gyro():
    yaw = np.linspace(0, 360, 200)
    az = -yaw + 30.0                       # clockwise turn: the field turns anticlockwise
    mx, my = 20 * np.cos(np.radians(az)) + 35.0, 20 * np.sin(np.radians(az)) - 10.0  # hard iron beyond the field
    assert mag_turns_with_gyro(yaw, mx, my) is False
    assert mag_turns_with_gyro(yaw, mx, -my) is True
    assert mag_turns_with_gyro(yaw[:30], mx[:30], my[:30]) is None


class FaceDown:
    """A sim:// board lying face down, whose driver cannot turn its axes (as a magcal-protocol firmware)."""

    def __init__(self, board):
        self._board = board

    def __getattr__(self, name):
        return getattr(self._board, name)

    def read_samples(self, timeout=0.5):
        flip = np.array([1.0, -1.0, -1.0])
        return [type(s)(s.t, tuple(flip * s.accel), tuple(flip * s.gyro), None if s.mag is None else
                        tuple(flip * s.mag)) for s in self._board.read_samples(timeout)]


def session_on(wrapper, tmp_path):
    """A whole guided session on a sim:// board seen through `wrapper` (a class taking the board)."""
    board = open_board("sim://?place=A&seed=2")
    try:
        return GuidedSession(wrapper(board), SessionOptions(out_dir=tmp_path, yes=True, plot=False),
                             hand=virtual_hand_for(board)).run()
    finally:
        board.close()


def test_a_board_that_cannot_turn_its_axes_exits_2_with_one_sentence(tmp_path):
    result = session_on(FaceDown, tmp_path)
    assert result.exit_code == 2
    assert result.message.startswith("The board lies face down and its driver cannot turn its axes; lay it face "
                                     "up, or open it with ")
    assert result.message.count(".") == 1 + result.message.count("...") + result.message.count(".csv")


class MirroredMagnetometer(FaceDown):
    """A sim:// board whose magnetometer y axis is reversed against the IMU's (a mirrored chip frame)."""

    def read_samples(self, timeout=0.5):
        return [type(s)(s.t, s.accel, s.gyro, None if s.mag is None else (s.mag[0], -s.mag[1], s.mag[2]))
                for s in self._board.read_samples(timeout)]


def test_a_mirrored_magnetometer_exits_2_naming_the_per_sensor_map(tmp_path):
    result = session_on(MirroredMagnetometer, tmp_path)
    assert result.exit_code == 2
    assert "mirrored against the IMU's; open the board with axes=imu:x,y,z;mag:x,-y,z (relative to the map in " \
           "use)" in result.message
