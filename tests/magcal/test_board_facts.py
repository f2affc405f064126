"""Facts of real boards the application must follow through the Board contract (devices.board.Board): a sketch
keeps no date, offsets go back exact (never the 3-decimal echo), and a mount turns the offsets too."""

import math

import numpy as np

from devices.drivers.motioncal import MotionCalBoard
from devices.simulated.board import RecordingSource
from devices.transports.serial import SerialTransport
from firmware_protocol.record import CalibrationRecord
from tests.doubles.motioncal_board import FakeMotionCalBoard
from tests.magcal.test_calibrate_devices import turn_recording


def test_read_of_a_motioncal_sketch_says_no_date(run_cli):
    """The sketch keeps no date with its calibration: `read` said "made 1970-01-01T00:00:00Z"."""
    _, columns = turn_recording(still_s=3.0, turn_s=2.0)
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=200.0, echo_on_receipt=True) as fake:
        out = run_cli("read", fake.port)
    assert out.exit_code == 0, out.output
    assert "no date (the board keeps none)" in out.stdout and "1970" not in out.stdout


def test_measured_gyro_offsets_go_into_the_packet_exactly_and_through_the_mount():
    """set_imu_offsets on the Board base: given in the mounted frame, turned back to the board's, then to the
    chip's axes; the packet carries them as float32, not the echo's 3 decimals (0.0005 rad/s = 0.03 deg/s off)."""
    _, columns = turn_recording(still_s=3.0, turn_s=2.0)
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=200.0, echo_on_receipt=True,
                            gyro_offsets=(0.0041234, -0.0021234, 0.0011234)) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port))
        try:
            mount = np.diag([1.0, -1.0, -1.0])   # lying face down
            board.set_mount(mount)
            measured = np.array([0.0123456, -0.0065432, 0.0031415])  # rad/s, in the level (mounted) frame
            assert board.set_imu_offsets(gyro=measured) is True
            board.set_calibration(CalibrationRecord(hard_iron_uT=(1.0, 2.0, 3.0), field_uT=50.0))
            sent = dict(board.offsets_sent_from)
        finally:
            board.close()
    chip = board.profile.matrix.T @ (mount.T @ measured)
    assert np.allclose(fake.cal["gyro"], chip, rtol=1e-6, atol=1e-9)
    assert sent == {"accel": "echo", "gyro": "measured"}
    # and the hard iron went in the board's own frame: level (1, 2, 3) is (1, -2, -3) on the board, then chip axes
    assert np.allclose(fake.cal["hard_iron"], board.profile.mag_matrix.T @ (mount.T @ [1.0, 2.0, 3.0]), atol=1e-5)
    assert math.isclose(fake.cal["field"], 50.0)
