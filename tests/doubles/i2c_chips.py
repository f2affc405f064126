"""Register-level fakes of the I2C chips, behaving as their datasheets say, behind an smbus2-compatible bus.

    rig = fake_board("mpu9250", constant_scene(mag=(20, 0, 45)))   # chips fed from a body-frame scene
    board = rig.open()                                             # the real driver, on the fake bus
    board.start_stream(); board.read_samples()

What the fakes model (and drivers must cope with): identity registers and power-up values (AK8963 powered down,
ICM-20948 asleep, BNO055 in CONFIG mode, LIS3MDL/LIS2MDL idle); data-ready flags set when a sample is loaded at
the chip's output rate and cleared by the datasheet's read; overrun flags; byte order and full-scale settings;
read-only registers (writes ignored); auto-increment rules (LIS3MDL only with the sub-address MSB; LSM6 only
with IF_INC); register banks/pages; AK8963/AK09916 answering only behind the host's I2C bypass, and their mode
changes only through power-down; BNO055 ignoring writes outside CONFIG mode; LIS2MDL subtracting its offsets;
a 24Cxx EEPROM with page wrap, write-cycle NAKs and power loss mid-write. Absent or silent addresses raise
OSError(EREMOTEIO), as the Linux i2c-dev driver does for a NAK.

Time comes from a FakeClock shared by the bus, the chips and the driver, so tests never sleep.
A scene is a callable t -> {"accel": m/s², "gyro": rad/s, "mag": µT} (3-tuples, body frame unless the chip's
`chip_from_body` is the identity, in which case they are the chip's own axes).
"""

from __future__ import annotations

import bisect
import ctypes
import errno
import math
import os
import random

from smbus2 import i2c_msg
from smbus2.smbus2 import I2C_M_RD

from devices.clock import VirtualClock
from devices.i2c.axes import IDENTITY, apply, transpose
from devices.i2c.board import open_i2c_board
from devices.i2c.profiles import BoardProfile, parse_chip

G = 9.80665
DEG = math.pi / 180.0


FakeClock = VirtualClock  # shared by the bus, the chips and the driver, so tests never sleep


def _nak():
    return OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))


# --- scenes ---


def constant_scene(accel=(0.0, 0.0, -G), gyro=(0.0, 0.0, 0.0), mag=(20.0, 0.0, 45.0)):
    """A board lying still: the same values at every time."""
    values = {"accel": tuple(accel), "gyro": tuple(gyro), "mag": tuple(mag)}
    return lambda t: values


class RecordingScene:
    """Sample-and-hold playback of recorded rows: the latest row at or before t (mag rows may be NaN = no new)."""

    def __init__(self, t, accel, gyro, mag):
        self.t = [float(v) for v in t]
        self.accel = [tuple(map(float, row)) for row in accel]
        self.gyro = [tuple(map(float, row)) for row in gyro]
        self.mag = []
        last = None
        for row in mag:
            row = tuple(map(float, row))
            if not any(math.isnan(v) for v in row):
                last = row
            self.mag.append(last)
        first = next((m for m in self.mag if m is not None), (0.0, 0.0, 0.0))
        self.mag = [m if m is not None else first for m in self.mag]

    @classmethod
    def from_columns(cls, columns):
        """From a dict of columns t, ax..mz (devices.simulated's SimulatedRecording.columns, or a CSV read)."""
        c = columns
        return cls(c["t"], zip(c["ax"], c["ay"], c["az"]), zip(c["gx"], c["gy"], c["gz"]),
                   zip(c["mx"], c["my"], c["mz"]))  # fmt: skip

    def row(self, t):
        return max(0, bisect.bisect_right(self.t, t + 1e-9) - 1)

    def __call__(self, t):
        i = self.row(t)
        return {"accel": self.accel[i], "gyro": self.gyro[i], "mag": self.mag[i]}


def recording_scene(source):
    """A RecordingScene from a column dict or an object with t, accel, gyro, mag arrays (n x 3)."""
    if isinstance(source, dict):
        return RecordingScene.from_columns(source)
    columns = getattr(source, "columns", None)
    if isinstance(columns, dict):
        return RecordingScene.from_columns(columns)
    return RecordingScene(source.t, source.accel, source.gyro, source.mag)


# --- the bus ---


class FakeI2CBus:
    """An smbus2.SMBus stand-in routing each message by address to an attached fake device.

    adapter_name="bcm2835 (i2c@7e804000)" with stretch_failures=(n, m): the Raspberry Pi's hardware I2C, which
    cannot follow clock stretching (Linux i2c-bcm2835.c: I2C_AQ_NO_CLK_STRETCH; i2c-bus
    doc/raspberry-pi-software-i2c.md names the BNO055): of every m transfers to a chip that stretches the clock,
    n fail with EREMOTEIO (m = 0: all of them).

    stretch_corruption=(n, m): the symptom the Raspberry Pi documentation describes for such a chip (i2c-bus
    doc/raspberry-pi-software-i2c.md, "Clock stretching": the master samples SDA before the slave has set it, so
    bits are read wrong): of every m reads from a stretching chip, n come back complete and acknowledged but with
    one bit flipped, silently. No NAK, nothing to retry on.
    """

    def __init__(self, clock=None, name="fake i2c bus", adapter_name="", stretch_failures=(0, 1),
                 stretch_corruption=(0, 1), seed=0):
        self.clock = clock or FakeClock()
        self.name = name
        self.adapter_name = adapter_name
        self.stretch_failures = stretch_failures
        self.stretch_corruption = stretch_corruption
        self.corrupted = 0                 # reads returned with a flipped bit
        self._rng = random.Random(seed)
        self._stretched = 0
        self.devices = {}
        self.transfers = 0
        self.closed = False

    def attach(self, device, address=None):
        address = device.address if address is None else address
        if address in self.devices:
            raise ValueError(f"address 0x{address:02X} is taken by {self.devices[address]!r}")
        device.address = address
        device.clock = self.clock
        self.devices[address] = device
        if hasattr(device, "reset"):
            device.reset()  # power-up state, timed by the bus clock
        return device

    def detach(self, address):
        """Pull a chip off the bus (a broken wire): its address NAKs from now on."""
        self.devices.pop(address, None)

    def _target(self, address):
        device = self.devices.get(address)
        if device is None:
            raise _nak()
        device.update(self.clock.monotonic())
        if not device.answers():
            raise _nak()
        return device

    def i2c_rdwr(self, *messages):
        """Messages joined by repeated starts, one STOP at the end (as the kernel's I2C_RDWR does)."""
        self.transfers += 1
        if any(getattr(self.devices.get(m.addr), "STRETCHES_CLOCK", False) for m in messages):
            failing, every = self.stretch_failures
            self._stretched += 1
            if failing and (every == 0 or self._stretched % every < failing):
                raise _nak()  # SCL released before the chip was done: the transfer breaks
        touched = []
        try:
            for message in messages:
                device = self._target(message.addr)
                if device not in touched:
                    touched.append(device)
                    device.begin()
                if message.flags & I2C_M_RD:
                    data = bytes(device.read(message.len))
                    data = self._maybe_corrupt(device, data)
                    ctypes.memmove(message.buf, data, message.len)
                else:
                    device.write(bytes(message))
        finally:
            for device in touched:
                device.end()

    def _maybe_corrupt(self, device, data: bytes) -> bytes:
        failing, every = self.stretch_corruption
        if not (failing and data and getattr(device, "STRETCHES_CLOCK", False)):
            return data
        if every != 0 and self._rng.randrange(every) >= failing:
            return data
        self.corrupted += 1
        flipped = bytearray(data)
        i = self._rng.randrange(len(flipped))
        flipped[i] ^= 1 << self._rng.randrange(8)
        return bytes(flipped)

    # smbus-style helpers over i2c_rdwr, for code that uses them instead
    def read_byte_data(self, address, register, force=None):
        read = i2c_msg.read(address, 1)
        self.i2c_rdwr(i2c_msg.write(address, [register]), read)
        return list(read)[0]

    def write_byte_data(self, address, register, value, force=None):
        self.i2c_rdwr(i2c_msg.write(address, [register, value]))

    def read_i2c_block_data(self, address, register, length, force=None):
        if length > 32:
            raise ValueError("SMBus block reads are at most 32 bytes")
        read = i2c_msg.read(address, length)
        self.i2c_rdwr(i2c_msg.write(address, [register]), read)
        return list(read)

    def write_i2c_block_data(self, address, register, data, force=None):
        if len(data) > 32:
            raise ValueError("SMBus block writes are at most 32 bytes")
        self.i2c_rdwr(i2c_msg.write(address, [register, *data]))

    def read_byte(self, address, force=None):
        read = i2c_msg.read(address, 1)
        self.i2c_rdwr(read)
        return list(read)[0]

    def write_byte(self, address, value, force=None):
        self.i2c_rdwr(i2c_msg.write(address, [value]))

    def write_quick(self, address, force=None):
        self.i2c_rdwr(i2c_msg.write(address, []))

    def close(self):
        self.closed = True


# --- devices ---


class FakeDevice:
    """One chip on the bus: begin (START + address ACK), write/read messages, end (STOP)."""

    address = 0

    def __init__(self):
        self.clock = FakeClock()

    def update(self, now):
        """Advance the chip's own time to `now` (load due samples, finish write cycles)."""

    def answers(self):
        return True

    def begin(self):
        pass

    def write(self, data):
        raise NotImplementedError

    def read(self, length):
        raise NotImplementedError

    def end(self):
        pass


class Ticker:
    """Sample instants of a chip running at `rate` Hz from `start`: the n-th sample is due at start + n / rate."""

    def __init__(self):
        self.rate = 0.0
        self.start = 0.0
        self.last = 0

    def restart(self, now, rate):
        self.rate, self.start, self.last = float(rate or 0.0), now, 0

    def stop(self):
        self.rate = 0.0

    def due(self, now):
        """(time of the newest due sample, number of older due samples skipped) or (None, 0)."""
        if self.rate <= 0:
            return None, 0
        n = math.floor((now - self.start) * self.rate + 1e-7)
        if n <= self.last:
            return None, 0
        skipped, self.last = n - self.last - 1, n
        return self.start + n / self.rate, skipped


def counts(value, lsb, limit=32767):
    """A physical value as a saturated two's-complement count."""
    return max(-limit - 1, min(limit, round(value / lsb)))


def _pack16(values, big_endian=False):
    out = bytearray()
    for v in values:
        out += int(v).to_bytes(2, "big" if big_endian else "little", signed=True)
    return bytes(out)


class RegisterChip(FakeDevice):
    """A chip as register banks of 256 bytes with a pointer; subclasses give power-up values and behaviour.

    The first byte of a write message is the register pointer (sub-address); further bytes are written from
    there. Reads continue from the pointer. `next_register` decides the auto-increment.
    """

    NAME = "chip"
    ADDRESS = 0x00
    POWER_ON: dict = {}          # {register: value} or {(bank, register): value}
    READ_ONLY: set = set()       # registers (or (bank, register)) that ignore writes
    BANKS = 1

    def __init__(self, scene=None, chip_from_body=IDENTITY, address=None):
        super().__init__()
        self.address = self.ADDRESS if address is None else address
        self.scene = scene or constant_scene()
        self.chip_from_body = chip_from_body
        self.bank = 0
        self.pointer = 0
        self.history = []        # (t, {"accel"/"gyro"/"mag": body-frame scene value}) for every sample loaded
        self.reset()

    def __repr__(self):
        return f"fake {self.NAME} at 0x{self.address:02X}"

    def reset(self):
        self.regs = [bytearray(256) for _ in range(self.BANKS)]
        for key, value in self.POWER_ON.items():
            bank, register = key if isinstance(key, tuple) else (0, key)
            self.regs[bank][register] = value
        self.bank = 0

    def reg(self, register, bank=None):
        return self.regs[self.bank if bank is None else bank][register]

    def set_reg(self, register, value, bank=None):
        self.regs[self.bank if bank is None else bank][register] = value & 0xFF

    def put(self, register, data, bank=None):
        for i, b in enumerate(data):
            self.set_reg(register + i, b, bank)

    def measure(self, t, kind):
        """The scene's value for `kind` at t, in the chip's axes (also logged in body axes)."""
        body = tuple(self.scene(t)[kind])
        if not self.history or self.history[-1][0] != t:
            self.history.append((t, {}))
        self.history[-1][1][kind] = body
        return apply(self.chip_from_body, body)

    # bus side
    def begin(self):
        self._first = True

    def split_pointer(self, byte):
        """(register, auto-increment on) from the sub-address byte."""
        return byte, True

    def write(self, data):
        if not data:
            return
        self.pointer, self._increment = self.split_pointer(data[0])
        for value in data[1:]:
            self.write_register(self.pointer, value)
            self._advance()

    def read(self, length):
        out = bytearray()
        for _ in range(length):
            out.append(self.read_register(self.pointer))
            self._advance()
        return bytes(out)

    def _advance(self):
        if getattr(self, "_increment", True):
            self.pointer = self.next_register(self.pointer)

    def next_register(self, register):
        return (register + 1) & 0xFF

    def is_read_only(self, register):
        return register in self.READ_ONLY or (self.bank, register) in self.READ_ONLY

    def write_register(self, register, value):
        if self.is_read_only(register):
            return
        if self.on_write(register, value) is not False:
            self.set_reg(register, value)
        self.after_write(register, value)

    def read_register(self, register):
        value = self.reg(register)
        self.on_read(register)
        return value

    # chip behaviour hooks
    def on_write(self, register, value):
        """Return False to refuse (keep the old value)."""

    def after_write(self, register, value):
        pass

    def on_read(self, register):
        pass


# --- InvenSense MPU-9250 and AKM AK8963 ---


class InvenSenseImu(RegisterChip):
    """What the MPU-9250 and ICM-20948 fakes share: conversions on a sample clock that restarts with the rate
    settings, and big-endian counts at the full-scale range the chip is set to."""

    ACCEL_LSB_PER_G = (16384.0, 8192.0, 4096.0, 2048.0)
    GYRO_LSB_PER_DPS = (131.0, 65.5, 32.8, 16.4)

    def __init__(self, scene=None, chip_from_body=IDENTITY, address=None):
        self.ticker = Ticker()
        super().__init__(scene, chip_from_body, address)

    def sample_rate(self):
        raise NotImplementedError

    def reset(self):
        super().reset()
        self.restart_ticker()

    def restart_ticker(self):
        self.ticker.restart(self.clock.monotonic(), self.sample_rate())

    def convert(self, t, accel_range, gyro_range):
        """(accel counts, gyro counts) of the scene at time t."""
        a_lsb = G / self.ACCEL_LSB_PER_G[accel_range]
        g_lsb = DEG / self.GYRO_LSB_PER_DPS[gyro_range]
        return ([counts(v, a_lsb) for v in self.measure(t, "accel")],
                [counts(v, g_lsb) for v in self.measure(t, "gyro")])


class FakeMPU9250(InvenSenseImu):
    NAME = "MPU-9250"
    ADDRESS = 0x68
    POWER_ON = {0x6B: 0x01, 0x75: 0x71}
    READ_ONLY = set(range(0x3A, 0x61)) | {0x75}

    @property
    def bypass_active(self):
        """The auxiliary bus joins the host bus: INT_PIN_CFG BYPASS_EN with USER_CTRL I2C_MST_EN off."""
        return bool(self.reg(0x37) & 0x02) and not self.reg(0x6A) & 0x20

    def sample_rate(self):
        dlpf = self.reg(0x1A) & 0x07
        if self.reg(0x1B) & 0x03:
            return 32000.0
        if dlpf in (0, 7):
            return 8000.0
        return 1000.0 / (1 + self.reg(0x19))

    def after_write(self, register, value):
        if register == 0x6B and value & 0x80:
            self.reset()                       # H_RESET clears itself
        elif register in (0x19, 0x1A, 0x1B, 0x1C, 0x1D, 0x6B):
            self.restart_ticker()

    def on_read(self, register):
        if register == 0x3A:
            self.set_reg(0x3A, self.reg(0x3A) & ~0x01)   # RAW_DATA_RDY_INT clears when INT_STATUS is read

    def update(self, now):
        if self.reg(0x6B) & 0x40:              # SLEEP
            return
        t, _ = self.ticker.due(now)
        if t is None:
            return
        accel, gyro = self.convert(t, (self.reg(0x1C) >> 3) & 3, (self.reg(0x1B) >> 3) & 3)
        words = accel + [0] + gyro  # 0 = 21 °C
        self.put(0x3B, _pack16(words, big_endian=True))
        if self.reg(0x38) & 0x01:
            self.set_reg(0x3A, self.reg(0x3A) | 0x01)


class FakeMPU9255(FakeMPU9250):
    """MPU-9255: the MPU-9250's registers and AK8963, WHO_AM_I 0x73 (Linux inv_mpu_iio.h)."""

    NAME = "MPU-9255"
    POWER_ON = {0x6B: 0x01, 0x75: 0x73}


class FakeAK8963(RegisterChip):
    """AK8963 behind its host's bypass. Fuse ROM ASA readable in fuse mode only; 14/16-bit output (BIT)."""

    NAME = "AK8963"
    ADDRESS = 0x0C
    WIA = (0x00, 0x48)
    POWER_ON = {0x00: 0x48, 0x01: 0x9A}
    READ_ONLY = set(range(0x00, 0x0A)) | {0x10, 0x11, 0x12}
    ST1, DATA, ST2, CNTL, RESET_REG = 0x02, 0x03, 0x09, 0x0A, 0x0B
    RATES = {0x02: 8.0, 0x06: 100.0}
    FUSE_MODE = 0x0F
    OVERFLOW_UT = 4912.0

    def __init__(self, host=None, scene=None, chip_from_body=IDENTITY, asa=(0xB0, 0xB4, 0xA8), address=None):
        self.host = host
        self.asa = tuple(asa) if asa else None
        self.ticker = Ticker()
        self.locked = False
        super().__init__(scene, chip_from_body, address)

    def reset(self):
        super().reset()
        self.mode = 0
        self.locked = False
        self.ticker.stop()

    def answers(self):
        return self.host is None or self.host.bypass_active

    def sensitivity(self, axis):
        return ((self.asa[axis] - 128) / 256.0 + 1.0) if self.asa else 1.0

    def ut_per_lsb(self):
        return 0.15 if self.reg(self.CNTL) & 0x10 else 0.6

    def on_write(self, register, value):
        if register == self.CNTL:
            mode = value & 0x0F
            if self.mode != 0 and mode != 0:
                return False                   # a mode change must pass through power-down
            self.mode = mode
            self.ticker.restart(self.clock.monotonic(), self.RATES.get(mode, 0.0))
            if mode == 0x01:                   # single measurement: one sample, then power-down
                self.ticker.restart(self.clock.monotonic(), 1.0 / 0.0072)
        return None

    def after_write(self, register, value):
        if register == self.RESET_REG and value & 0x01:
            self.reset()

    def read_register(self, register):
        if register in (0x10, 0x11, 0x12):
            return self.asa[register - 0x10] if self.mode == self.FUSE_MODE else 0x00
        return super().read_register(register)

    def on_read(self, register):
        if self.DATA <= register < self.ST2:   # HXL..HZH (AK09916: ..TMPS)
            self.locked = True                 # reading data starts a read that only ST2 ends
            self.set_reg(self.ST1, self.reg(self.ST1) & ~0x01)
        elif register == self.ST2:
            self.locked = False
            self.set_reg(self.ST1, 0x00)       # DRDY and DOR clear

    def update(self, now):
        t, skipped = self.ticker.due(now)
        if t is None:
            return
        if self.mode == 0x01:
            self.ticker.stop()
            self.mode = 0
            self.set_reg(self.CNTL, self.reg(self.CNTL) & 0xF0)
        st1 = self.reg(self.ST1)
        if self.locked:                        # output registers held until ST2 is read: this sample is lost
            self.set_reg(self.ST1, st1 | 0x02)
            return
        field = self.measure(t, "mag")
        lsb = self.ut_per_lsb()
        limit = 32760 if lsb == 0.15 else 8190
        raw = [counts(v / self.sensitivity(i), lsb, limit) for i, v in enumerate(field)]
        overflow = sum(abs(v) for v in field) >= self.OVERFLOW_UT
        self.put(self.DATA, _pack16(raw))
        bitm = 0x10 if lsb == 0.15 else 0x00
        self.set_reg(self.ST2, bitm | (0x08 if overflow else 0x00))
        self.set_reg(self.ST1, 0x01 | (0x02 if (st1 & 0x01 or skipped) else 0x00))


# --- TDK InvenSense ICM-20948 and AKM AK09916 ---


class FakeICM20948(InvenSenseImu):
    NAME = "ICM-20948"
    ADDRESS = 0x68
    BANKS = 4
    POWER_ON = {(0, 0x00): 0xEA, (0, 0x05): 0x40, (0, 0x06): 0x41, (2, 0x01): 0x01, (2, 0x14): 0x01}
    READ_ONLY = {(0, r) for r in [0x00, *range(0x19, 0x1D), *range(0x2D, 0x3B)]}

    def reg(self, register, bank=None):
        if register == 0x7F:
            return self.bank << 4              # REG_BANK_SEL is in every bank
        return super().reg(register, bank)

    @property
    def bypass_active(self):
        return bool(self.reg(0x0F, 0) & 0x02) and not self.reg(0x03, 0) & 0x20

    @property
    def asleep(self):
        return bool(self.reg(0x06, 0) & 0x40)

    def sample_rate(self):
        if not self.reg(0x01, 2) & 0x01:       # GYRO_FCHOICE = 0: DLPF bypassed, 9 kHz
            return 9000.0
        return 1100.0 / (1 + self.reg(0x00, 2))

    def write_register(self, register, value):
        if register == 0x7F:
            self.bank = (value >> 4) & 0x03
            return
        super().write_register(register, value)

    def after_write(self, register, value):
        if self.bank == 0 and register == 0x06 and value & 0x80:
            self.reset()                       # DEVICE_RESET clears itself; bank back to 0
        elif (self.bank, register) in ((2, 0x00), (2, 0x01), (0, 0x06)):
            self.restart_ticker()

    def on_read(self, register):
        if self.bank == 0 and register == 0x1A:
            self.set_reg(0x1A, 0x00, 0)        # INT_STATUS_1 clears on read

    def update(self, now):
        if self.asleep:                         # SLEEP at power-up: no conversions until cleared
            self.ticker.restart(now, self.sample_rate())
            return
        t, _ = self.ticker.due(now)
        if t is None:
            return
        accel, gyro = self.convert(t, (self.reg(0x14, 2) >> 1) & 3, (self.reg(0x01, 2) >> 1) & 3)
        words = accel + gyro
        self.put(0x2D, _pack16(words, big_endian=True), bank=0)
        if self.reg(0x11, 0) & 0x01:
            self.set_reg(0x1A, 0x01, 0)


class FakeAK09916(FakeAK8963):
    """AK09916: WIA1 0x48 / WIA2 0x09, ST1 0x10, HXL 0x11..HZH 0x16, TMPS 0x17, ST2 0x18, CNTL2 0x31, CNTL3 0x32."""

    NAME = "AK09916"
    POWER_ON = {0x00: 0x48, 0x01: 0x09}
    READ_ONLY = set(range(0x00, 0x19))
    ST1, DATA, ST2, CNTL, RESET_REG = 0x10, 0x11, 0x18, 0x31, 0x32
    RATES = {0x02: 10.0, 0x04: 20.0, 0x06: 50.0, 0x08: 100.0}
    FUSE_MODE = None

    def __init__(self, host=None, scene=None, chip_from_body=IDENTITY, address=None):
        super().__init__(host, scene, chip_from_body, asa=None, address=address)

    def on_write(self, register, value):
        if register == self.CNTL:
            mode = value & 0x1F
            if self.mode != 0 and mode != 0:
                return False
            self.mode = mode
            rate = self.RATES.get(mode, 1.0 / 0.0072 if mode == 0x01 else 0.0)
            self.ticker.restart(self.clock.monotonic(), rate)
        return None

    def read_register(self, register):
        return RegisterChip.read_register(self, register)

    def ut_per_lsb(self):
        return 0.15                            # 16-bit only

    def next_register(self, register):
        # Datasheet: 00h..03h then 10h..18h then back to 00h; 30h..32h wraps to 30h.
        if register == 0x03:
            return 0x10
        if register == 0x18:
            return 0x00
        if register == 0x32:
            return 0x30
        return register + 1

    def update(self, now):
        super().update(now)
        self.set_reg(self.ST2, self.reg(self.ST2) & 0x08)   # no BITM bit on the AK09916


# --- ST LSM6DSOX / LSM6DS33 ---


class FakeLSM6DSOX(RegisterChip):
    NAME = "LSM6DSOX"
    ADDRESS = 0x6A
    WHO_AM_I = 0x6C
    READ_ONLY = {0x0F, 0x1E, *range(0x20, 0x2E)}
    ODR_HZ = {0: 0.0, 1: 12.5, 2: 26.0, 3: 52.0, 4: 104.0, 5: 208.0, 6: 416.0, 7: 833.0, 8: 1666.0, 9: 3332.0,
              10: 6664.0}  # fmt: skip
    ACCEL_MG_PER_LSB = {0: 0.061, 1: 0.488, 2: 0.122, 3: 0.244}
    GYRO_MDPS_PER_LSB = {0: 8.75, 1: 17.50, 2: 35.0, 3: 70.0}

    def __init__(self, scene=None, chip_from_body=IDENTITY, address=None):
        self.accel_ticker, self.gyro_ticker = Ticker(), Ticker()
        super().__init__(scene, chip_from_body, address)

    @property
    def POWER_ON(self):
        return {0x0F: self.WHO_AM_I, 0x12: 0x04}   # CTRL3_C: IF_INC set at power-up

    def reset(self):
        super().reset()
        self.accel_ticker.stop()
        self.gyro_ticker.stop()

    def _advance(self):
        if self.reg(0x12) & 0x04:              # IF_INC
            self.pointer = self.next_register(self.pointer)

    def after_write(self, register, value):
        now = self.clock.monotonic()
        if register == 0x12 and value & 0x01:
            self.reset()                       # SW_RESET
        elif register == 0x10:
            self.accel_ticker.restart(now, self.ODR_HZ.get(value >> 4, 0.0))
        elif register == 0x11:
            self.gyro_ticker.restart(now, self.ODR_HZ.get(value >> 4, 0.0))

    def on_read(self, register):
        if 0x22 <= register <= 0x27:
            self.set_reg(0x1E, self.reg(0x1E) & ~0x02)   # GDA
        elif 0x28 <= register <= 0x2D:
            self.set_reg(0x1E, self.reg(0x1E) & ~0x01)   # XLDA

    def update(self, now):
        t, _ = self.gyro_ticker.due(now)
        if t is not None:
            lsb = self.GYRO_MDPS_PER_LSB[(self.reg(0x11) >> 2) & 3] * 1e-3 * DEG
            self.put(0x22, _pack16(counts(v, lsb) for v in self.measure(t, "gyro")))
            self.set_reg(0x1E, self.reg(0x1E) | 0x02)
        t, _ = self.accel_ticker.due(now)
        if t is not None:
            lsb = self.ACCEL_MG_PER_LSB[(self.reg(0x10) >> 2) & 3] * 1e-3 * G
            self.put(0x28, _pack16(counts(v, lsb) for v in self.measure(t, "accel")))
            self.set_reg(0x1E, self.reg(0x1E) | 0x01)


class FakeLSM6DS33(FakeLSM6DSOX):
    NAME = "LSM6DS33"
    WHO_AM_I = 0x69


class FakeLSM6DS3TRC(FakeLSM6DSOX):
    """LSM6DS3TR-C (Feather Sense): WHO_AM_I 0x6A, the LSM6DS3 register layout used here."""

    NAME = "LSM6DS3TR-C"
    WHO_AM_I = 0x6A


# --- ST LIS3MDL and LIS2MDL ---


class STMagnetometer(RegisterChip):
    """What the LIS3MDL and LIS2MDL fakes share: conversions on a clock set by the mode register, a single
    conversion that powers the chip down afterwards (MD bits 11), and a status register whose data-ready bits
    (with overrun bits when a reading was missed) clear when the output block is read."""

    MODE_REGISTER = STATUS_REGISTER = OUT_REGISTER = 0x00

    def __init__(self, scene=None, chip_from_body=IDENTITY, address=None):
        self.ticker = Ticker()
        super().__init__(scene, chip_from_body, address)

    def reset(self):
        super().reset()
        self.ticker.stop()

    def output(self, t):
        """The output block's bytes for the scene at time t."""
        raise NotImplementedError

    def on_read(self, register):
        if self.OUT_REGISTER <= register <= self.OUT_REGISTER + 5:
            self.set_reg(self.STATUS_REGISTER, 0x00)

    def update(self, now):
        t, skipped = self.ticker.due(now)
        if t is None:
            return
        if self.reg(self.MODE_REGISTER) & 0x03 == 1:   # single: back to power-down after one conversion
            self.set_reg(self.MODE_REGISTER, self.reg(self.MODE_REGISTER) | 0x03)
            self.ticker.stop()
        self.put(self.OUT_REGISTER, self.output(t))
        overrun = 0xF0 if (self.reg(self.STATUS_REGISTER) & 0x08 or skipped) else 0x00
        self.set_reg(self.STATUS_REGISTER, 0x0F | overrun)


class FakeLIS3MDL(STMagnetometer):
    NAME = "LIS3MDL"
    ADDRESS = 0x1C
    POWER_ON = {0x0F: 0x3D, 0x20: 0x10, 0x22: 0x03}
    READ_ONLY = {0x0F, *range(0x27, 0x30), 0x31}
    MODE_REGISTER, STATUS_REGISTER, OUT_REGISTER = 0x22, 0x27, 0x28
    DO_HZ = (0.625, 1.25, 2.5, 5.0, 10.0, 20.0, 40.0, 80.0)
    FAST_ODR_HZ = (1000.0, 560.0, 300.0, 155.0)     # by OM: low-power, medium, high, ultra-high performance
    LSB_PER_GAUSS = (6842.0, 3421.0, 2281.0, 1711.0)

    def split_pointer(self, byte):
        return byte & 0x7F, bool(byte & 0x80)      # auto-increment only with the sub-address MSB set

    def next_register(self, register):
        return 0x28 if register == 0x2D else register + 1   # the output block wraps from OUT_Z_H to OUT_X_L

    def rate(self):
        ctrl1, md = self.reg(0x20), self.reg(0x22) & 0x03
        if md >= 2:
            return 0.0
        if md == 1:
            return 1.0 / 0.0125                    # single conversion
        if ctrl1 & 0x02:
            return self.FAST_ODR_HZ[(ctrl1 >> 5) & 3]
        return self.DO_HZ[(ctrl1 >> 2) & 7]

    def after_write(self, register, value):
        if register == 0x21 and value & 0x04:
            self.reset()                           # SOFT_RST
        elif register in (0x20, 0x22):
            self.ticker.restart(self.clock.monotonic(), self.rate())

    def output(self, t):
        lsb = 100.0 / self.LSB_PER_GAUSS[(self.reg(0x21) >> 5) & 3]
        raw = [counts(v, lsb) for v in self.measure(t, "mag")]
        return _pack16(raw, big_endian=bool(self.reg(0x23) & 0x02))


class FakeLIS2MDL(STMagnetometer):
    NAME = "LIS2MDL"
    ADDRESS = 0x1E
    POWER_ON = {0x4F: 0x40, 0x60: 0x03}
    READ_ONLY = {0x4F, 0x64, *range(0x67, 0x70)}
    MODE_REGISTER, STATUS_REGISTER, OUT_REGISTER = 0x60, 0x67, 0x68
    ODR_HZ = (10.0, 20.0, 50.0, 100.0)
    UT_PER_LSB = 0.15

    def offsets(self):
        return tuple(int.from_bytes(bytes(self.regs[0][r:r + 2]), "little", signed=True) for r in (0x45, 0x47, 0x49))

    def rate(self):
        cfg = self.reg(0x60)
        md = cfg & 0x03
        if md >= 2:
            return 0.0
        return 1.0 / 0.01 if md == 1 else self.ODR_HZ[(cfg >> 2) & 3]

    def after_write(self, register, value):
        if register == 0x60 and value & 0x20:
            self.reset()                           # SOFT_RST: configuration and user (offset) registers
        elif register == 0x60:
            self.ticker.restart(self.clock.monotonic(), self.rate())

    def output(self, t):
        field = self.measure(t, "mag")
        raw = [max(-32768, min(32767, counts(v, self.UT_PER_LSB) - o)) for v, o in zip(field, self.offsets())]
        return _pack16(raw)


# --- Bosch BNO055 ---


class FakeBNO055(RegisterChip):
    """BNO055 with pages 0/1, CONFIG-only writes, latched offsets, raw data in AMG, compensated in fusion modes."""

    NAME = "BNO055"
    ADDRESS = 0x28
    BANKS = 2
    STRETCHES_CLOCK = True
    POWER_ON = {(0, 0x00): 0xA0, (0, 0x01): 0xFB, (0, 0x02): 0x32, (0, 0x03): 0x0F, (0, 0x04): 0x11, (0, 0x05): 0x03,
                (0, 0x06): 0x15, (0, 0x36): 0x0F, (0, 0x3B): 0x80, (0, 0x41): 0x24, (1, 0x08): 0x0D,
                (1, 0x09): 0x6B, (1, 0x0A): 0x38}  # fmt: skip
    READ_ONLY = {(0, r) for r in [*range(0x00, 0x07), *range(0x08, 0x3B)]}
    ANY_MODE_WRITABLE = {(0, 0x07), (1, 0x07), (0, 0x3D), (1, 0x0F), (1, 0x10)}   # PAGE_ID, OPR_MODE, INT_MSK, INT_EN
    CONFIG = 0x00
    FUSION_MODES = range(0x08, 0x0D)
    GYRO_RANGES_DPS = (2000.0, 1000.0, 500.0, 250.0, 125.0, 2000.0, 2000.0, 2000.0)

    def __init__(self, scene=None, chip_from_body=IDENTITY, address=None, mag_rate_hz=10.0):
        self.imu_ticker, self.mag_ticker = Ticker(), Ticker()
        self.mag_rate_hz = mag_rate_hz
        self.ignored_writes = 0
        super().__init__(scene, chip_from_body, address)

    def reset(self):
        super().reset()
        self.mag_offset = (0, 0, 0)            # the values the chip uses (taken when MAG_OFFSET_Z_MSB is written)
        self.mag_radius = 0
        self.imu_ticker.stop()
        self.mag_ticker.stop()

    @property
    def mode(self):
        return self.reg(0x3D, 0) & 0x0F

    def reg(self, register, bank=None):
        if register == 0x07:
            return self.bank
        return super().reg(register, bank)

    def write_register(self, register, value):
        if register == 0x07:
            self.bank = value & 0x01
            return
        if self.mode != self.CONFIG and (self.bank, register) not in self.ANY_MODE_WRITABLE:
            self.ignored_writes += 1           # the chip takes these only in CONFIG mode
            return
        super().write_register(register, value)

    def after_write(self, register, value):
        if self.bank != 0:
            return
        now = self.clock.monotonic()
        if register == 0x60:
            self.mag_offset = self._words(0x5B)
        elif register == 0x6A:
            self.mag_radius = self._words(0x69, 1)[0]
        elif register == 0x3F and value & 0x20:
            self.reset()                       # SYS_TRIGGER RST_SYS
        elif register == 0x3D:
            if self.mode == self.CONFIG:
                self.imu_ticker.stop()
                self.mag_ticker.stop()
                self.put(0x08, bytes(0x33 - 0x08), bank=0)   # outputs read zero in CONFIG mode
            else:
                self.imu_ticker.restart(now, 100.0)
                self.mag_ticker.restart(now, 20.0 if self.mode in self.FUSION_MODES else self.mag_rate_hz)

    def _words(self, register, n=3):
        raw = bytes(self.regs[0][register:register + 2 * n])
        return tuple(int.from_bytes(raw[2 * i:2 * i + 2], "little", signed=True) for i in range(n))

    def update(self, now):
        if self.mode == self.CONFIG:
            return
        unit = self.reg(0x3B, 0)
        t, _ = self.imu_ticker.due(now)
        if t is not None:
            accel, gyro = self.measure(t, "accel"), self.measure(t, "gyro")
            a_lsb = G * 1e-3 if unit & 0x01 else 0.01         # 1 LSB = 1 mg, or 100 LSB per m/s²
            if self.mode in self.FUSION_MODES:
                g_lsb = 1.0 / 900.0 if unit & 0x02 else DEG / 16.0   # 900 LSB per rad/s, or 16 LSB per dps
            else:
                # Outside fusion the gyro range sets the scale: range / 2^15 (Linux drivers/iio/imu/bno055/bno055.c,
                # bno055_gyr_scale; GYR_CONFIG_0 bits 2..0: 0 = 2000, 1 = 1000, 2 = 500, 3 = 250, 4 = 125 dps).
                g_lsb = self.GYRO_RANGES_DPS[self.reg(0x0A, 1) & 0x07] * DEG / 32768.0
            self.put(0x08, _pack16(counts(v, a_lsb) for v in accel), bank=0)
            self.put(0x14, _pack16(counts(v, g_lsb) for v in gyro), bank=0)
        t, _ = self.mag_ticker.due(now)
        if t is not None:
            raw = [counts(v, 1.0 / 16.0) for v in self.measure(t, "mag")]
            if self.mode in self.FUSION_MODES:    # fusion output is offset-compensated, non-fusion is not
                raw = [r - o for r, o in zip(raw, self.mag_offset)]
            self.put(0x0E, _pack16(raw), bank=0)


# --- a chip that is none of ours ---


class FakeDS3231(RegisterChip):
    """A DS3231 real-time clock at 0x68 (where an MPU-9250 / ICM-20948 would be), as on many Raspberry Pi hats.

    Maxim DS3231 datasheet: timekeeping and control registers 0x00..0x12, pointer wraps after 0x12. Any data byte
    written to it is logged in `data_writes`: a detector that writes here may stop or reset the user's clock.
    """

    NAME = "DS3231"
    ADDRESS = 0x68
    POWER_ON = {0x00: 0x25, 0x01: 0x59, 0x02: 0x23, 0x03: 0x01, 0x04: 0x14, 0x05: 0x12, 0x06: 0x26, 0x0E: 0x1C}

    def __init__(self, address=None):
        self.data_writes = []
        super().__init__(None, IDENTITY, address)

    def split_pointer(self, byte):
        return byte % 0x13, True

    def next_register(self, register):
        return (register + 1) % 0x13

    def write_register(self, register, value):
        self.data_writes.append((register, value))
        super().write_register(register, value)


# --- 24Cxx EEPROM ---


class FakeEeprom24C(FakeDevice):
    """A 24Cxx: page writes that wrap inside the page, programmed at STOP for `write_cycle_s` (NAK meanwhile).

    cut_power_after(n): the next write cycles program only n more bytes, then the chip loses power (a torn page:
    the rest of that page keeps its old bytes) and NAKs everything until power_on().
    """

    def __init__(self, size=256, page_size=8, address_bytes=1, write_cycle_s=0.005, address=0x50,
                 write_protected=False):
        super().__init__()
        # WP pin high: every byte is acknowledged, none programmed, no write cycle (Microchip 24xx datasheets)
        self.write_protected = write_protected
        self.address = address
        self.memory = bytearray(b"\xff" * size)
        self.size, self.page_size, self.address_bytes = size, page_size, address_bytes
        self.write_cycle_s = write_cycle_s
        self.pointer = 0
        self.busy_until = -1.0
        self.powered = True
        self.power_budget = None
        self.write_cycles = 0
        self.now = 0.0

    def update(self, now):
        self.now = now

    def answers(self):
        return self.powered and self.now >= self.busy_until

    def cut_power_after(self, n_bytes):
        self.power_budget = int(n_bytes)

    def power_on(self):
        self.powered = True
        self.power_budget = None
        self.busy_until = -1.0

    def begin(self):
        self._page_buffer = {}

    def write(self, data):
        header, payload = data[:self.address_bytes], data[self.address_bytes:]
        if len(header) < self.address_bytes:
            return
        self.pointer = int.from_bytes(header, "big") % self.size
        page_start = self.pointer - self.pointer % self.page_size
        for i, value in enumerate(payload):
            self._page_buffer[page_start + (self.pointer - page_start + i) % self.page_size] = value  # page wrap

    def read(self, length):
        out = bytearray()
        for _ in range(length):
            out.append(self.memory[self.pointer])
            self.pointer = (self.pointer + 1) % self.size   # sequential reads roll over the whole array
        return bytes(out)

    def end(self):
        if not self._page_buffer or self.write_protected:
            self._page_buffer = {}
            return
        self.write_cycles += 1
        self.busy_until = self.now + self.write_cycle_s
        for address in sorted(self._page_buffer):
            if self.power_budget is not None:
                if self.power_budget <= 0:
                    self.powered = False       # power lost mid-page: the remaining bytes keep their old values
                    break
                self.power_budget -= 1
            self.memory[address] = self._page_buffer[address]
        self._page_buffer = {}


# --- whole boards ---


class FakeRig:
    """A fake bus with the chips of one board, fed from one body-frame scene."""

    def __init__(self, bus, chips, eeprom, profile):
        self.bus = bus
        self.clock = bus.clock
        self.chips = chips
        self.eeprom = eeprom
        self.profile = profile

    def open(self, **options):
        """open_i2c_board on this bus with the rig's clock (inline polling)."""
        if self.eeprom is not None and "eeprom" not in options:
            options["eeprom"] = self.eeprom_type   # what a user of this board names
        return open_i2c_board(self.bus, clock=self.clock, **options)

    @property
    def eeprom_type(self):
        sizes = {256: "24c02", 512: "24c04", 4096: "24c32", 8192: "24c64", 32768: "24c256"}
        return f"{sizes[self.eeprom.size]}@0x{self.eeprom.address:02X}"


def fake_board(chip="mpu9250", scene=None, *, clock=None, profile=None, eeprom=True, imu_address=None,
               mag_address=None):  # fmt: skip
    """A FakeRig for chip ("mpu9250", "icm20948", "bno055", "lsm6dsox+lis3mdl", ...) whose chips see `scene`
    (body frame) through the board profile, so the driver with the same profile returns the scene's values.

    eeprom: True (a blank 24C02 at 0x50), False, or a FakeEeprom24C.
    """
    imu_key, mag_key = parse_chip(chip)
    mag_key = mag_key or "lis3mdl"
    board_profile = BoardProfile.build(imu_key, mag_key, profile)
    scene = scene or constant_scene()
    imu_frame, mag_frame = transpose(board_profile.imu), transpose(board_profile.mag)
    bus = FakeI2CBus(clock or FakeClock())
    chips = {}
    if imu_key == "mpu9250":
        host = chips["mpu9250"] = FakeMPU9250(scene, imu_frame, imu_address)
        chips["ak8963"] = FakeAK8963(host, scene, mag_frame)
    elif imu_key == "icm20948":
        host = chips["icm20948"] = FakeICM20948(scene, imu_frame, imu_address)
        chips["ak09916"] = FakeAK09916(host, scene, mag_frame)
    elif imu_key == "bno055":
        chips["bno055"] = FakeBNO055(scene, imu_frame, imu_address)
    else:
        imu_class = {"lsm6dsox": FakeLSM6DSOX, "lsm6ds33": FakeLSM6DS33, "lsm6ds3trc": FakeLSM6DS3TRC}[imu_key]
        chips[imu_key] = imu_class(scene, imu_frame, imu_address)
        mag_class = FakeLIS3MDL if mag_key == "lis3mdl" else FakeLIS2MDL
        chips[mag_key] = mag_class(scene, mag_frame, mag_address)
    for fake in chips.values():
        bus.attach(fake)
    rom = FakeEeprom24C() if eeprom is True else (eeprom or None)
    if rom is not None:
        bus.attach(rom)
    return FakeRig(bus, chips, rom, board_profile)
