"""Bosch BNO055 (0x28 / 0x29, CHIP_ID 0x00 = 0xA0), read as a raw 9-axis sensor in AMG mode.

Datasheet BST-BNO055-DS000-14: page 0/1 via PAGE_ID 0x07. Data (page 0, little-endian int16): ACC_DATA 0x08,
MAG_DATA 0x0E, GYR_DATA 0x14; UNIT_SEL 0x3B (bit0 accel 0 = m/s² at 100 LSB per m/s², bit1 gyro 1 = rad/s); mag 16
LSB per µT. The gyro's 900 LSB per rad/s holds in fusion modes only: in AMG the scale is the range of GYR_CONFIG_0
(page 1, 0x0A, bits 2..0; 0 = 2000 dps at power-up) over 2^15, 938.7 LSB per rad/s at 2000 dps (Linux
drivers/iio/imu/bno055/bno055.c, bno055_gyr_scale). OPR_MODE 0x3D: CONFIG 0x00 (power-up mode, outputs zero, the
only mode in which the other registers can be written), AMG 0x07 (non-fusion: data are *uncompensated*), fusion
modes such as NDOF 0x0C (offset-compensated). Switching takes 7 ms from CONFIG and 19 ms into CONFIG.
MAG_OFFSET_X..Z 0x5B..0x60 (1/16 µT per LSB, range ±6400; taken when MAG_OFFSET_Z_MSB is written) and
MAG_RADIUS 0x69..0x6A (±960 LSB; taken when its MSB is written). The BNO055 has no data-ready flag for polling,
so the driver reads on a timer and treats an unchanged magnetometer triple as "no new reading".
"""

from __future__ import annotations

import math
import statistics

from devices.errors import DeviceError

from .bus import PI_CLOCK_STRETCH_REMEDY
from .registers import BankSelect, RegisterDevice, ROVector, RWVector, UnaryStruct

CONFIG, AMG, NDOF = 0x00, 0x07, 0x0C
UNIT_SEL_SI = 0x02                       # m/s², rad/s, degrees, Celsius, Windows orientation
ACCEL_LSB_PER_MS2 = 100.0
GYRO_RANGES_DPS = (2000.0, 1000.0, 500.0, 250.0, 125.0)   # GYR_CONFIG_0 range codes 0..4
MAG_LSB_PER_UT = 16.0
TO_CONFIG_S, FROM_CONFIG_S = 0.019, 0.007
PAGE_ID = 0x07
# Plausibility of what comes back (assumptions, stated): three reads of the same data that all differ, three polls
# running, are no bit error a re-read cures; nine 16-bit values that noise always moves repeat for STUCK_POLLS
# polls (0.5 s) only when the chip or the bus is stuck; a board held or turned by hand reads a median |accel|
# within 0.5-1.5 g over a second, and a median field within 5-200 µT (the Earth's 25-65 µT, plus what a bench
# adds) -- wider than any real case, so only wrong bits trip them.
BAD_READS_LIMIT = 3
STUCK_POLLS = 50
PLAUSIBLE_WINDOW = 100
GRAVITY_RANGE_MS2 = (4.9, 14.7)
FIELD_RANGE_UT = (5.0, 200.0)


class BNO055(RegisterDevice):
    NAME = "BNO055"
    KEY = "bno055"
    ADDRESSES = (0x28, 0x29)
    WHO_AM_I = (0x00, 0xA0)
    NATIVE_RATE_HZ = 100.0               # accel and gyro in AMG
    MAG_RATE_HZ = 10.0                   # datasheet table 3-4: default magnetometer rate outside fusion modes
    HAS_OFFSETS = True
    OFFSET_UT_PER_LSB = 1.0 / MAG_LSB_PER_UT
    OFFSET_LIMIT_LSB = 6400
    RADIUS_LIMIT_LSB = 960
    BOOT_S = 0.85                        # power-on to first answer is about 650 ms
    # The BNO055 stretches the I2C clock (its microcontroller answers late), which the Raspberry Pi's hardware I2C
    # cannot follow: transfers then fail now and then (i2c-bus doc/raspberry-pi-software-i2c.md). Try them again.
    STRETCHES_CLOCK = True
    TRANSFER_TRIES = 4
    BANK_SELECT = BankSelect(PAGE_ID, count=2)

    data = ROVector(0x08, "<9h")         # accel x, y, z, mag x, y, z, gyro x, y, z
    unit_sel = UnaryStruct(0x3B, "B")
    opr_mode = UnaryStruct(0x3D, "B")
    pwr_mode = UnaryStruct(0x3E, "B")
    mag_offsets = RWVector(0x5B, "<3h")
    mag_radius = UnaryStruct(0x69, "<h")
    gyr_config_0 = UnaryStruct(0x0A, "B", bank=1)

    def __init__(self, bus, address, sleep=None):
        super().__init__(bus, address, sleep)
        self._last_mag = None
        self._new_mag = None
        self._polls_since_mag = 0
        self.overruns = 0
        self.overflows = 0
        self.corrected_reads = 0          # reads a second or third read of the same data put right
        self._disagreements = 0
        self._same_polls = 0
        self._previous_words = None
        self._gravity: list[float] = []
        self._field: list[float] = []
        self.gyro_lsb_per_rads = self._amg_gyro_scale(0)

    def set_mode(self, mode):
        current = self.opr_mode & 0x0F
        if current == mode:
            return
        self.opr_mode = mode
        self.sleep(TO_CONFIG_S if mode == CONFIG else FROM_CONFIG_S)

    def setup(self):
        self.set_mode(CONFIG)
        self.pwr_mode = 0x00             # normal power
        self.unit_sel = UNIT_SEL_SI

    @staticmethod
    def _amg_gyro_scale(range_code):
        dps = GYRO_RANGES_DPS[range_code] if range_code < len(GYRO_RANGES_DPS) else GYRO_RANGES_DPS[0]
        return 32768.0 / math.radians(dps)

    def configure(self, rate_hz=None):
        self.gyro_lsb_per_rads = self._amg_gyro_scale(self.gyr_config_0 & 0x07)
        self.set_mode(AMG)
        return self.NATIVE_RATE_HZ

    def _checked_words(self):
        """The data block, read until two reads agree (a third decides): on a host that cannot follow the clock
        stretching the bits come back wrong with no error at all (the Raspberry Pi), and the chip holds its
        registers until the next conversion, so a second read of the same data tells a flipped bit."""
        first, second = tuple(self.data), tuple(self.data)
        if first == second:
            self._disagreements = 0
            return first
        third = tuple(self.data)
        self.corrected_reads += 1
        for a, b in ((first, third), (second, third)):
            if a == b:
                self._disagreements = 0
                return a
        self._disagreements += 1  # a conversion between the reads, or more than one bad read
        if self._disagreements >= BAD_READS_LIMIT:
            raise DeviceError(f"The BNO055 at 0x{self.address:02X} gives a different value at each read of the "
                              f"same data{self._remedy()}.")
        return None

    def _remedy(self) -> str:
        if getattr(self.bus, "cannot_stretch_clock", False):
            return "; " + PI_CLOCK_STRETCH_REMEDY.format(chip=self.NAME)
        return "; check the wiring (short leads, pull-ups) and the power"

    def _check_plausible(self, words) -> None:
        """Stuck or implausible readings: every LSB of nine noisy values the same poll after poll, or a gravity or
        field magnitude no board at rest or turned by hand reads (medians over about a second)."""
        if words == self._previous_words:
            self._same_polls += 1
            if self._same_polls >= STUCK_POLLS:
                raise DeviceError(f"The BNO055 at 0x{self.address:02X} repeats the same readings to the last bit "
                                  f"for {STUCK_POLLS} polls, so its data are stuck{self._remedy()}.")
        else:
            self._same_polls = 0
        self._previous_words = words
        ax, ay, az, mx, my, mz = words[:6]
        self._gravity.append(math.sqrt(ax * ax + ay * ay + az * az) / ACCEL_LSB_PER_MS2)
        if any((mx, my, mz)):
            self._field.append(math.sqrt(mx * mx + my * my + mz * mz) / MAG_LSB_PER_UT)
        if len(self._gravity) >= PLAUSIBLE_WINDOW:
            g = statistics.median(self._gravity)
            self._gravity.clear()
            if not GRAVITY_RANGE_MS2[0] <= g <= GRAVITY_RANGE_MS2[1]:
                raise DeviceError(f"The BNO055 at 0x{self.address:02X} reads gravity as {g:.1f} m/s² (a board "
                                  f"turned by hand reads about 9.8){self._remedy()}.")
        if len(self._field) >= PLAUSIBLE_WINDOW // 10:
            b = statistics.median(self._field)
            self._field.clear()
            if not FIELD_RANGE_UT[0] <= b <= FIELD_RANGE_UT[1]:
                raise DeviceError(f"The BNO055 at 0x{self.address:02X} reads a field of {b:.0f} µT (the Earth's "
                                  f"is 25-65 µT, a disturbed bench within {FIELD_RANGE_UT[1]:g}){self._remedy()}.")

    def read_imu(self):
        """Read on the driver's timer (one call per NATIVE_RATE_HZ period); None until the first conversion."""
        words = self._checked_words()
        if words is None:
            return None
        if not any(words):
            return None  # outputs are zero in CONFIG mode and until the first conversion; gravity never is
        self._check_plausible(words)
        ax, ay, az, mx, my, mz, gx, gy, gz = words
        mag = (mx, my, mz)
        self._polls_since_mag += 1
        if not any(mag):
            w = 1.0 / self.gyro_lsb_per_rads
            return (ax / ACCEL_LSB_PER_MS2, ay / ACCEL_LSB_PER_MS2, az / ACCEL_LSB_PER_MS2), \
                (gx * w, gy * w, gz * w)  # no magnetometer value yet
        # No data-ready flag: a changed triple is new; so is an unchanged one once a magnetometer period has passed.
        if mag != self._last_mag or self._polls_since_mag >= round(self.NATIVE_RATE_HZ / self.MAG_RATE_HZ):
            self._last_mag = mag
            self._polls_since_mag = 0
            self._new_mag = tuple(v / MAG_LSB_PER_UT for v in mag)
        a, w = 1.0 / ACCEL_LSB_PER_MS2, 1.0 / self.gyro_lsb_per_rads
        return (ax * a, ay * a, az * a), (gx * w, gy * w, gz * w)

    def read_mag(self):
        mag, self._new_mag = self._new_mag, None
        return mag

    # --- magnetometer offset registers (CONFIG mode only) ---

    def check_offsets(self, offset_uT, field_uT):
        for v in offset_uT:
            if abs(round(v * MAG_LSB_PER_UT)) > self.OFFSET_LIMIT_LSB:
                raise DeviceError(
                    f"BNO055 magnetometer offsets hold at most ±{self.OFFSET_LIMIT_LSB / MAG_LSB_PER_UT:g} µT "
                    f"per axis; this calibration needs {v:.1f} µT."
                )
        if field_uT is not None and abs(round(field_uT * MAG_LSB_PER_UT)) > self.RADIUS_LIMIT_LSB:
            raise DeviceError(
                f"BNO055 MAG_RADIUS holds at most {self.RADIUS_LIMIT_LSB / MAG_LSB_PER_UT:g} µT; "
                f"this calibration's field strength is {field_uT:.1f} µT."
            )

    def _in_config(self, action):
        previous = self.opr_mode & 0x0F
        self.set_mode(CONFIG)
        try:
            return action()
        finally:
            self.set_mode(previous)

    def write_offsets(self, offset_uT, field_uT=None):
        self.check_offsets(offset_uT, field_uT)

        def write():
            self.mag_offsets = tuple(round(v * MAG_LSB_PER_UT) for v in offset_uT)  # ends with Z MSB: latched
            if field_uT is not None:
                self.mag_radius = round(field_uT * MAG_LSB_PER_UT)

        self._in_config(write)

    def read_offsets(self):
        def read():
            return tuple(self.mag_offsets), self.mag_radius

        offsets, radius = self._in_config(read)
        return tuple(v / MAG_LSB_PER_UT for v in offsets), radius / MAG_LSB_PER_UT
