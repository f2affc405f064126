"""ST LIS3MDL magnetometer (0x1C / 0x1E, WHO_AM_I 0x0F = 0x3D).

CTRL_REG1 0x20: OM (bits 6..5, X/Y performance), DO (bits 4..2, ODR); CTRL_REG2 0x21: FS (bits 6..5, 00 = ±4 gauss,
6842 LSB/gauss); CTRL_REG3 0x22: MD (bits 1..0, 00 continuous; power-up 11 = power-down); CTRL_REG4 0x23: OMZ
(bits 3..2); CTRL_REG5 0x24: BDU bit6. STATUS_REG 0x27: ZYXDA bit3, ZYXOR bit7. OUT_X_L 0x28 .. OUT_Z_H 0x2D,
little-endian. Multi-byte transfers need the MSB of the sub-address set (auto-increment).
"""

from __future__ import annotations

from collections.abc import Callable

from .bus import I2CBus
from .registers import RegisterDevice, ROUnaryStruct, ROVector, RWBits, UnaryStruct

LSB_PER_GAUSS = {0b00: 6842.0, 0b01: 3421.0, 0b10: 2281.0, 0b11: 1711.0}
UT_PER_GAUSS = 100.0
ZYXDA, ZYXOR = 0x08, 0x80


class STMagnetometer(RegisterDevice):
    """What ST's LIS3MDL and LIS2MDL read alike: STATUS_REG's ZYXDA says a new X, Y, Z triple is there, ZYXOR that
    one was overwritten before it was read. Subclasses declare `status` and `data`."""

    status: int
    data: tuple[int, int, int]

    def __init__(self, bus: I2CBus, address: int, sleep: Callable[[float], None] | None = None):
        super().__init__(bus, address, sleep)
        self.overruns = 0
        self.overflows = 0

    def new_counts(self) -> tuple[int, int, int] | None:
        """The new output triple (counts), or None when no new one is ready; overruns are counted."""
        status = self.status
        if not status & ZYXDA:
            return None
        if status & ZYXOR:
            self.overruns += 1
        return self.data


class LIS3MDL(STMagnetometer):
    NAME = "LIS3MDL"
    KEY = "lis3mdl"
    ADDRESSES = (0x1C, 0x1E)
    WHO_AM_I = (0x0F, 0x3D)
    MULTI_READ_FLAG = 0x80
    FULL_SCALE = 0b00                   # ±4 gauss
    RATE_HZ = 80.0

    ctrl_reg1 = UnaryStruct(0x20, "B")
    fs = RWBits(2, 0x21, 5)
    soft_rst = RWBits(1, 0x21, 2)
    ctrl_reg3 = UnaryStruct(0x22, "B")
    ctrl_reg4 = UnaryStruct(0x23, "B")
    ctrl_reg5 = UnaryStruct(0x24, "B")
    status = ROUnaryStruct(0x27, "B")
    data = ROVector(0x28, "<3h")

    def setup(self):
        self.soft_rst = 1
        self.sleep(0.01)
        self.fs = self.FULL_SCALE
        self.ctrl_reg1 = 0b0_11_111_0_0      # X/Y ultra-high-performance, 80 Hz, no FAST_ODR, no self-test
        self.ctrl_reg4 = 0b0000_11_0_0       # Z ultra-high-performance, little-endian
        self.ctrl_reg5 = 0x40                # BDU

    def configure(self, rate_hz=None):
        self.ctrl_reg3 = 0x00                # continuous conversion
        return self.RATE_HZ

    def power_down(self):
        self.ctrl_reg3 = 0x03

    def read_mag(self):
        counts = self.new_counts()
        if counts is None:
            return None
        scale = UT_PER_GAUSS / LSB_PER_GAUSS[self.FULL_SCALE]
        return tuple(c * scale for c in counts)
