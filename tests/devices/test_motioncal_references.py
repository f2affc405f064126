"""MotionCal-compatible sketches as their sources say they behave (Adafruit_AHRS examples/calibration
calibration.ino and LSM9DS.h, PJRC NXPMotionSense), against the driver over a real pty."""

import json
import time

import numpy as np
import pytest

from devices.drivers.motioncal import MotionCalBoard
from devices.drivers.profiles import MotionCalProfile, motioncal_profile
from devices.errors import AddressError
from devices.simulated.board import RecordingSource
from devices.transports.serial import SerialTransport
from firmware_protocol.record import CalibrationRecord
from magcal.writeback import record_to_calibration, write_calibration
from tests.doubles.motioncal_board import FakeMotionCalBoard

G = 9.80665
BODY = {"accel": (0.4, -0.2, -G), "gyro": (0.01, -0.02, 0.03), "mag": (21.0, -4.0, 43.0)}
RECORD = CalibrationRecord(method=4, hard_iron_uT=(4.7, -3.3, 7.6), field_uT=48.0,
                           soft_iron=(1.02, 0.01, 0.005, 0.01, 0.985, -0.004, 0.005, -0.004, 1.01))


def still_source(seconds=60.0, rate=100.0):
    n = int(seconds * rate)
    columns = {"t": np.arange(n) / rate}
    for key, letter in (("accel", "a"), ("gyro", "g"), ("mag", "m")):
        for i, axis in enumerate("xyz"):
            columns[f"{letter}{axis}"] = np.full(n, BODY[key][i])
    return RecordingSource(columns)


def first_sample(board):
    for _ in range(50):
        samples = board.read_samples(timeout=1.0)
        if samples:
            return samples[-1]
    raise AssertionError("no samples")


def test_lsm9ds1_magnetometer_has_its_own_axis_map():
    """Adafruit_AHRS examples/calibration/LSM9DS.h prints each LSM9DS1 sensor in its own axes, and the LSM9DS1's
    magnetometer x points against its accelerometer's (PX4 DriverFramework's LSM9DS1 driver flips mag x): with
    the accelerometer's chip axes at body (x, -y, -z), the magnetometer's are body (-x, -y, -z)."""
    chips = MotionCalProfile("lsm9ds1 chips", "LSM9DS1 datasheet axes", 9.8, axes="x,-y,-z", mag_axes="-x,-y,-z")
    with FakeMotionCalBoard(still_source(), chips, rate_hz=100.0) as fake:
        for profile, axes in (("adafruit-lsm9ds1", None), ("adafruit", "imu:x,-y,-z;mag:-x,-y,-z")):
            board = MotionCalBoard(SerialTransport.open(fake.port), motioncal_profile(profile, axes))
            try:
                s = first_sample(board)
            finally:
                board.close()
            assert s.mag == pytest.approx(BODY["mag"], abs=0.1)
            assert s.accel == pytest.approx(BODY["accel"], abs=0.01)


def test_per_sensor_axis_syntax():
    p = motioncal_profile("nxp", "imu:y,x,-z;mag:-x,-y,-z")
    assert np.array_equal(p.matrix, [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    assert np.array_equal(p.mag_matrix, np.diag([-1, -1, -1]))
    assert np.array_equal(motioncal_profile("adafruit", "y,x,-z").mag_matrix, [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    assert np.array_equal(motioncal_profile("adafruit-lsm9ds1", "imu:y,x,-z").mag_matrix,
                          [[0, 1, 0], [1, 0, 0], [0, 0, -1]])   # a new IMU map without a mag map: both follow
    for bad in ("imu:x,y,z;imu:x,y,z", "gyro:x,y,z", "imu:x,x,z"):
        with pytest.raises(AddressError):
            motioncal_profile("adafruit", bad)


def test_a_never_calibrated_prop_shield_reads_as_no_calibration_and_takes_the_first_one():
    """PJRC NXPMotionSense begin(): without a valid stored packet it zeroes the calibration (soft iron too) and sets
    the field to 50 µT, and CalibrateSensors echoes that. An all-zero matrix is "nothing in force"."""
    with FakeMotionCalBoard(still_source(), motioncal_profile("nxp"), rate_hz=200.0, echo_on_receipt=True,
                            never_calibrated=True) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port), motioncal_profile("nxp"))
        try:
            assert board.get_calibration() is None
            board.set_calibration(RECORD)
            assert fake.packets_received == 1
            back = board.get_calibration()
            assert np.allclose(back.soft_iron, RECORD.soft_iron, atol=5e-5)
        finally:
            board.close()


def test_the_first_calibration_of_a_prop_shield_goes_through_the_backup(tmp_path):
    """The write path (magcal.writeback) backs up "nothing held" for the all-zero echo instead of refusing it."""
    with FakeMotionCalBoard(still_source(), motioncal_profile("nxp"), rate_hz=200.0, echo_on_receipt=True,
                            never_calibrated=True) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port), motioncal_profile("nxp"))
        try:
            result = write_calibration(board, record_to_calibration(RECORD), backup_dir=tmp_path)
        finally:
            board.close()
    assert result.committed and fake.packets_received == 1
    backup = json.loads(result.backup_path.read_text())
    assert backup["device"]["held"] == "nothing"


def test_written_packets_carry_the_exact_offsets_never_a_rounded_echo():
    """Adafruit_AHRS calibration.ino echoes accel_zerog and gyro_zerorate (rad/s) with 3 decimals; writing the
    echo back would move the stored gyro bias by up to 0.0005 rad/s (0.03 °/s) per write."""
    gyro_chip = (0.0123456, -0.0071234, 0.0009876)
    accel_chip = (0.123456, -0.054321, 0.2)
    with FakeMotionCalBoard(still_source(), rate_hz=200.0, echo_on_receipt=True, accel_offsets=accel_chip,
                            gyro_offsets=gyro_chip) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port))
        try:
            # measured offsets (body frame) go out exactly; chip axes are body (x, -y, -z)
            board.set_imu_offsets(gyro=(0.0123456, 0.0071234, -0.0009876))
            board.set_calibration(RECORD)
            assert np.array_equal(fake.cal["gyro"], np.float32(gyro_chip))
            assert board.offsets_sent_from == {"accel": "echo", "gyro": "measured"}
            held = tuple(fake.cal["accel"])
            # from then on the driver knows what the board holds exactly: a second write and a revert keep it
            board.set_calibration(RECORD)
            assert board.offsets_sent_from == {"accel": "last packet", "gyro": "last packet"}
            board.revert()
            for _ in range(100):   # the same values as before: the echo may confirm before the sketch is done
                if fake.packets_received == 3:
                    break
                time.sleep(0.01)
            assert fake.packets_received == 3
            assert np.array_equal(fake.cal["gyro"], np.float32(gyro_chip)) and tuple(fake.cal["accel"]) == held
        finally:
            board.close()


def test_the_packet_is_paced_for_an_avr_board_that_takes_one_byte_per_loop():
    """Adafruit_AHRS calibration.ino: receiveCalibration() stores one byte and returns, so loop() (10 ms delay)
    takes one byte per pass; ArduinoCore-avr HardwareSerial.h: the UART ring buffer holds 63 bytes. A 68-byte
    packet written at once loses bytes; paced, it arrives whole."""

    # the sketch loops at about 100 Hz; 200 Hz here keeps the test short, the pacing counts loops either way
    with FakeMotionCalBoard(still_source(), rate_hz=200.0, bytes_per_loop_limit=1, rx_buffer_size=63) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port), retries=0)
        try:
            start = time.monotonic()
            board.set_calibration(RECORD)
            took = time.monotonic() - start
        finally:
            board.close()
    assert fake.packets_received == 1 and fake.bad_packets == 0 and fake.rx_overruns == 0
    assert np.allclose(fake.cal["hard_iron"], (4.7, 3.3, -7.6), atol=1e-5)
    assert took < 2.5   # 100 loops for the first echo, 68 loops to take the packet, up to 100 for the new echo
