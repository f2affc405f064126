"""Writing `replay://` captures: every raw exchange of a live session, as JSON lines (fixtures/README.md).

A transport's `tap` feeds a CaptureWriter; an I2C bus is wrapped in a CapturingI2CBus. devices.replay reads the
files back.
"""

from __future__ import annotations

import ctypes
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from devices.board import Board
from devices.errors import DeviceError

CAPTURE_FORMAT = 1


class CaptureWriter:
    """Writes a capture while a real (or simulated) session runs: use `tap` as a transport's tap.

    `clock` gives the event times (default: seconds since the writer was made); pass a simulated board's virtual
    clock to record device time instead of host compute time.
    """

    def __init__(self, path: str | Path, header: dict[str, Any], clock: Callable[[], float] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        self._clock = clock or (lambda: time.monotonic() - start)
        self._file = open(self.path, "w", encoding="utf-8")
        self._file.write(json.dumps({"magcal_capture": CAPTURE_FORMAT, **header}) + "\n")
        self.events = 0

    def _write(self, event: dict[str, Any]) -> None:
        self._file.write(json.dumps({"t": round(float(self._clock()), 6), **event}, separators=(",", ":")) + "\n")
        self.events += 1

    def tap(self, direction: str, raw: bytes) -> None:
        if raw:
            self._write({direction: bytes(raw).hex()})

    def i2c(self, messages: list[dict[str, Any]], errno: int | None = None) -> None:
        self._write({"i2c": messages, **({"errno": errno} if errno else {})})

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CapturingI2CBus:
    """Wraps an smbus2-style bus (i2c_rdwr) and records every transaction into a CaptureWriter."""

    def __init__(self, bus: Any, writer: CaptureWriter):
        self.bus = bus
        self.writer = writer

    def i2c_rdwr(self, *msgs: Any) -> None:
        try:
            self.bus.i2c_rdwr(*msgs)
        except OSError as exc:
            self.writer.i2c([_describe(msg, with_data=False) for msg in msgs], errno=exc.errno or 5)
            raise
        self.writer.i2c([_describe(msg) for msg in msgs])

    def close(self) -> None:
        close = getattr(self.bus, "close", None)
        if close:
            close()


def is_read(msg: Any) -> bool:
    return bool(msg.flags & 0x0001)  # I2C_M_RD


def _describe(msg: Any, with_data: bool = True) -> dict[str, Any]:
    data = bytes(ctypes.string_at(msg.buf, msg.len)) if msg.len else b""
    if is_read(msg):
        return {"addr": msg.addr, "r": data.hex() if with_data else msg.len}
    return {"addr": msg.addr, "w": data.hex()}


def capture_board(board: Board, path: str | Path, extra: dict[str, Any] | None = None) -> CaptureWriter:
    """Record `board`'s byte traffic from now on into a capture at `path`; finished when the board closes.

    A simulated board on virtual time stamps the events with its device clock, so the capture replays the session
    as the board saw it, not as fast as this host computed it."""
    transport = getattr(board, "transport", None)
    if transport is None:
        raise DeviceError("This board cannot be captured (it has no byte transport).")
    clock = None
    firmware = getattr(board, "firmware", None)
    if firmware is not None and firmware.clock.virtual:
        clock = firmware.elapsed
    motioncal = board.info.kind == "motioncal"
    header = {"transport": "hid" if transport.kind == "hid" else "serial",
              "board": "motioncal" if motioncal else "magcal-protocol",
              "protocol": "motioncal" if motioncal else "magcal", "name": board.info.name, **(extra or {})}
    writer = CaptureWriter(path, header, clock=clock)
    transport.tap = writer.tap
    board.attach_capture(writer)
    return writer
