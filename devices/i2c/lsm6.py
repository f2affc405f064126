"""ST LSM6DSOX / LSM6DS33 accelerometer + gyroscope (same register layout for what is used here).

WHO_AM_I 0x0F (LSM6DSOX 0x6C, LSM6DS33 0x69, LSM6DS3TR-C 0x6A: the IMU of the current Feather Sense, named in
Adafruit_AHRS's calibration sketch and driven by Adafruit_LSM6DS as an LSM6DS with the same registers). CTRL1_XL
0x10 / CTRL2_G 0x11: ODR in bits 7..4, full scale in bits 3..2. CTRL3_C 0x12: BDU bit6, IF_INC bit2 (auto-increment,
1 at power-up), SW_RESET bit0. STATUS_REG 0x1E: XLDA bit0, GDA bit1. OUTX_L_G 0x22 .. OUTZ_H_A 0x2D: gyro then
accel, little-endian int16.
"""

from __future__ import annotations

from .mpu9250 import DEG, G
from .registers import RegisterDevice, ROUnaryStruct, ROVector, RWBit, RWBits

ODR_CODES = {12.5: 0b0001, 26.0: 0b0010, 52.0: 0b0011, 104.0: 0b0100, 208.0: 0b0101, 416.0: 0b0110, 833.0: 0b0111}
# FS_XL code -> mg/LSB (note the datasheet's order: 00 ±2 g, 01 ±16 g, 10 ±4 g, 11 ±8 g)
ACCEL_MG_PER_LSB = {0b00: 0.061, 0b01: 0.488, 0b10: 0.122, 0b11: 0.244}
# FS_G code -> mdps/LSB: 00 ±250, 01 ±500, 10 ±1000, 11 ±2000 dps
GYRO_MDPS_PER_LSB = {0b00: 8.75, 0b01: 17.50, 0b10: 35.0, 0b11: 70.0}
XLDA, GDA = 0x01, 0x02


class LSM6DSOX(RegisterDevice):
    NAME = "LSM6DSOX"
    KEY = "lsm6dsox"
    ADDRESSES = (0x6A, 0x6B)
    WHO_AM_I = (0x0F, 0x6C)
    ACCEL_FS, GYRO_FS = 0b10, 0b01       # ±4 g, ±500 dps
    NATIVE_RATE_HZ = 104.0

    odr_xl = RWBits(4, 0x10, 4)
    fs_xl = RWBits(2, 0x10, 2)
    odr_g = RWBits(4, 0x11, 4)
    fs_g = RWBits(2, 0x11, 2)
    bdu = RWBit(0x12, 6)
    if_inc = RWBit(0x12, 2)
    sw_reset = RWBit(0x12, 0)
    status = ROUnaryStruct(0x1E, "B")
    data = ROVector(0x22, "<6h")         # gyro x, y, z, accel x, y, z

    def setup(self):
        self.sw_reset = True
        self.sleep(0.01)
        self.if_inc = True               # power-up default, but a previous program may have cleared it
        self.bdu = True                  # low and high bytes of one sample stay together
        self.fs_xl = self.ACCEL_FS
        self.fs_g = self.GYRO_FS

    def configure(self, rate_hz=None):
        wanted = self.NATIVE_RATE_HZ if rate_hz is None else float(rate_hz)
        rate = min((r for r in ODR_CODES if r >= wanted), default=max(ODR_CODES))
        self.odr_xl = ODR_CODES[rate]
        self.odr_g = ODR_CODES[rate]
        return rate

    def read_imu(self):
        status = self.status
        if status & (XLDA | GDA) != (XLDA | GDA):
            return None  # wait until both have a new sample (same ODR, so they arrive together)
        gx, gy, gz, ax, ay, az = self.data
        a = ACCEL_MG_PER_LSB[self.ACCEL_FS] * 1e-3 * G
        w = GYRO_MDPS_PER_LSB[self.GYRO_FS] * 1e-3 * DEG
        return (ax * a, ay * a, az * a), (gx * w, gy * w, gz * w)


class LSM6DS33(LSM6DSOX):
    NAME = "LSM6DS33"
    KEY = "lsm6ds33"
    WHO_AM_I = (0x0F, 0x69)


class LSM6DS3TRC(LSM6DS33):
    NAME = "LSM6DS3TR-C"
    KEY = "lsm6ds3trc"
    WHO_AM_I = (0x0F, 0x6A)
