"""A thin, error-translating wrapper over an smbus2-style bus object.

Every register access goes through `i2c_rdwr` so that a multi-byte read is one combined transaction
(write the register pointer, repeated start, read n bytes), which is what auto-increment needs.
Tests pass a fake with the same `i2c_rdwr` method.
"""

from __future__ import annotations

import smbus2
from smbus2 import i2c_msg

from devices.errors import DeviceError


class I2CError(DeviceError):
    """A chip did not answer (NAK) or the bus failed during a transfer."""

    def __init__(self, message, address=None, errno=None):
        super().__init__(message)
        self.address = address
        self.errno = errno


def open_bus(bus):
    """(smbus-like object, owned) for a bus number, a /dev path or an already open bus object."""
    if isinstance(bus, (int, str)):
        number = bus
        if isinstance(bus, str) and bus.isdigit():
            number = int(bus)
        try:
            return smbus2.SMBus(number), True
        except (OSError, FileNotFoundError) as exc:
            device = f"/dev/i2c-{number}" if isinstance(number, int) else number
            raise DeviceError(
                f"Cannot open I2C bus {number} ({device}): {exc.strerror or exc}; "
                f"enable I2C on this machine (e.g. load the i2c-dev module) and check you may access {device}."
            ) from None
    if not hasattr(bus, "i2c_rdwr"):
        raise DeviceError(f"{bus!r} is not an I2C bus: it needs an smbus2-style i2c_rdwr method.")
    return bus, False


# The Raspberry Pi's hardware I2C (bcm2835, Pi 1-4) cannot follow a chip that stretches the clock: the kernel
# marks the adapter I2C_AQ_NO_CLK_STRETCH (drivers/i2c/busses/i2c-bcm2835.c). Its sysfs name starts "bcm2835".
NO_CLOCK_STRETCH_ADAPTERS = ("bcm2835",)
PI_CLOCK_STRETCH_REMEDY = (
    "the Raspberry Pi's hardware I2C cannot follow the clock stretching the {chip} does: use the software bus "
    "(dtoverlay=i2c-gpio,bus=3 in /boot/config.txt gives /dev/i2c-3 with SDA on GPIO23 and SCL on GPIO24, then "
    "i2c://3) or slow the hardware bus (dtparam=i2c_arm_baudrate=10000)")


def adapter_name(bus, sysfs="/sys/bus/i2c/devices"):
    """The kernel's name of I2C adapter `bus` (a number), or "" when unknown."""
    if isinstance(bus, str) and bus.isdigit():
        bus = int(bus)
    if not isinstance(bus, int):
        return ""
    try:
        with open(f"{sysfs}/i2c-{bus}/name") as f:
            return f.read().strip()
    except OSError:
        return ""


class I2CBus:
    """Register reads and writes on one bus, with OSError turned into I2CError naming the chip and register."""

    def __init__(self, smbus, name="i2c", adapter=""):
        self.smbus = smbus
        self.name = name
        self.adapter = adapter or getattr(smbus, "adapter_name", "") or ""
        self.retried = 0          # transfers that failed and were tried again (chips that stretch the clock)

    @property
    def cannot_stretch_clock(self):
        return any(self.adapter.lower().startswith(a) for a in NO_CLOCK_STRETCH_ADAPTERS)

    def _fail(self, exc, address, what):
        reason = exc.strerror or str(exc)
        return I2CError(
            f"I2C device 0x{address:02X} on {self.name} did not answer ({what}): {reason}; "
            f"check the wiring, the address and that the chip is powered.",
            address=address, errno=exc.errno,
        )  # fmt: skip

    def read(self, address, register, length):
        """`length` bytes starting at `register` (pointer bytes may be 1 or 2 long: pass bytes for 2)."""
        pointer = bytes([register]) if isinstance(register, int) else bytes(register)
        write, read = i2c_msg.write(address, pointer), i2c_msg.read(address, length)
        try:
            self.smbus.i2c_rdwr(write, read)
        except OSError as exc:
            raise self._fail(exc, address, f"reading {length} byte(s) at 0x{pointer.hex()}") from None
        return bytes(read)

    def write(self, address, register, data):
        """Write `data` starting at `register` in one message (pointer bytes as in `read`)."""
        pointer = bytes([register]) if isinstance(register, int) else bytes(register)
        try:
            self.smbus.i2c_rdwr(i2c_msg.write(address, pointer + bytes(data)))
        except OSError as exc:
            raise self._fail(exc, address, f"writing {len(data)} byte(s) at 0x{pointer.hex()}") from None

    def answers(self, address):
        """True when something acknowledges a one-byte read at `address` (what i2cdetect -r does)."""
        try:
            self.smbus.i2c_rdwr(i2c_msg.read(address, 1))
        except OSError:
            return False
        return True

    def close(self):
        close = getattr(self.smbus, "close", None)
        if close is not None:
            close()
