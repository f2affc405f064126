"""Which parts the I2C layer recognises, and that detection only reads from chips that have not identified
themselves (references named in each test)."""

import pytest

from devices.i2c import open_i2c_board
from devices.i2c.fakes import (
    FakeAK8963, FakeClock, FakeI2CBus, FakeLIS3MDL, FakeLSM6DS3TRC, FakeMPU9255, constant_scene,
)  # fmt: skip

SCENE = constant_scene((0.0, 0.0, 9.80665), (0.0, 0.0, 0.0), (20.0, 0.0, 45.0))


def test_mpu9255_is_opened_as_an_mpu9250_and_named_for_what_it_is():
    """Linux drivers/iio/imu/inv_mpu6050/inv_mpu_iio.h: WHO_AM_I 0x73 is the MPU-9255, with the MPU-9250's map and
    the same AK8963; such boards are often sold as "MPU-9250"."""
    bus = FakeI2CBus(FakeClock())
    host = bus.attach(FakeMPU9255(SCENE))
    bus.attach(FakeAK8963(host, SCENE))
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        assert board.info.name.startswith("MPU-9255 + AK8963")
        board.start_stream()
        assert board.read_samples(timeout=1.0)
    bus2 = FakeI2CBus(FakeClock())
    host = bus2.attach(FakeMPU9255(SCENE))
    bus2.attach(FakeAK8963(host, SCENE))
    with open_i2c_board(bus2, chip="mpu9250", clock=bus2.clock, eeprom=False) as board:
        assert "MPU-9255" in board.info.name


def test_lsm6ds3trc_of_the_feather_sense_is_recognised():
    """Adafruit_AHRS examples/calibration (LSM6DS_LIS3MDL.h names the LSM6DS3TR-C); ST's LSM6DS3TR-C WHO_AM_I
    reads 0x6A, with the LSM6DS3 register layout (Adafruit_LSM6DS drives it as an LSM6DS)."""
    bus = FakeI2CBus(FakeClock())
    bus.attach(FakeLSM6DS3TRC(SCENE))
    bus.attach(FakeLIS3MDL(SCENE))
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        assert board.info.name.startswith("LSM6DS3TR-C + LIS3MDL")
        board.start_stream()
        samples = []
        while not samples:
            samples = board.read_samples(timeout=1.0)
        assert samples[0].accel[2] == pytest.approx(-9.80665, abs=0.01)
