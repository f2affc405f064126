"""Register maps declared as data, in the style of Adafruit's CircuitPython Register library.

A chip driver is a `RegisterDevice` subclass whose class attributes are descriptors:

    class Chip(RegisterDevice):
        who_am_i = ROUnaryStruct(0x0F, "B")
        odr = RWBits(4, 0x10, 4)          # bits 7..4 of register 0x10
        accel = ROVector(0x28, "<3h")      # three little-endian int16 from 0x28 (one auto-increment read)

Reading an attribute reads the chip; assigning writes it (read-modify-write for bit fields).
`bank=` selects a register bank/page first (ICM-20948 REG_BANK_SEL, BNO055 PAGE_ID).

How the registers are reached is declared once here too, not written out in each chip: a `BankSelect` (which
register picks the bank and how), the flag that makes a multi-byte transfer auto-increment (LIS3MDL), retries for a
chip that stretches the clock, and `AuxiliaryBusHost` for the 9-axis parts whose magnetometer sits on their
auxiliary bus (MPU-9250 + AK8963, ICM-20948 + AK09916) and reaches the host bus through the bypass switch.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

from devices.errors import DeviceError

from .bus import PI_CLOCK_STRETCH_REMEDY, I2CBus, I2CError

T = TypeVar("T")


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


class _Packed(_Register):
    """Registers read and written whole through a struct format."""

    def __init__(self, register, fmt, *, bank=0):
        super().__init__(register, bank=bank)
        self.format = struct.Struct(fmt)

    def _values(self, device):
        return self.format.unpack(self._read(device, self.format.size))


class UnaryStruct(_Packed):
    """One value packed with a struct format ("B", "<h", ">H", ...), read and written whole."""

    def __get__(self, device, owner=None):
        if device is None:
            return self
        return self._values(device)[0]

    def __set__(self, device, value):
        self._write(device, self.format.pack(value))


class ROUnaryStruct(UnaryStruct):
    def __set__(self, device, value):
        raise AttributeError(f"{self.name} is a read-only register")


class ROVector(_Packed):
    """Several values from consecutive registers in one read, e.g. "<3h" for X, Y, Z little-endian int16."""

    def __get__(self, device, owner=None):
        if device is None:
            return self
        return self._values(device)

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


@dataclass(frozen=True)
class BankSelect:
    """The register that picks a chip's register bank (page), present in every bank: the bank number goes in
    `count` values from bit `shift` (ICM-20948: REG_BANK_SEL 0x7F, bits 5..4; BNO055: PAGE_ID 0x07, 0 or 1)."""

    register: int
    shift: int = 0
    count: int = 2

    def encode(self, bank: int) -> bytes:
        return bytes([bank << self.shift])

    def decode(self, value: int) -> int | None:
        """The bank a read of the register names; None when it holds anything else (it may be another chip)."""
        mask = (self.count - 1) << self.shift
        return None if value & ~mask else value >> self.shift


class RegisterDevice:
    """A chip at one address on an I2CBus. Subclasses declare NAME, KEY, ADDRESSES and WHO_AM_I = (register, value),
    and how their registers are reached: BANK_SELECT, MULTI_READ_FLAG, STRETCHES_CLOCK / TRANSFER_TRIES."""

    NAME = "chip"
    KEY = "chip"
    ADDRESSES: tuple[int, ...] = ()
    WHO_AM_I: tuple[int, int] = (0x00, 0x00)
    WHO_AM_I_BANK = 0
    BANK_SELECT: BankSelect | None = None  # None: one flat register map
    MULTI_READ_FLAG = 0x00  # OR-ed into the sub-address of multi-byte transfers (LIS3MDL needs 0x80)
    STRETCHES_CLOCK = False  # the chip holds SCL low while busy (the BNO055): transfers may fail on some hosts
    TRANSFER_TRIES = 1

    def __init__(self, bus: I2CBus, address: int, sleep: Callable[[float], None] | None = None):
        self.bus = bus
        self.address = address
        self.sleep = sleep or time.sleep
        self._bank: int | None = None  # the bank selected last; unknown until selected once

    def __repr__(self) -> str:
        return f"{self.NAME} at 0x{self.address:02X}"

    def select_bank(self, bank: int) -> None:
        """Switch to `bank` unless it is the one selected last (flat chips have only bank 0)."""
        select = self.BANK_SELECT
        if select is None or bank == self._bank:
            return
        self._transfer(lambda: self.bus.write(self.address, select.register, select.encode(bank)))
        self._bank = bank

    def forget_bank(self) -> None:
        """The chip was reset (or left by another program): the next access selects its bank again."""
        self._bank = None

    def read_registers(self, register: int, length: int, bank: int = 0) -> bytes:
        self.select_bank(bank)
        flag = self.MULTI_READ_FLAG if length > 1 else 0
        return self._transfer(lambda: self.bus.read(self.address, register | flag, length))

    def write_registers(self, register: int, data: bytes, bank: int = 0) -> None:
        self.select_bank(bank)
        flag = self.MULTI_READ_FLAG if len(data) > 1 else 0
        self._transfer(lambda: self.bus.write(self.address, register | flag, data))

    def _transfer(self, action: Callable[[], T]) -> T:
        """One register transfer, tried again (up to TRANSFER_TRIES) when it fails; a chip that stretches the
        clock on a bus that cannot follow gets the remedy in the error."""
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
        raise I2CError(f"The {self.NAME} at 0x{self.address:02X} was given no transfer to make.",
                       address=self.address)

    # Identity values of register-compatible parts sold under this chip's name: value -> the part's name.
    COMPATIBLE_IDS: dict[int, str] = {}

    @classmethod
    def identity_matches(cls, value: int) -> bool:
        return value == cls.WHO_AM_I[1] or value in cls.COMPATIBLE_IDS

    @property
    def part_name(self) -> str:
        """The part that answered (e.g. MPU-9255 for an MPU-9250 driver), known after check_identity()."""
        return getattr(self, "_part_name", self.NAME)

    def read_identity(self) -> int:
        """The identity register, by reads only: whatever answers may be another chip (an RTC at 0x68 on a Pi), so
        not even a bank is selected (that is a write); banked chips keep their identity in every bank or bank 0."""
        register, _ = self.WHO_AM_I
        return self._transfer(lambda: self.bus.read(self.address, register, 1))[0]

    def recover_identity(self) -> int:
        """A banked chip left in another bank by a previous program: when its bank register (readable in every
        bank) names another bank, select the identity's bank (a write) and read again. Only for a chip the user
        named, never while detecting."""
        select = self.BANK_SELECT
        if select is None:
            return self.read_identity()
        bank = select.decode(self._transfer(lambda: self.bus.read(self.address, select.register, 1))[0])
        if bank is None or bank == self.WHO_AM_I_BANK:
            return self.read_identity()
        self.forget_bank()
        return self.read_registers(self.WHO_AM_I[0], 1, bank=self.WHO_AM_I_BANK)[0]

    def check_identity(self, named: bool = False) -> None:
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
    def is_present(cls, bus: I2CBus, address: int, sleep: Callable[[float], None] | None = None) -> bool:
        """True when the chip at `address` answers with this chip's identity (no writes)."""
        try:
            return cls.identity_matches(cls(bus, address, sleep).read_identity())
        except DeviceError:
            return False


class AuxiliaryBusHost(RegisterDevice):
    """A 9-axis part whose magnetometer sits on its auxiliary I2C bus: with the part's own I2C master off and the
    bypass switch on, the magnetometer answers on the host bus (MPU-9250 INT_PIN_CFG BYPASS_EN, ICM-20948 the same).
    Subclasses declare the two bits as `i2c_mst_en` and `bypass_en`."""

    i2c_mst_en: Any
    bypass_en: Any

    def enable_bypass(self) -> None:
        """Connect the auxiliary bus (the magnetometer) to the host bus."""
        self.i2c_mst_en = False
        self.bypass_en = True

    @contextmanager
    def bypass_for_a_moment(self) -> Iterator[None]:
        """The bypass on inside the block, and both bits as they were afterwards (a probe that must not change the
        chip's setup)."""
        master, bypass = self.i2c_mst_en, self.bypass_en
        self.enable_bypass()
        try:
            yield
        finally:
            self.bypass_en = bypass
            self.i2c_mst_en = master
