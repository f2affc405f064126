"""Byte transports: a board driver reads and writes one byte stream and does not care what carries it.

Each transport turns its own failures into devices.errors classes (never a bare OSError) and can report every raw
exchange to a `tap` (a callable `tap(direction, raw_bytes)` with direction "in" or "out"), which is how captures for
`replay://` are made. For HID the raw exchange is a 64-byte report; for serial it is a chunk of bytes.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

from devices.errors import DeviceDisconnected


class Transport(abc.ABC):
    """A duplex byte stream to one board. The public read/write/close are here, once; a transport implements
    `_read`, `_write` and `_close` (called once)."""

    name: str = "transport"  # what the user knows the device by, for error messages
    kind: str = "stream"     # "serial", "hid", "memory"; a capture records it
    tap: Callable[[str, bytes], None] | None = None  # optional callable(direction, raw bytes)
    byte_time_s: float = 0.0  # seconds one byte takes on the wire (a UART: 10 bits / baud); 0 when no byte rate limits
    _closed: bool = False

    def __init__(self) -> None:
        self._pushed_back = b""

    @abc.abstractmethod
    def _read(self, timeout: float) -> bytes:
        """Stream bytes that arrive within `timeout` seconds (b"" when none). Raises DeviceDisconnected."""

    @abc.abstractmethod
    def _write(self, data: bytes) -> None:
        """Send stream bytes. Raises DeviceDisconnected / DeviceError."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Release the device (called once; a device that has vanished already is no error)."""

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceDisconnected(f"{self.name} is closed.")

    def read(self, timeout: float) -> bytes:
        """Bytes that arrive within `timeout` seconds (b"" on timeout), pushed-back bytes first."""
        self._check_open()
        if self._pushed_back:
            data, self._pushed_back = self._pushed_back, b""
            self._tap("in", data)  # a capture made after detection still holds every byte the driver saw
            return data
        return self._read(timeout)

    def write(self, data: bytes) -> None:
        """Send stream bytes. Raises DeviceDisconnected / DeviceError."""
        self._check_open()
        self._write(bytes(data))

    def close(self) -> None:
        """Release the device. Safe to call twice."""
        if not self._closed:
            self._closed = True
            self._close()

    def discard_pushed_back(self) -> None:
        self._pushed_back = b""

    def unread(self, data: bytes) -> None:
        """Give bytes back so the next read() returns them first (used while detecting the board kind)."""
        self._pushed_back = bytes(data) + self._pushed_back

    def _tap(self, direction, raw):
        if self.tap is not None:
            self.tap(direction, bytes(raw))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
