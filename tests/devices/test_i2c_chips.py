"""Each chip driver against its register-level fake: identity, bypass, data-ready, byte order, scale, modes."""

import errno
import math

import pytest

from devices.i2c.akm import AK09916, AK8963
from devices.i2c.bno055 import BNO055
from devices.i2c.bus import I2CBus
from devices.i2c.icm20948 import ICM20948
from devices.i2c.lis2mdl import LIS2MDL
from devices.i2c.lis3mdl import LIS3MDL
from devices.i2c.lsm6 import LSM6DS33, LSM6DSOX
from devices.i2c.mpu9250 import MPU9250
from devices.i2c.registers import ChipMismatch
from tests.doubles.i2c_chips import (
    FakeAK09916,
    FakeAK8963,
    FakeBNO055,
    FakeClock,
    FakeI2CBus,
    FakeICM20948,
    FakeLIS2MDL,
    FakeLIS3MDL,
    FakeLSM6DS33,
    FakeLSM6DSOX,
    FakeMPU9250,
    constant_scene,
)  # fmt: skip

G = 9.80665
ACCEL = (1.234, -4.321, 9.5)           # m/s², chip axes
GYRO = (0.4, -1.1, 2.2)                # rad/s
MAG = (23.4, -12.7, -41.9)             # µT
SCENE = constant_scene(ACCEL, GYRO, MAG)


def _setup(*fakes):
    clock = FakeClock()
    bus = FakeI2CBus(clock)
    for fake in fakes:
        bus.attach(fake)
    return clock, bus, I2CBus(bus, "test bus")


def _close(actual, expected, lsb):
    return all(abs(a - e) <= lsb * 1.0001 for a, e in zip(actual, expected))


def _read_until(clock, read, period=0.001, limit=2.0):
    end = clock.t + limit
    while clock.t < end:
        value = read()
        if value is not None:
            return value
        clock.sleep(period)
    raise AssertionError("no data within the time limit")


# --- identity ---


@pytest.mark.parametrize(
    "fake, driver, read_value",
    [
        (FakeICM20948, MPU9250, 0x00),      # ICM-20948 at 0x68: register 0x75 is not 0x71
        (FakeLSM6DS33, LSM6DSOX, 0x69),
        (FakeLSM6DSOX, LSM6DS33, 0x6C),
    ],
)
def test_who_am_i_mismatch_is_a_clear_error(fake, driver, read_value):
    _, _, bus = _setup(fake(SCENE, address=driver.ADDRESSES[0]))
    with pytest.raises(ChipMismatch) as err:
        driver(bus, driver.ADDRESSES[0]).check_identity()
    message = str(err.value)
    assert driver.NAME in message
    assert f"0x{driver.ADDRESSES[0]:02X}" in message
    assert f"0x{driver.WHO_AM_I[1]:02X}" in message and f"0x{read_value:02X}" in message


# --- MPU-9250 and AK8963 ---


def test_ak8963_answers_only_behind_the_bypass_with_the_master_off():
    mpu = FakeMPU9250(SCENE)
    clock, fake_bus, bus = _setup(mpu, FakeAK8963(mpu, SCENE))
    with pytest.raises(OSError) as err:
        fake_bus.read_byte_data(0x0C, 0x00)
    assert err.value.errno == errno.EREMOTEIO
    fake_bus.write_byte_data(0x68, 0x37, 0x02)    # BYPASS_EN
    fake_bus.write_byte_data(0x68, 0x6A, 0x20)    # ... but I2C_MST_EN on: the aux bus is the master's
    with pytest.raises(OSError):
        fake_bus.read_byte_data(0x0C, 0x00)
    fake_bus.write_byte_data(0x68, 0x6A, 0x00)
    assert fake_bus.read_byte_data(0x0C, 0x00) == 0x48
    imu = MPU9250(bus, 0x68, clock.sleep)
    imu.setup()                                   # H_RESET clears the bypass; setup turns it back on
    AK8963(bus, 0x0C, clock.sleep).check_identity()


def test_mpu9250_big_endian_scale_and_data_ready():
    mpu = FakeMPU9250(SCENE)
    clock, fake_bus, bus = _setup(mpu)
    imu = MPU9250(bus, 0x68, clock.sleep)
    imu.setup()
    assert imu.configure(100) == 100.0
    assert imu.read_imu() is None                 # nothing before the first 10 ms tick
    accel, gyro = _read_until(clock, imu.read_imu)
    assert _close(accel, ACCEL, G / 8192) and _close(gyro, GYRO, math.radians(1 / 65.5))
    assert imu.read_imu() is None                 # INT_STATUS cleared by the read: no duplicate
    raw = fake_bus.read_i2c_block_data(0x68, 0x3B, 2)
    assert int.from_bytes(bytes(raw), "big", signed=True) == round(ACCEL[0] / (G / 8192))


def test_ak8963_fuse_rom_sensitivity_and_16_bit_scale():
    mpu = FakeMPU9250(SCENE)
    ak_fake = FakeAK8963(mpu, SCENE, asa=(0x80, 0xC0, 0x40))   # adjustments 1.0, 1.25, 0.75
    clock, fake_bus, bus = _setup(mpu, ak_fake)
    MPU9250(bus, 0x68, clock.sleep).setup()
    assert fake_bus.read_i2c_block_data(0x0C, 0x10, 3) == [0, 0, 0]   # ASA reads only in fuse ROM mode
    ak = AK8963(bus, 0x0C, clock.sleep)
    ak.setup()
    assert ak.adjust == (1.0, 1.25, 0.75)
    assert ak.read_mag() is None                  # power-down at power-up, and still after setup
    ak.configure()
    field = _read_until(clock, ak.read_mag)
    lsb = [0.15 * a for a in ak.adjust]
    assert all(abs(f - m) <= step for f, m, step in zip(field, MAG, lsb))
    raw = fake_bus.read_i2c_block_data(0x0C, 0x03, 2)
    assert int.from_bytes(bytes(raw), "little", signed=True) == round(MAG[0] / 0.15)


def test_ak8963_drdy_cleared_by_data_read_and_locked_until_st2():
    mpu = FakeMPU9250(SCENE)
    ak = FakeAK8963(mpu, SCENE)
    clock, fake_bus, _ = _setup(mpu, ak)
    fake_bus.write_byte_data(0x68, 0x37, 0x02)
    fake_bus.write_byte_data(0x0C, 0x0A, 0x16)     # 16-bit continuous mode 2
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x00
    clock.sleep(0.0105)
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x01       # DRDY
    fake_bus.read_i2c_block_data(0x0C, 0x03, 6)              # data read starts; DRDY clears
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x00
    clock.sleep(0.010)                                       # a new sample ends while data are locked
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x02       # DOR: it was skipped
    fake_bus.read_byte_data(0x0C, 0x09)                      # ST2 ends the read: DRDY and DOR clear
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x00
    clock.sleep(0.010)
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x01
    clock.sleep(0.020)                                       # two more samples, none read
    assert fake_bus.read_byte_data(0x0C, 0x02) == 0x03       # DRDY | DOR


def test_ak8963_mode_change_needs_power_down():
    mpu = FakeMPU9250(SCENE)
    ak = FakeAK8963(mpu, SCENE)
    _, fake_bus, _ = _setup(mpu, ak)
    fake_bus.write_byte_data(0x68, 0x37, 0x02)
    fake_bus.write_byte_data(0x0C, 0x0A, 0x16)
    fake_bus.write_byte_data(0x0C, 0x0A, 0x0F)     # straight to fuse ROM: ignored
    assert fake_bus.read_byte_data(0x0C, 0x0A) == 0x16
    fake_bus.write_byte_data(0x0C, 0x0A, 0x00)
    fake_bus.write_byte_data(0x0C, 0x0A, 0x0F)
    assert fake_bus.read_byte_data(0x0C, 0x0A) == 0x0F


def test_ak8963_overflow_sets_hofl_and_driver_drops_the_reading():
    mpu = FakeMPU9250(SCENE)
    ak_fake = FakeAK8963(mpu, constant_scene(mag=(3000.0, 2000.0, 100.0)), asa=(128, 128, 128))
    clock, fake_bus, bus = _setup(mpu, ak_fake)
    MPU9250(bus, 0x68, clock.sleep).setup()
    ak = AK8963(bus, 0x0C, clock.sleep)
    ak.setup()
    ak.configure()
    clock.sleep(0.011)
    assert ak.read_mag() is None and ak.overflows == 1
    assert fake_bus.read_byte_data(0x0C, 0x09) & 0x08 == 0x08  # HOFL stays until the next measurement


# --- ICM-20948 and AK09916 ---


def test_icm20948_is_asleep_at_power_up_and_uses_banks():
    icm = FakeICM20948(SCENE)
    clock, fake_bus, bus = _setup(icm, FakeAK09916(icm, SCENE))
    fake_bus.write_byte_data(0x68, 0x11, 0x01)     # RAW_DATA_0_RDY_EN
    clock.sleep(0.1)
    assert fake_bus.read_byte_data(0x68, 0x1A) == 0x00 and icm.history == []   # asleep: no conversions
    fake_bus.write_byte_data(0x68, 0x7F, 0x20)     # bank 2
    assert fake_bus.read_byte_data(0x68, 0x01) == 0x01   # GYRO_CONFIG_1 power-up value
    assert fake_bus.read_byte_data(0x68, 0x00) == 0x00   # GYRO_SMPLRT_DIV, not WHO_AM_I
    fake_bus.write_byte_data(0x68, 0x7F, 0x00)
    assert fake_bus.read_byte_data(0x68, 0x00) == 0xEA
    imu = ICM20948(bus, 0x68, clock.sleep)
    imu.check_identity()
    imu.setup()
    assert imu.configure(100) == 100.0
    accel, gyro = _read_until(clock, imu.read_imu)
    assert _close(accel, ACCEL, G / 8192) and _close(gyro, GYRO, math.radians(1 / 65.5))


def test_ak09916_behind_bypass_st2_ends_read_and_auto_increment_skips_reserved():
    icm = FakeICM20948(SCENE)
    clock, fake_bus, bus = _setup(icm, FakeAK09916(icm, SCENE))
    with pytest.raises(OSError):
        fake_bus.read_byte_data(0x0C, 0x01)
    imu = ICM20948(bus, 0x68, clock.sleep)
    imu.setup()
    assert fake_bus.read_i2c_block_data(0x0C, 0x00, 5) == [0x48, 0x09, 0, 0, 0]  # 00..03 then 10h (ST1)
    ak = AK09916(bus, 0x0C, clock.sleep)
    ak.check_identity()
    ak.setup()
    ak.configure()
    field = _read_until(clock, ak.read_mag)
    assert _close(field, MAG, 0.15)
    assert ak.read_mag() is None


# --- LSM6DSOX / LSM6DS33 ---


@pytest.mark.parametrize("fake, driver", [(FakeLSM6DSOX, LSM6DSOX), (FakeLSM6DS33, LSM6DS33)])
def test_lsm6_little_endian_scales_and_status_bits(fake, driver):
    chip = fake(SCENE)
    clock, fake_bus, bus = _setup(chip)
    imu = driver(bus, 0x6A, clock.sleep)
    imu.check_identity()
    imu.setup()
    assert fake_bus.read_byte_data(0x6A, 0x1E) == 0         # power-down at power-up (ODR 0)
    assert imu.configure(100) == 104.0
    accel, gyro = _read_until(clock, imu.read_imu)
    assert _close(accel, ACCEL, 0.122e-3 * G) and _close(gyro, GYRO, math.radians(17.5e-3))
    assert fake_bus.read_byte_data(0x6A, 0x1E) & 0x03 == 0  # XLDA and GDA cleared by reading the outputs


def test_lsm6_without_if_inc_repeats_the_register():
    chip = FakeLSM6DSOX(SCENE)
    clock, fake_bus, _ = _setup(chip)
    fake_bus.write_byte_data(0x6A, 0x12, 0x00)              # IF_INC off
    assert fake_bus.read_i2c_block_data(0x6A, 0x0F, 3) == [0x6C, 0x6C, 0x6C]
    fake_bus.write_byte_data(0x6A, 0x12, 0x04)
    assert fake_bus.read_i2c_block_data(0x6A, 0x0F, 2) == [0x6C, 0x00]


# --- LIS3MDL ---


def test_lis3mdl_multi_byte_needs_sub_address_msb_and_scale_is_6842_per_gauss():
    chip = FakeLIS3MDL(SCENE)
    clock, fake_bus, bus = _setup(chip)
    mag = LIS3MDL(bus, 0x1C, clock.sleep)
    mag.check_identity()
    mag.setup()
    assert mag.read_mag() is None                           # power-down until MD = continuous
    mag.configure()
    field = _read_until(clock, mag.read_mag)
    assert _close(field, MAG, 100 / 6842)
    assert fake_bus.read_i2c_block_data(0x1C, 0x28, 2)[0] == fake_bus.read_i2c_block_data(0x1C, 0x28, 2)[1]
    low_high = fake_bus.read_i2c_block_data(0x1C, 0x28 | 0x80, 2)
    assert int.from_bytes(bytes(low_high), "little", signed=True) == round(MAG[0] * 68.42)


# --- LIS2MDL ---


def test_lis2mdl_subtracts_its_offsets_and_the_driver_adds_them_back():
    chip = FakeLIS2MDL(SCENE)
    clock, fake_bus, bus = _setup(chip)
    mag = LIS2MDL(bus, 0x1E, clock.sleep)
    mag.check_identity()
    mag.setup()
    mag.configure()
    assert _close(_read_until(clock, mag.read_mag), MAG, 0.15)
    mag.write_offsets((10.05, -3.0, 0.3))
    assert chip.offsets() == (67, -20, 2)                   # 1.5 mG = 0.15 µT per LSB
    assert mag.read_offsets()[0] == pytest.approx((10.05, -3.0, 0.3))
    clock.sleep(0.011)
    raw = fake_bus.read_i2c_block_data(0x1E, 0x68, 6)
    out = [int.from_bytes(bytes(raw[i:i + 2]), "little", signed=True) for i in (0, 2, 4)]
    assert out == [round(m / 0.15) - o for m, o in zip(MAG, (67, -20, 2))]   # the chip's output is corrected
    clock.sleep(0.010)
    assert _close(_read_until(clock, mag.read_mag), MAG, 0.15)              # the driver's is the measurement


# --- BNO055 ---


def test_bno055_writes_only_in_config_mode_and_latches_offsets():
    chip = FakeBNO055(SCENE)
    clock, fake_bus, bus = _setup(chip)
    bno = BNO055(bus, 0x28, clock.sleep)
    bno.check_identity()
    bno.setup()
    bno.write_offsets((10.0, -20.5, 3.0625), 48.0)          # switches to CONFIG and back
    assert chip.mag_offset == (160, -328, 49) and chip.mag_radius == 768
    assert bno.read_offsets() == ((10.0, -20.5, 3.0625), 48.0)
    bno.configure()                                           # AMG
    fake_bus.write_i2c_block_data(0x28, 0x5B, [1, 0, 2, 0, 3, 0])   # outside CONFIG: ignored by the chip
    assert chip.ignored_writes == 6 and chip.mag_offset == (160, -328, 49)
    assert bno.read_offsets()[0] == (10.0, -20.5, 3.0625)


@pytest.mark.parametrize("range_code, dps", [(0, 2000), (2, 500), (4, 125)])
def test_bno055_gyro_scale_in_amg_is_the_range_over_2_to_the_15(range_code, dps):
    """Linux drivers/iio/imu/bno055/bno055.c: outside fusion the gyro scale follows GYR_CONFIG_0's range,
    range / 2^15 (938.7 LSB per rad/s at the default 2000 dps), not the fusion modes' 900 LSB per rad/s."""
    chip = FakeBNO055(constant_scene(ACCEL, (0.3, -0.2, 0.1) if dps < 250 else GYRO, MAG))
    clock, _, bus = _setup(chip)
    bno = BNO055(bus, 0x28, clock.sleep)
    bno.setup()
    chip.regs[1][0x0A] = (chip.regs[1][0x0A] & ~0x07) | range_code
    bno.configure()
    clock.sleep(0.1)
    _, gyro = bno.read_imu()
    want = (0.3, -0.2, 0.1) if dps < 250 else GYRO
    assert _close(gyro, want, dps * math.pi / 180 / 32768)
    assert bno.gyro_lsb_per_rads == pytest.approx(32768 / (dps * math.pi / 180))


def test_bno055_amg_is_raw_and_fusion_output_is_compensated():
    chip = FakeBNO055(SCENE)
    clock, fake_bus, bus = _setup(chip)
    bno = BNO055(bus, 0x28, clock.sleep)
    bno.setup()
    assert bno.read_imu() is None                             # CONFIG mode: outputs are zero
    bno.write_offsets((5.0, 5.0, 5.0), 40.0)
    bno.configure()
    clock.sleep(0.1)
    accel, gyro = bno.read_imu()
    assert _close(accel, ACCEL, 0.01) and _close(gyro, GYRO, 2000 * math.pi / 180 / 32768)
    assert _close(bno.read_mag(), MAG, 1 / 16)                # uncompensated in AMG
    bno.set_mode(0x0C)                                        # NDOF: the chip subtracts its offsets
    clock.sleep(0.1)
    raw = fake_bus.read_i2c_block_data(0x28, 0x0E, 2)
    assert int.from_bytes(bytes(raw), "little", signed=True) == round(MAG[0] * 16) - 80
