"""Register maps declared as data, in the style of Adafruit's CircuitPython Register library.

A chip driver is a `RegisterDevice` subclass whose class attributes are descriptors:

    class Chip(RegisterDevice):
        who_am_i = ROUnaryStruct(0x0F, "B")
        odr = RWBits(4, 0x10, 4)          # bits 7..4 of register 0x10
        accel = ROVector(0x28, "<3h")      # three little-endian int16 from 0x28 (one auto-increment read)

Reading an attribute reads the chip; assigning writes it (read-modify-write for bit fields).
`bank=` selects a register bank/page first (ICM-20948 REG_BANK_SEL, BNO055 PAGE_ID).
"""

from __future__ import annotations

import struct
import time

from devices.errors import DeviceError


class ChipMismatch(DeviceError):
    """The identity register of a chip does not hold the value its datasheet gives."""


class _Register:
    def __init__(self, register, *, bank=0):
        self.register = register
        self.bank = bank
        self.name = f"register 0x{register:02X}"

    def __set_name__(self, owner, name):
        self.name = name

    def _read(self, device, length):
        return device.read_registers(self.register, length, bank=self.bank)

    def _write(self, device, data):
        device.write_registers(self.register, data, bank=self.bank)


class UnaryStruct(_Register):
    """One value packed with a struct format ("B", "<h", ">H", ...), read and written whole."""

    def __init__(self, register, fmt, *, bank=0):
        super().__init__(register, bank=bank)
        self.format = struct.Struct(fmt)

    def __get__(self, device, owner=None):
        if device is None:
            return self
        return self.format.unpack(self._read(device, self.format.size))[0]

    def __set__(self, device, value):
        self._write(device, self.format.pack(value))


class ROUnaryStruct(UnaryStruct):
    def __set__(self, device, value):
        raise AttributeError(f"{self.name} is a read-only register")


class ROVector(_Register):
    """Several values from consecutive registers in one read, e.g. "<3h" for X, Y, Z little-endian int16."""

    def __init__(self, register, fmt, *, bank=0):
        super().__init__(register, bank=bank)
        self.format = struct.Struct(fmt)

    def __get__(self, device, owner=None):
        if device is None:
            return self
        return self.format.unpack(self._read(device, self.format.size))

    def __set__(self, device, value):
        raise AttributeError(f"{self.name} is read-only")


class RWVector(ROVector):
    def __set__(self, device, values):
        self._write(device, self.format.pack(*values))


class RWBits(_Register):
    """`num_bits` bits of one 8-bit register, starting at `lowest_bit`; writes keep the other bits."""

    def __init__(self, num_bits, register, lowest_bit, *, bank=0):
        super().__init__(register, bank=bank)
        self.mask = ((1 << num_bits) - 1) << lowest_bit
        self.lowest_bit = lowest_bit
        self.num_bits = num_bits

    def __get__(self, device, owner=None):
        if device is None:
            return self
        value = (self._read(device, 1)[0] & self.mask) >> self.lowest_bit
        return bool(value) if self.num_bits == 1 else value

    def __set__(self, device, value):
        value = int(value)
        if not 0 <= value < (1 << self.num_bits):
            raise ValueError(f"{self.name} takes 0..{(1 << self.num_bits) - 1}, got {value}")
        old = self._read(device, 1)[0]
        self._write(device, bytes([(old & ~self.mask) | (value << self.lowest_bit)]))


class ROBits(RWBits):
    def __set__(self, device, value):
        raise AttributeError(f"{self.name} is read-only")


class RWBit(RWBits):
    def __init__(self, register, bit, *, bank=0):
        super().__init__(1, register, bit, bank=bank)


class ROBit(ROBits):
    def __init__(self, register, bit, *, bank=0):
        super().__init__(1, register, bit, bank=bank)


class RegisterDevice:
    """A chip at one address on an I2CBus. Subclasses declare NAME, KEY, ADDRESSES and WHO_AM_I = (register, value)."""

    NAME = "chip"
    KEY = "chip"
    ADDRESSES: tuple = ()
    WHO_AM_I: tuple = (0x00, 0x00)
    WHO_AM_I_BANK = 0
    MULTI_READ_FLAG = 0x00  # OR-ed into the sub-address of multi-byte transfers (LIS3MDL needs 0x80)

    def __init__(self, bus, address, sleep=None):
        self.bus = bus
        self.address = address
        self.sleep = sleep or time.sleep

    def __repr__(self):
        return f"{self.NAME} at 0x{self.address:02X}"

    def select_bank(self, bank):
        """Banked chips switch banks here; flat chips have only bank 0."""

    STRETCHES_CLOCK = False  # the chip holds SCL low while busy (the BNO055): transfers may fail on some hosts
    TRANSFER_TRIES = 1

    def read_registers(self, register, length, bank=0):
        self.select_bank(bank)
        flag = self.MULTI_READ_FLAG if length > 1 else 0
        return self._transfer(lambda: self.bus.read(self.address, register | flag, length))

    def write_registers(self, register, data, bank=0):
        self.select_bank(bank)
        flag = self.MULTI_READ_FLAG if len(data) > 1 else 0
        self._transfer(lambda: self.bus.write(self.address, register | flag, data))

    def _transfer(self, action):
        """One register transfer, tried again (up to TRANSFER_TRIES) when it fails; a chip that stretches the
        clock on a bus that cannot follow gets the remedy in the error."""
        from .bus import PI_CLOCK_STRETCH_REMEDY, I2CError

        for attempt in range(self.TRANSFER_TRIES):
            try:
                return action()
            except I2CError as exc:
                if attempt + 1 < self.TRANSFER_TRIES:
                    self.bus.retried += 1
                    self.sleep(0.001)
                    continue
                if self.STRETCHES_CLOCK and getattr(self.bus, "cannot_stretch_clock", False):
                    raise I2CError(f"The {self.NAME} at 0x{self.address:02X} on {self.bus.name} keeps failing: "
                                   f"{PI_CLOCK_STRETCH_REMEDY.format(chip=self.NAME)}.", address=self.address,
                                   errno=exc.errno) from None
                raise

    # Identity values of register-compatible parts sold under this chip's name: value -> the part's name.
    COMPATIBLE_IDS: dict = {}

    @classmethod
    def identity_matches(cls, value):
        return value == cls.WHO_AM_I[1] or value in cls.COMPATIBLE_IDS

    @property
    def part_name(self):
        """The part that answered (e.g. MPU-9255 for an MPU-9250 driver), known after check_identity()."""
        return getattr(self, "_part_name", self.NAME)

    def read_identity(self):
        """The identity register, by reads only: whatever answers may be another chip (an RTC at 0x68 on a Pi)."""
        register, _ = self.WHO_AM_I
        return self.read_registers(register, 1, bank=self.WHO_AM_I_BANK)[0]

    def recover_identity(self):
        """Banked chips left in another bank select the identity's bank (a write) and read again; only called for
        a chip the user named, never while detecting."""
        return self.read_identity()

    def check_identity(self, named=False):
        """Raise ChipMismatch naming the chip, the address, the expected and the read value.

        named: the user said this chip is here, so a banked chip may be switched to its identity bank."""
        register, expected = self.WHO_AM_I
        value = self.read_identity()
        if named and not self.identity_matches(value):
            value = self.recover_identity()
        self._part_name = self.COMPATIBLE_IDS.get(value, self.NAME)
        if not self.identity_matches(value):
            raise ChipMismatch(
                f"The chip at I2C address 0x{self.address:02X} does not identify as {self.NAME}: its identity "
                f"register 0x{register:02X} reads 0x{value:02X} where {self.NAME} reads 0x{expected:02X}; "
                f"check the address or pass the right chip name."
            )

    @classmethod
    def is_present(cls, bus, address, sleep=None):
        """True when the chip at `address` answers with this chip's identity (no writes)."""
        try:
            return cls.identity_matches(cls(bus, address, sleep).read_identity())
        except DeviceError:
            return False
