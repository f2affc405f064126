"""Which parts the I2C layer recognises, and that detection only reads from chips that have not identified
themselves (references named in each test)."""

import pytest

from devices.errors import DeviceError
from devices.i2c import ChipMismatch, open_i2c_board, scan
from devices.i2c.bus import adapter_name
from tests.doubles.i2c_chips import (
    FakeAK09916,
    FakeAK8963,
    FakeBNO055,
    FakeClock,
    FakeDS3231,
    FakeEeprom24C,
    FakeI2CBus,
    FakeICM20948,
    FakeLIS3MDL,
    FakeLSM6DS3TRC,
    FakeMPU9255,
    constant_scene,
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


def _rtc_bus():
    bus = FakeI2CBus(FakeClock())
    rtc = bus.attach(FakeDS3231())
    return bus, rtc


def test_detection_and_scan_only_read_from_an_rtc_where_an_imu_could_be():
    """A DS3231 / DS1307 clock at 0x68 is common on a Raspberry Pi: detection (open without chip=) and scan() must
    not write to it (ICM-20948 REG_BANK_SEL, MPU bypass bits), as nothing has identified itself there."""
    bus, rtc = _rtc_bus()
    with pytest.raises(DeviceError, match="No supported IMU"):
        open_i2c_board(bus, clock=bus.clock, eeprom=False)
    assert scan(bus) == [] and scan(bus, probe_bypass=True) == []
    assert rtc.data_writes == []
    with pytest.raises(ChipMismatch, match="does not identify as ICM-20948"):
        open_i2c_board(bus, chip="icm20948", clock=bus.clock, eeprom=False)
    assert rtc.data_writes == []   # even when named, its REG_BANK_SEL did not look like one: left alone


def test_a_named_icm20948_left_in_another_bank_is_switched_back():
    """ICM-20948 datasheet DS-000189: REG_BANK_SEL (0x7F) reads back in every bank; WHO_AM_I is in bank 0."""
    bus = FakeI2CBus(FakeClock())
    icm = bus.attach(FakeICM20948(SCENE))
    bus.attach(FakeAK09916(icm, SCENE))
    icm.bank = 2
    with pytest.raises(DeviceError, match="No supported IMU"):
        open_i2c_board(bus, clock=bus.clock, eeprom=False)       # detection only reads: not found, not changed
    assert icm.bank == 2
    with open_i2c_board(bus, chip="icm20948", clock=bus.clock, eeprom=False) as board:
        assert board.info.name.startswith("ICM-20948")


def test_eeprom_addresses_are_not_called_an_eeprom():
    """Linux drivers/misc/eeprom/at24.c: nothing on the bus tells an EEPROM or its size by a read."""
    bus, _ = _rtc_bus()
    bus.attach(FakeEeprom24C(address=0x57))
    assert scan(bus) == [(0x57, "eeprom?")]


PI_BUS = "bcm2835 (i2c@7e804000)"


def _bno_on(adapter, failures):
    bus = FakeI2CBus(FakeClock(), adapter_name=adapter, stretch_failures=failures)
    bus.attach(FakeBNO055(SCENE))
    return bus


def test_a_bno055_on_the_pi_hardware_bus_is_read_through_its_failed_transfers():
    """i2c-bus doc/raspberry-pi-software-i2c.md: the BNO055 stretches the clock and the Pi's hardware I2C cannot
    follow (Linux i2c-bcm2835.c marks it I2C_AQ_NO_CLK_STRETCH): transfers fail now and then; they are retried."""
    bus = _bno_on(PI_BUS, (1, 3))
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        board.start_stream()
        samples = []
        while len(samples) < 30:
            samples += board.read_samples(timeout=1.0)
        assert board.bus.retried > 10
    assert samples[-1].accel == pytest.approx((0.0, 0.0, -9.80665), abs=0.02)


def test_a_bno055_that_keeps_failing_on_the_pi_gets_the_documented_remedy():
    bus = _bno_on(PI_BUS, (1, 0))
    with pytest.raises(DeviceError, match=r"hardware I2C cannot follow the clock stretching the BNO055 does: use "
                                          r"the software bus \(dtoverlay=i2c-gpio,bus=3.*i2c_arm_baudrate=10000"):
        open_i2c_board(bus, chip="bno055", clock=bus.clock, eeprom=False)
    bus = _bno_on("Synopsys DesignWare I2C adapter", (1, 0))   # a Pi 5's RP1 bus follows stretching: no such advice
    with pytest.raises(DeviceError) as err:
        open_i2c_board(bus, chip="bno055", clock=bus.clock, eeprom=False)
    assert "dtoverlay" not in str(err.value)


def test_the_adapter_name_comes_from_sysfs(tmp_path):
    (tmp_path / "i2c-1").mkdir()
    (tmp_path / "i2c-1" / "name").write_text(PI_BUS + "\n")
    assert adapter_name(1, sysfs=str(tmp_path)) == PI_BUS and adapter_name(7, sysfs=str(tmp_path)) == ""
