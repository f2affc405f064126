"""TDK InvenSense ICM-20948 accelerometer + gyroscope (datasheet DS-000189 rev 1.3).

Four register banks chosen by REG_BANK_SEL (0x7F, bits 5..4, present in every bank). Bank 0: WHO_AM_I 0x00 = 0xEA,
USER_CTRL 0x03 (bit5 I2C_MST_EN), PWR_MGMT_1 0x06 (power-up 0x41: SLEEP set), INT_PIN_CFG 0x0F (bit1 BYPASS_EN),
INT_ENABLE_1 0x11 / INT_STATUS_1 0x1A (bit0 RAW_DATA_0_RDY), ACCEL_XOUT_H 0x2D .. GYRO_ZOUT_L 0x38 big-endian.
Bank 2: GYRO_SMPLRT_DIV 0x00 (rate 1.1 kHz / (1 + div)), GYRO_CONFIG_1 0x01, ACCEL_SMPLRT_DIV 0x10-0x11
(1.125 kHz / (1 + div)), ACCEL_CONFIG 0x14.
"""

from __future__ import annotations

from .mpu9250 import DEG, G
from .registers import AuxiliaryBusHost, BankSelect, ROUnaryStruct, ROVector, RWBit, RWBits, UnaryStruct

REG_BANK_SEL = 0x7F


class ICM20948(AuxiliaryBusHost):
    NAME = "ICM-20948"
    KEY = "icm20948"
    ADDRESSES = (0x68, 0x69)
    WHO_AM_I = (0x00, 0xEA)
    ACCEL_LSB_PER_G = (16384.0, 8192.0, 4096.0, 2048.0)
    GYRO_LSB_PER_DPS = (131.0, 65.5, 32.8, 16.4)
    ACCEL_RANGE, GYRO_RANGE = 1, 1
    GYRO_BASE_HZ, ACCEL_BASE_HZ = 1100.0, 1125.0
    NATIVE_RATE_HZ = 100.0
    BANK_SELECT = BankSelect(REG_BANK_SEL, shift=4, count=4)

    i2c_mst_en = RWBit(0x03, 5)
    pwr_mgmt_1 = UnaryStruct(0x06, "B")
    bypass_en = RWBit(0x0F, 1)
    raw_rdy_en = RWBit(0x11, 0)
    int_status_1 = ROUnaryStruct(0x1A, "B")
    data = ROVector(0x2D, ">6h")           # accel x, y, z, gyro x, y, z
    gyro_smplrt_div = UnaryStruct(0x00, "B", bank=2)
    gyro_dlpfcfg = RWBits(3, 0x01, 3, bank=2)
    gyro_fs_sel = RWBits(2, 0x01, 1, bank=2)
    gyro_fchoice = RWBit(0x01, 0, bank=2)
    accel_smplrt_div = UnaryStruct(0x10, ">H", bank=2)   # ACCEL_SMPLRT_DIV_1 (bits 11..8), _2 (bits 7..0)
    accel_dlpfcfg = RWBits(3, 0x14, 3, bank=2)
    accel_fs_sel = RWBits(2, 0x14, 1, bank=2)
    accel_fchoice = RWBit(0x14, 0, bank=2)

    def setup(self):
        self.pwr_mgmt_1 = 0x80            # DEVICE_RESET (the bank register resets to 0 too)
        self.forget_bank()
        self.sleep(0.1)
        self.pwr_mgmt_1 = 0x01            # clear SLEEP (set at power-up), auto clock
        self.sleep(0.01)
        self.gyro_fs_sel = self.GYRO_RANGE
        self.gyro_dlpfcfg = 3
        self.gyro_fchoice = True          # DLPF on, so the sample-rate dividers apply
        self.accel_fs_sel = self.ACCEL_RANGE
        self.accel_dlpfcfg = 3
        self.accel_fchoice = True
        self.raw_rdy_en = True
        self.enable_bypass()

    def configure(self, rate_hz=None):
        rate = self.NATIVE_RATE_HZ if rate_hz is None else float(rate_hz)
        gyro_div = min(255, max(0, round(self.GYRO_BASE_HZ / rate) - 1))
        accel_div = min(4095, max(0, round(self.ACCEL_BASE_HZ / rate) - 1))
        self.gyro_smplrt_div = gyro_div
        self.accel_smplrt_div = accel_div
        return self.GYRO_BASE_HZ / (1 + gyro_div)

    def read_imu(self):
        if not self.int_status_1 & 0x01:
            return None
        ax, ay, az, gx, gy, gz = self.data
        a = G / self.ACCEL_LSB_PER_G[self.ACCEL_RANGE]
        w = DEG / self.GYRO_LSB_PER_DPS[self.GYRO_RANGE]
        return (ax * a, ay * a, az * a), (gx * w, gy * w, gz * w)
