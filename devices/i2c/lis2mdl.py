"""ST LIS2MDL magnetometer (0x1E, WHO_AM_I 0x4F = 0x40), 1.5 mgauss/LSB = 0.15 µT/LSB.

OFFSET_X/Y/Z_REG_L/H (0x45..0x4A): hard-iron offsets, two's complement in the output's units, which the chip
subtracts from every reading. CFG_REG_A 0x60: COMP_TEMP_EN bit7, SOFT_RST bit5, ODR bits 3..2 (10/20/50/100 Hz),
MD bits 1..0 (00 continuous; power-up 11 = idle). CFG_REG_C 0x62: BDU bit4. STATUS_REG 0x67: Zyxda bit3,
Zyxor bit7. OUTX_L_REG 0x68 .. OUTZ_H_REG 0x6D little-endian; the address auto-increments on its own.
The registers are volatile: the offsets are lost at power-off.
"""

from __future__ import annotations

from devices.errors import DeviceError

from .lis3mdl import STMagnetometer
from .registers import ROUnaryStruct, ROVector, RWBits, RWVector, UnaryStruct


class LIS2MDL(STMagnetometer):
    NAME = "LIS2MDL"
    KEY = "lis2mdl"
    ADDRESSES = (0x1E,)
    WHO_AM_I = (0x4F, 0x40)
    UT_PER_LSB = 0.15
    RATE_HZ = 100.0
    HAS_OFFSETS = True
    OFFSET_UT_PER_LSB = 0.15
    OFFSET_LIMIT_LSB = 32767

    offsets = RWVector(0x45, "<3h")
    cfg_reg_a = UnaryStruct(0x60, "B")
    soft_rst = RWBits(1, 0x60, 5)
    cfg_reg_c = UnaryStruct(0x62, "B")
    status = ROUnaryStruct(0x67, "B")
    data = ROVector(0x68, "<3h")

    def __init__(self, bus, address=0x1E, sleep=None):
        super().__init__(bus, address, sleep)
        self.offset_lsb = (0, 0, 0)

    def setup(self):
        # A soft reset would clear the offset registers; they hold whatever the last commit put there, so keep them.
        self.cfg_reg_c = 0x10                # BDU
        self.offset_lsb = tuple(self.offsets)

    def configure(self, rate_hz=None):
        self.cfg_reg_a = 0b1_0_0_0_11_00     # temperature compensation on, 100 Hz, continuous
        return self.RATE_HZ

    def power_down(self):
        self.cfg_reg_a = 0b1_0_0_0_11_11

    def read_mag(self):
        """The field the sensor measured (µT, chip axes): the chip's output plus the offsets it subtracted."""
        counts = self.new_counts()
        if counts is None:
            return None
        return tuple((c + o) * self.UT_PER_LSB for c, o in zip(counts, self.offset_lsb))

    def check_offsets(self, offset_uT, field_uT=None):
        for v in offset_uT:
            if abs(round(v / self.OFFSET_UT_PER_LSB)) > self.OFFSET_LIMIT_LSB:
                raise DeviceError(
                    f"LIS2MDL offset registers hold at most ±4915 µT; this calibration needs {v:.1f} µT."
                )

    def write_offsets(self, offset_uT, field_uT=None):
        self.check_offsets(offset_uT)
        lsb = tuple(round(v / self.OFFSET_UT_PER_LSB) for v in offset_uT)
        self.offsets = lsb
        self.offset_lsb = tuple(self.offsets)   # read back: what the chip really holds

    def read_offsets(self):
        """(hard-iron offset µT in chip axes, None: the LIS2MDL keeps no field strength)."""
        self.offset_lsb = tuple(self.offsets)
        return tuple(v * self.OFFSET_UT_PER_LSB for v in self.offset_lsb), None
