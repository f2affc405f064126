"""Serial transport over pyserial's `serial_for_url`, so plain ports and URL handlers (`loop://`, `spy://`,
`socket://`) work alike.

Reads block in the kernel (pyserial's select) for at most `poll_s` at a time and then drain whatever is waiting, so
a 1 kHz stream costs a few system calls per batch, not per byte, and never spins.

Opening a port asserts DTR and RTS, which resets many boards (Uno, Nano and Mega through the 16U2, FTDI or CH340;
most ESP32 boards). `reset=False` keeps them asserted instead of letting them drop: a native-USB sketch (SAMD,
Teensy, Leonardo) waits in `while (!Serial)` until the host asserts DTR (ArduinoCore CDC.cpp: Serial is true once
the line state has DTR), so holding DTR low would stop it for good. What resets an AVR or ESP32 board is the edge,
DTR going up after it was down; so `reset=False` also clears HUPCL on the port (as `stty -hupcl` does), and closing
the port then leaves DTR up: the next open makes no edge. What it cannot help: the kernel raises DTR when a port is
opened, so the first open after the board was plugged in (DTR down) still resets such a board once. A plain port is
opened with pyserial's exclusive=True (POSIX): an advisory lock (flock) that another well-behaved program sees, but
ModemManager does not ask for it; only a udev rule (ENV{ID_MM_DEVICE_IGNORE}="1") keeps ModemManager away. Writes
wait for the bytes to leave for at most FLUSH_TIMEOUT_S instead of pyserial's flush(), a tcdrain() that blocks for
as long as a board does not read.
"""

from __future__ import annotations

import errno
import os
import time
from types import ModuleType
from typing import Any

import serial

from devices.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from devices.transports import Transport

_PORT_ERRORS: tuple[type[Exception], ...] = (serial.SerialException, OSError)
try:  # a pty whose other end died makes tcdrain (pyserial's flush) raise termios.error, not OSError
    from termios import error as _termios_error
except ImportError:  # not on this platform
    pass
else:
    _PORT_ERRORS += (_termios_error,)

_LINE_ERRORS: tuple[type[Exception], ...] = (ImportError, AttributeError, ValueError, TypeError, *_PORT_ERRORS)
DEFAULT_BAUD = 115200
FLUSH_TIMEOUT_S = 2.0


def open_error(port: str, exc: Exception) -> DeviceError:
    """One clear sentence for a port that cannot be opened, with the fix on Linux."""
    code = getattr(exc, "errno", None)
    if isinstance(exc, FileNotFoundError) or code == errno.ENOENT:
        return DeviceError(f"There is no serial port {port}; check the cable and the name (`magcal devices` lists "
                           "the ports it can see).")
    if isinstance(exc, PermissionError) or code in (errno.EACCES, errno.EPERM):
        return DeviceError(f"Permission denied opening {port}; on Linux add yourself to the dialout group "
                           "(`sudo usermod -aG dialout $USER`, then log in again) or install a udev rule for the "
                           "board.")
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in str(exc):
        return DeviceError(f"{port} is busy; close the other program that has it open (a serial monitor?) and "
                           "try again.")
    return DeviceError(f"Cannot open serial port {port}: {exc}.")


def _keep_lines_on_close(port: Any) -> None:
    """Clear HUPCL (`stty -hupcl`): the last close then leaves DTR asserted, so the next open makes no reset edge."""
    try:
        import termios

        fd = port.fileno()
        attrs = termios.tcgetattr(fd)
        attrs[2] &= ~termios.HUPCL
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except _LINE_ERRORS:
        pass  # not a terminal here (a URL handler, another platform): nothing to keep


class SerialTransport(Transport):
    """A pyserial port (or anything with the same read/write/in_waiting/close methods)."""

    kind = "serial"

    def __init__(self, port: Any, name: str | None = None, poll_s: float = 0.05):
        super().__init__()
        self.port = port
        self.name = name or getattr(port, "port", None) or "serial port"
        self._poll_s = poll_s
        self._plain = "://" not in str(self.name) and hasattr(port, "fileno")
        baud = getattr(port, "baudrate", None)
        # 8N1: a start bit, 8 data bits and a stop bit per byte; replies are waited for at least this long per byte
        self.byte_time_s = 10.0 / baud if isinstance(baud, (int, float)) and baud > 0 else 0.0

    @classmethod
    def open(cls, url: str, baud: int = DEFAULT_BAUD, poll_s: float = 0.05, reset: bool = True,
             serial_module: ModuleType | Any = serial) -> "SerialTransport":
        """Open a port by path or pyserial URL; failures become one-sentence DeviceErrors.

        reset=False: keep DTR and RTS asserted and clear HUPCL, so no open or close after this one resets the board
        (see the module text for the first open)."""
        options = {"exclusive": True} if os.name == "posix" and "://" not in url else {}
        try:
            port = serial_module.serial_for_url(url, baudrate=baud, timeout=poll_s, write_timeout=2.0,
                                                do_not_open=True, **options)
            if not reset:
                port.dtr = True  # applied as the port opens (pyserial sets the lines right after open())
                port.rts = True
            port.open()
            if not reset:
                _keep_lines_on_close(port)
        except _PORT_ERRORS as exc:
            raise open_error(url, exc) from None
        except ValueError as exc:
            raise DeviceError(f"Cannot open serial port {url}: {exc}.") from None
        return cls(port, name=url, poll_s=poll_s)

    def _read(self, timeout: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout)
        try:
            while True:
                waiting = self.port.in_waiting
                if waiting:
                    data = self.port.read(waiting)
                    break
                # Blocks in select() for at most the port's timeout; returns as soon as one byte is there.
                first = self.port.read(1)
                if first:
                    rest = self.port.in_waiting
                    data = first + (self.port.read(rest) if rest else b"")
                    break
                if time.monotonic() >= deadline:
                    return b""
        except _PORT_ERRORS as exc:
            raise DeviceDisconnected(f"{self.name} went away while reading ({exc}); check the cable.") from None
        self._tap("in", data)
        return data

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
            if self._plain:
                self._drain()
            else:
                self.port.flush()  # a URL handler's own flush: no tcdrain behind it
        except serial.SerialTimeoutException:
            raise DeviceTimeout(f"{self.name} did not take the bytes written to it within 2 s; is the board "
                                "reading its port?") from None
        except _PORT_ERRORS as exc:
            raise DeviceDisconnected(f"{self.name} went away while writing ({exc}); check the cable.") from None
        self._tap("out", data)

    def _drain(self) -> None:
        """Wait until the written bytes have left, for at most FLUSH_TIMEOUT_S (a bounded tcdrain)."""
        deadline = time.monotonic() + FLUSH_TIMEOUT_S
        while True:
            try:
                waiting = self.port.out_waiting
            except (AttributeError, NotImplementedError, TypeError):
                return  # a URL handler without an output queue: write() already handed the bytes over
            if not waiting:
                return
            if time.monotonic() >= deadline:
                raise serial.SerialTimeoutException("output did not drain")
            time.sleep(0.002)

    def _close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a port that already vanished is not an error
            pass
