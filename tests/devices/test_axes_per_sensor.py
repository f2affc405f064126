"""One axis map per sensor, with the chips' frames taken from the references rather than from the driver's
profiles (a fake built from the driver's own map would agree with any mistake in it)."""

import pytest

from devices.errors import DeviceError
from devices.i2c import open_i2c_board
from tests.doubles.i2c_chips import FakeClock, FakeI2CBus, FakeLIS2MDL, FakeLIS3MDL, FakeLSM6DSOX, constant_scene

G = 9.80665
BODY_MAG = (20.0, 5.0, 45.0)       # FRD, µT
BODY_ACCEL = (0.5, -0.3, -G)
# A chip face up with x forward has (x, y, z) = body (x, -y, -z).
FACE_UP = ((1, 0, 0), (0, -1, 0), (0, 0, -1))


def _first_full_sample(board):
    board.start_stream()
    for _ in range(200):
        for sample in board.read_samples(timeout=1.0):
            if sample.mag is not None:
                return sample
    raise AssertionError("no magnetometer reading")


def _rig(mag_cls, mag_chip_from_body):
    scene = constant_scene(BODY_ACCEL, (0.0, 0.0, 0.0), BODY_MAG)
    bus = FakeI2CBus(FakeClock())
    bus.attach(FakeLSM6DSOX(scene, FACE_UP))
    bus.attach(mag_cls(scene, mag_chip_from_body))
    return bus


def test_lis2mdl_next_to_an_lsm6ds_is_mirrored_in_y():
    """ST st-mems-ispu examples/ism330is_lsm6dso16is/sensor_fusion_9x/README.md: accelerometer and gyroscope
    "ENU", the LIS2MDL "ESU": same x and z, opposite y, so the magnetometer's frame is left-handed against the IMU's.
    On a face-up board the LIS2MDL's (x, y, z) is body (x, y, -z)."""
    bus = _rig(FakeLIS2MDL, ((1, 0, 0), (0, 1, 0), (0, 0, -1)))
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        s = _first_full_sample(board)
    assert s.accel == pytest.approx(BODY_ACCEL, abs=0.01)
    assert s.mag == pytest.approx(BODY_MAG, abs=0.15)


def test_lis3mdl_next_to_an_lsm6ds_is_parallel():
    bus = _rig(FakeLIS3MDL, FACE_UP)
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        s = _first_full_sample(board)
    assert s.mag == pytest.approx(BODY_MAG, abs=0.02)


def test_a_mirrored_map_is_taken_for_the_magnetometer_but_not_for_the_imu():
    bus = _rig(FakeLIS3MDL, ((1, 0, 0), (0, 1, 0), (0, 0, -1)))     # a board whose LIS3MDL sits mirrored
    with open_i2c_board(bus, clock=bus.clock, eeprom=False, axes="imu:x=x,y=-y,z=-z;mag:x=x,y=y,z=-z") as board:
        s = _first_full_sample(board)
    assert s.mag == pytest.approx(BODY_MAG, abs=0.02)
    with pytest.raises(DeviceError, match="mirrors the frame"):
        open_i2c_board(bus, clock=bus.clock, eeprom=False, axes="imu:x=x,y=y,z=-z")
