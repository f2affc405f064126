"""InvenSense MPU-9250 accelerometer + gyroscope (register map RM-MPU-9250A-00 rev 1.4/1.6).

Data registers are big-endian: ACCEL_XOUT_H (0x3B) .. GYRO_ZOUT_L (0x48), with TEMP in between, read in one
14-byte burst. INT_STATUS (0x3A) bit0 RAW_DATA_RDY_INT is set per new sample and cleared by reading INT_STATUS.
The AK8963 inside is reached by setting INT_PIN_CFG (0x37) BYPASS_EN with USER_CTRL (0x6A) I2C_MST_EN off.
"""

from __future__ import annotations

import math

from .registers import AuxiliaryBusHost, ROUnaryStruct, ROVector, RWBit, RWBits, UnaryStruct

G = 9.80665
DEG = math.pi / 180.0


class MPU9250(AuxiliaryBusHost):
    NAME = "MPU-9250"
    KEY = "mpu9250"
    ADDRESSES = (0x68, 0x69)
    WHO_AM_I = (0x75, 0x71)
    # The MPU-9255 has the same register map and the same AK8963, and is often sold as an MPU-9250
    # (Linux drivers/iio/imu/inv_mpu6050/inv_mpu_iio.h: INV_MPU9250_WHOAMI_VALUE 0x71, INV_MPU9255_WHOAMI_VALUE 0x73).
    COMPATIBLE_IDS = {0x73: "MPU-9255"}
    ACCEL_LSB_PER_G = (16384.0, 8192.0, 4096.0, 2048.0)   # ACCEL_FS_SEL 0..3: ±2, 4, 8, 16 g
    GYRO_LSB_PER_DPS = (131.0, 65.5, 32.8, 16.4)         # GYRO_FS_SEL 0..3: ±250, 500, 1000, 2000 dps
    ACCEL_RANGE, GYRO_RANGE = 1, 1                       # ±4 g and ±500 dps: enough for a hand-held turn
    INTERNAL_RATE_HZ = 1000.0                            # with the DLPF on, rate = 1 kHz / (1 + SMPLRT_DIV)
    NATIVE_RATE_HZ = 100.0

    smplrt_div = UnaryStruct(0x19, "B")
    dlpf_cfg = RWBits(3, 0x1A, 0)
    gyro_fs_sel = RWBits(2, 0x1B, 3)
    fchoice_b = RWBits(2, 0x1B, 0)
    accel_fs_sel = RWBits(2, 0x1C, 3)
    accel_fchoice_b = RWBit(0x1D, 3)
    a_dlpf_cfg = RWBits(3, 0x1D, 0)
    bypass_en = RWBit(0x37, 1)
    raw_rdy_en = RWBit(0x38, 0)
    int_status = ROUnaryStruct(0x3A, "B")
    frame = ROVector(0x3B, ">7h")       # accel x, y, z, temperature, gyro x, y, z
    i2c_mst_en = RWBit(0x6A, 5)
    pwr_mgmt_1 = UnaryStruct(0x6B, "B")  # bit7 H_RESET, bit6 SLEEP, bits 2..0 CLKSEL

    def setup(self):
        self.pwr_mgmt_1 = 0x80          # H_RESET: every register back to its power-up value
        self.sleep(0.1)
        self.pwr_mgmt_1 = 0x01          # awake, clock = PLL when ready
        self.sleep(0.01)
        self.dlpf_cfg = 3               # gyro 41 Hz bandwidth, 1 kHz internal rate
        self.fchoice_b = 0
        self.a_dlpf_cfg = 3             # accel 44.8 Hz bandwidth
        self.accel_fchoice_b = False
        self.gyro_fs_sel = self.GYRO_RANGE
        self.accel_fs_sel = self.ACCEL_RANGE
        self.raw_rdy_en = True
        self.enable_bypass()

    def configure(self, rate_hz=None):
        rate = self.NATIVE_RATE_HZ if rate_hz is None else float(rate_hz)
        divider = min(255, max(0, round(self.INTERNAL_RATE_HZ / rate) - 1))
        self.smplrt_div = divider
        return self.INTERNAL_RATE_HZ / (1 + divider)

    def read_imu(self):
        """(accel m/s², gyro rad/s) in chip axes for a new sample, else None."""
        if not self.int_status & 0x01:
            return None
        ax, ay, az, _temp, gx, gy, gz = self.frame
        a = G / self.ACCEL_LSB_PER_G[self.ACCEL_RANGE]
        w = DEG / self.GYRO_LSB_PER_DPS[self.GYRO_RANGE]
        return (ax * a, ay * a, az * a), (gx * w, gy * w, gz * w)
