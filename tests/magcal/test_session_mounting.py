"""Any mounting: gravity at the first still says how the board lies; the quarter-turn map that makes it level."""

import numpy as np
import pytest

from devices import open_board
from magcal.earth_field import EarthField
from magcal.session import GuidedSession, SessionOptions, SessionSettings, virtual_hand_for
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


class Seen:
    """A sim:// board seen through a wrapper that changes its samples (a chip in other axes than the driver's)."""

    def __init__(self, board):
        self._board = board

    def __getattr__(self, name):
        return getattr(self._board, name)


def session_on(wrapper, tmp_path):
    """A whole guided session on a sim:// board seen through `wrapper` (a class taking the board)."""
    board = open_board("sim://?place=A&seed=2")
    try:
        return GuidedSession(wrapper(board), SessionOptions(out_dir=tmp_path, yes=True, plot=False),
                             hand=virtual_hand_for(board)).run()
    finally:
        board.close()


FACE_DOWN = np.diag([1.0, -1.0, -1.0])   # lying face down: a half-turn about x


SHORT_STILLS = SessionSettings(still_s=1.0, settle_s=0.5)  # two stills (before and after the remount) fit in 5 s


def face_down_turn():
    """A recorded turn long enough at rest for the remount's second still (as the MotionCal face-down test)."""
    from devices.simulated.hand import Hand
    from tests.magcal.test_calibrate_devices import turn_recording

    return turn_recording(still_s=5.0, turn_s=11.0, hand=Hand(rate_variation=0.1))


def face_down_columns(columns):
    """The recorded turn as a board lying face down reads it (its axes are the level ones turned about x)."""
    out = dict(columns)
    for sensor in ("a", "g", "m"):
        out[f"{sensor}y"], out[f"{sensor}z"] = -np.asarray(columns[f"{sensor}y"]), -np.asarray(columns[f"{sensor}z"])
    return out


def check_face_down_session(result, events, sim, board_record):
    """Calibrated as a face-up board is: one remount, the fit right in the level frame, and the board holding the
    calibration in its own axes (the level one turned back: h_board = R^T h, S_board = R^T S R)."""
    from tests.magcal.test_calibrate_devices import heading_error

    assert result.exit_code == 0, result.message
    remounts = [e for e in events if type(e).__name__ == "Remount"]
    assert len(remounts) == 1 and remounts[0].description == "lies face down"
    cal = result.fit.calibration
    error, oracle = heading_error(cal, sim)
    assert error <= 1.3 * oracle + 0.5
    assert np.allclose(board_record.hard_iron, FACE_DOWN.T @ cal.hard_iron, rtol=1e-5, atol=1e-4)
    assert np.allclose(board_record.soft_iron, FACE_DOWN.T @ cal.soft_iron @ FACE_DOWN, rtol=1e-5, atol=1e-5)


def test_an_i2c_board_lying_face_down_is_turned_level_and_calibrates(tmp_path):
    """The Board base turns every board's axes (devices.board.Board.set_mount), not only a MotionCal sketch's."""
    from magcal.writeback import read_calibration
    from tests.doubles.i2c_chips import fake_board, recording_scene

    sim, columns = face_down_turn()
    rig = fake_board("mpu9250", recording_scene(face_down_columns(columns)))
    events = []
    with rig.open() as board:
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                     settings=SHORT_STILLS), listener=events.append).run()
    with rig.open() as board:   # opened afresh: no mount, the board's own axes
        held = read_calibration(board, "stored")
    check_face_down_session(result, events, sim, held)


@pytest.mark.slow
def test_the_c_emulator_lying_face_down_is_turned_level_and_calibrates(emulator, tmp_path):
    """A magcal-protocol firmware (the C reference emulator over a pty) lying face down."""
    from magcal.recording import Recording, write_recording
    from magcal.writeback import read_calibration
    from tests.doubles.emulator import EmulatorProcess

    sim, columns = face_down_turn()
    csv = tmp_path / "turn.csv"
    write_recording(csv, Recording.from_columns(face_down_columns(columns)))
    flash = tmp_path / "flash.bin"
    events = []
    with EmulatorProcess(emulator, recording=csv, flash=flash, fast=True) as emu:
        board = open_board(f"serial://{emu.port}?protocol=magcal")
        try:
            result = GuidedSession(board, SessionOptions(out_dir=tmp_path / "out", yes=True, plot=False,
                                                         verify_s=2.0, settings=SHORT_STILLS,
                                                         earth_field=EarthField(48.0, 62.0)),
                                   listener=events.append).run()
        finally:
            board.close()
    with EmulatorProcess(emulator, recording=csv, flash=flash, fast=True) as emu:  # power cycle
        board = open_board(emu.port)
        held = read_calibration(board, "stored")
        board.close()
    check_face_down_session(result, events, sim, held)


class MirroredMagnetometer(Seen):
    """A sim:// board whose magnetometer y axis is reversed against the IMU's (a mirrored chip frame)."""

    def read_samples(self, timeout=0.5):
        return [type(s)(s.t, s.accel, s.gyro, None if s.mag is None else (s.mag[0], -s.mag[1], s.mag[2]))
                for s in self._board.read_samples(timeout)]


def test_a_mirrored_magnetometer_exits_2_naming_the_per_sensor_map(tmp_path):
    result = session_on(MirroredMagnetometer, tmp_path)
    assert result.exit_code == 2
    assert "mirrored against the IMU's; open the board with axes=imu:x,y,z;mag:x,-y,z (relative to the map in " \
           "use)" in result.message
