"""AKM magnetometers inside InvenSense 9-axis parts: AK8963 (MPU-9250) and AK09916 (ICM-20948).

Both answer at 0x0C only once their host chip's I2C bypass is on. Read sequence (datasheets): poll ST1
DRDY; read HXL..HZH (little-endian int16) and then ST2, whose read ends the data read and releases the
output registers; ST2 HOFL means the field overflowed and the values are invalid. Mode changes go
through power-down with a >= 100 µs pause.
"""

from __future__ import annotations

import struct

from .registers import RegisterDevice, ROBit, ROUnaryStruct, UnaryStruct

MODE_CHANGE_PAUSE_S = 0.001  # datasheets: at least 100 µs in power-down before another mode
DRDY, DOR = 0x01, 0x02
HOFL = 0x08
_DATA = struct.Struct("<3hxB")  # HXL..HZH, one register skipped, ST2 (AK09916: TMPS dummy before ST2)


class AK8963(RegisterDevice):
    """AK8963: WIA 0x48, 16-bit continuous mode 2 (100 Hz), sensitivity adjustment from fuse ROM."""

    NAME = "AK8963"
    KEY = "ak8963"
    ADDRESSES = (0x0C,)
    WHO_AM_I = (0x00, 0x48)
    UT_PER_LSB = 0.15           # 16-bit output
    RATE_HZ = 100.0

    wia = ROUnaryStruct(0x00, "B")
    st1 = ROUnaryStruct(0x02, "B")
    data_ready = ROBit(0x02, 0)
    cntl1 = UnaryStruct(0x0A, "B")   # bit4 BIT (1 = 16-bit), bits 3..0 MODE
    cntl2 = UnaryStruct(0x0B, "B")   # bit0 SRST

    MODE_POWER_DOWN = 0x00
    MODE_CONTINUOUS_2 = 0x16        # 16-bit, continuous measurement mode 2 (100 Hz)
    MODE_FUSE_ROM = 0x0F
    ASA_REGISTER = 0x10             # ASAX, ASAY, ASAZ
    ST1_REGISTER, DATA_REGISTER = 0x02, 0x03

    def __init__(self, bus, address=0x0C, sleep=None):
        super().__init__(bus, address, sleep)
        self.adjust = (1.0, 1.0, 1.0)
        self.overflows = 0
        self.overruns = 0

    def _set_mode(self, mode):
        self.cntl1 = self.MODE_POWER_DOWN
        self.sleep(MODE_CHANGE_PAUSE_S)
        if mode != self.MODE_POWER_DOWN:
            self.cntl1 = mode
            self.sleep(MODE_CHANGE_PAUSE_S)

    def setup(self):
        # Sensitivity adjustment: Hadj = H * ((ASA - 128) * 0.5 / 128 + 1), ASA readable in fuse ROM mode only.
        self._set_mode(self.MODE_FUSE_ROM)
        asa = self.read_registers(self.ASA_REGISTER, 3)
        ax, ay, az = ((a - 128) / 256.0 + 1.0 for a in asa)
        self.adjust = (ax, ay, az)
        self._set_mode(self.MODE_POWER_DOWN)

    def configure(self, rate_hz=None):
        self._set_mode(self.MODE_CONTINUOUS_2)
        return self.RATE_HZ

    def power_down(self):
        self._set_mode(self.MODE_POWER_DOWN)

    def read_mag(self):
        """The new field in µT (chip axes), or None when no new data or the reading overflowed."""
        st1 = self.read_registers(self.ST1_REGISTER, 1)[0]
        if not st1 & DRDY:
            return None
        if st1 & DOR:
            self.overruns += 1
        x, y, z, st2 = self._read_data()
        if st2 & HOFL:
            self.overflows += 1
            return None
        return tuple(c * self.UT_PER_LSB * a for c, a in zip((x, y, z), self.adjust))

    def _read_data(self):
        # AK8963: HXL..HZH then ST2 directly (7 bytes); unpack with the same layout by inserting a pad byte.
        raw = self.read_registers(self.DATA_REGISTER, 7)
        return _DATA.unpack(raw[:6] + b"\0" + raw[6:])


class AK09916(AK8963):
    """AK09916: WIA2 0x09, 16-bit only, continuous mode 4 (100 Hz), no fuse ROM."""

    NAME = "AK09916"
    KEY = "ak09916"
    WHO_AM_I = (0x01, 0x09)
    cntl1 = UnaryStruct(0x31, "B")   # the AK09916 calls it CNTL2: MODE[4:0]
    cntl2 = UnaryStruct(0x32, "B")   # CNTL3: SRST
    MODE_CONTINUOUS_2 = 0x08         # continuous measurement mode 4: 100 Hz
    ST1_REGISTER, DATA_REGISTER = 0x10, 0x11

    def setup(self):
        self._set_mode(self.MODE_POWER_DOWN)

    def _read_data(self):
        return _DATA.unpack(self.read_registers(self.DATA_REGISTER, 8))  # HXL..HZH, TMPS, ST2
