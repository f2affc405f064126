"""`replay://`: play a recorded capture back through the real transport and driver code.

A capture is a JSON-lines file (fixtures/README.md has the full description):

    {"magcal_capture": 1, "transport": "serial", "board": "magcal-protocol", "protocol": "magcal", ...}
    {"t": 0.0, "out": "<hex>"}           host -> board bytes (serial) or one 64-byte report (hid)
    {"t": 0.0012, "in": "<hex>"}         board -> host bytes or report
    {"t": 0.5, "i2c": [{"addr": 104, "w": "75"}, {"addr": 104, "r": "71"}]}   one I2C transaction
    {"t": 0.6, "i2c": [{"addr": 30, "r": 1}], "errno": 121}                  a transaction that failed

Playback substitutes a fake *device* (a pyserial-like port, a hid.device-like object, an smbus2-like bus), so the
ordinary SerialTransport / HidTransport / I2C code and the board drivers run on top. What the host writes must match
the capture byte for byte, in order (a mismatch is a DeviceError naming the capture line). Board bytes recorded after a
host write are held back until the host has made that write (causality); with timing="real" they are also released
at their recorded pace, measured from the host's latest write. When the capture has nothing more to give before the
host's next recorded write (the recorded stream is over), reads raise EndOfCapture (a DeviceDisconnected); closing
the board afterwards still works, because the driver's closing writes (STREAM_STOP) are in the capture too.
"""

from __future__ import annotations

import ctypes
import json
import time
from pathlib import Path
from typing import Any

from devices.board import Backend, Board
from devices.capture import CAPTURE_FORMAT, is_read
from devices.clock import VirtualClock
from devices.drivers.protocol import ProtocolBoard
from devices.drivers.serial_board import serial_board_on
from devices.errors import AddressError, DeviceError, EndOfCapture
from devices.transports.hid import HidTransport
from devices.transports.serial import SerialTransport
REPO_ROOT = Path(__file__).resolve().parents[1]


# --- reading captures -----------------------------------------------------------------------------------------


class Capture:
    """A loaded capture: `header` and `events`, each (line number, time, kind, payload)."""

    def __init__(self, header: dict, events: list, source: str):
        self.header = header
        self.events = events
        self.source = source

    @property
    def transport(self) -> str:
        return self.header.get("transport", "serial")

    @classmethod
    def load(cls, path: str | Path) -> Capture:
        path = Path(path)
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except FileNotFoundError:
            raise DeviceError(f"There is no capture file {path}; check the replay:// path.") from None
        except OSError as exc:
            raise DeviceError(f"Cannot read capture {path}: {exc.strerror or exc}.") from None

        def bad(line_no, problem):
            return DeviceError(f"Capture {path} line {line_no}: {problem}.")

        try:
            header = json.loads(lines[0]) if lines else None
        except json.JSONDecodeError:
            header = None
        if not isinstance(header, dict) or "magcal_capture" not in header:
            raise bad(1, "the first line must be a JSON header with \"magcal_capture\"")
        if header["magcal_capture"] != CAPTURE_FORMAT:
            raise bad(1, f"capture format {header['magcal_capture']} is not one this magcal reads "
                         f"({CAPTURE_FORMAT}); update magcal")
        if header.get("transport", "serial") not in ("serial", "hid", "i2c"):
            raise bad(1, f"unknown transport {header.get('transport')!r} (serial, hid or i2c)")
        events = []
        last_t = 0.0
        for line_no, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            try:
                event = json.loads(line)
                t = float(event["t"])
                payload: Any
                if "in" in event or "out" in event:
                    kind = "in" if "in" in event else "out"
                    payload = bytes.fromhex(event[kind])
                elif "i2c" in event:
                    kind, payload = "i2c", (event["i2c"], event.get("errno"))
                else:
                    raise KeyError("in/out/i2c")
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise bad(line_no, f"not a capture event ({exc})") from None
            if t < last_t:
                raise bad(line_no, f"time {t} goes backwards (after {last_t})")
            last_t = t
            events.append((line_no, t, kind, payload))
        return cls(header, events, str(path))


class Player:
    """Hands out the capture's board data as the host makes the capture's writes."""

    def __init__(self, capture: Capture, timing: str = "fast"):
        if timing not in ("fast", "real"):
            raise AddressError(f"replay timing must be fast or real, not {timing!r}.")
        self.capture = capture
        self.real_time = timing == "real"
        self._in = [(i, e) for i, e in enumerate(capture.events) if e[2] == "in"]
        self._out = [(i, e) for i, e in enumerate(capture.events) if e[2] != "in"]
        self._next_in = 0
        self._next_out = 0
        self._out_offset = 0  # bytes of the current out event already matched (serial writes may be split)
        self._anchor_wall = time.monotonic()
        self._anchor_t = 0.0

    @property
    def name(self) -> str:
        return f"replay of {self.capture.source}"

    def _barrier(self) -> int:
        """Index (in capture order) of the first host write not yet made: board data after it is held back."""
        return self._out[self._next_out][0] if self._next_out < len(self._out) else len(self.capture.events)

    def _due(self, t: float) -> float:
        """Seconds until capture time t is reached (<= 0: due now)."""
        if not self.real_time:
            return 0.0
        return (self._anchor_wall + (t - self._anchor_t)) - time.monotonic()

    def next_in(self) -> tuple[Any, float | None]:
        """(payload, wait): the next board data if it may be delivered now, else (None, seconds to wait or None)."""
        if self._next_in >= len(self._in):
            raise EndOfCapture(f"The replay of {self.capture.source} has ended.")
        index, (_line, t, _kind, payload) = self._in[self._next_in]
        if index > self._barrier():
            # What is left answers a host write that has not come: the recorded stream is over at this point.
            raise EndOfCapture(f"The replay of {self.capture.source} has no more board data before its next "
                               "recorded host write.")
        wait = self._due(t)
        if wait > 0:
            return None, wait
        self._next_in += 1
        return payload, 0.0

    def wait(self, timeout: float) -> None:
        """Sleep as the host would while waiting for data that is not due yet (never longer than timeout)."""
        if self._next_in < len(self._in):
            t = self._in[self._next_in][1][1]
            time.sleep(max(0.0, min(timeout, self._due(t))))

    def host_wrote(self, data: bytes, whole_events: bool = False) -> None:
        """Check a host write against the capture; `whole_events` for HID reports (one event per write)."""
        data = bytes(data)
        while data:
            if self._next_out >= len(self._out):
                raise DeviceError(f"Replay of {self.capture.source}: the host wrote {data[:16].hex()} after the "
                                  "capture's last host write.")
            _index, (line, t, kind, payload) = self._out[self._next_out]
            if kind != "out":
                raise DeviceError(f"Replay of {self.capture.source}: the host wrote bytes where line {line} has an "
                                  "I2C transaction.")
            expected = payload[self._out_offset:]
            if whole_events:
                if data != payload:
                    raise self._mismatch(line, data, payload)
                taken = len(data)
            else:
                taken = min(len(expected), len(data))
                if data[:taken] != expected[:taken]:
                    raise self._mismatch(line, data, expected)
            data = data[taken:]
            self._out_offset += taken
            if self._out_offset >= len(payload):
                self._advance_out(t)

    def _advance_out(self, t: float) -> None:
        self._next_out += 1
        self._out_offset = 0
        self._anchor_wall, self._anchor_t = time.monotonic(), t

    def i2c_transaction(self, messages: list[tuple[int, str, Any]]) -> tuple[list[dict[str, Any]], int | None]:
        """Check one I2C transaction; returns (recorded messages, errno or None)."""
        if self._next_out >= len(self._out):
            raise DeviceError(f"Replay of {self.capture.source}: the host made an I2C transaction after the "
                              "capture's last one.")
        _index, (line, t, kind, payload) = self._out[self._next_out]
        recorded, err = payload if kind == "i2c" else ([], None)
        shape = [(m["addr"], "w", m["w"]) if "w" in m else (m["addr"], "r", m["r"] if isinstance(m["r"], int)
                                                             else len(m["r"]) // 2) for m in (recorded or [])]
        if shape != messages:
            raise DeviceError(f"Replay of {self.capture.source}: the host's I2C transaction {messages} does not "
                              f"match line {line} ({recorded}).")
        self._advance_out(t)
        if self.real_time:
            wait = self._due(t)
            if wait > 0:
                time.sleep(wait)
        return recorded, err

    def _mismatch(self, line, got, expected) -> DeviceError:
        return DeviceError(f"Replay of {self.capture.source}: the host wrote {got[:24].hex()} but line {line} of "
                           f"the capture has {expected[:24].hex()}; the driver no longer does what was recorded.")


# --- fake devices over a Player --------------------------------------------------------------------------------


class ReplayPort:
    """pyserial-like port: in_waiting, read(n) honouring `timeout`, write(), flush(), close()."""

    def __init__(self, player: Player, timeout: float = 0.05):
        self.player = player
        self.timeout = timeout
        self.port = player.name
        self._buf = bytearray()
        self.is_open = True

    def _collect(self) -> None:
        """Move every board byte that may be delivered now into the buffer."""
        while True:
            payload, _wait = self.player.next_in()  # raises EndOfCapture when nothing is left
            if payload is None:
                return
            self._buf += payload

    def _fill(self) -> None:
        try:
            self._collect()
        except EndOfCapture:
            if not self._buf:
                raise

    @property
    def in_waiting(self) -> int:
        if not self._buf:
            self._fill()
        return len(self._buf)

    def read(self, size: int = 1) -> bytes:
        if not self._buf:
            self._fill()
            if not self._buf:
                self.player.wait(self.timeout)
                self._fill()
        data = bytes(self._buf[:size])
        del self._buf[:size]
        return data

    def write(self, data: bytes) -> int:
        self.player.host_wrote(data)
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False


class ReplayHidDevice:
    """hid.device-like object: read(max, timeout_ms) -> list of ints, write(report-ID + 64 bytes)."""

    def __init__(self, player: Player):
        self.player = player

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        payload, _ = self.player.next_in()
        if payload is None and timeout_ms:
            self.player.wait(timeout_ms / 1000.0)
            payload, _ = self.player.next_in()
        return list(payload[:max_length]) if payload is not None else []

    def write(self, buf: bytes) -> int:
        buf = bytes(buf)
        self.player.host_wrote(buf[1:], whole_events=True)  # the leading byte is hidapi's report ID
        return len(buf)

    def close(self) -> None:
        pass

    def get_product_string(self) -> str:
        return self.player.capture.header.get("product", "replayed HID board")


class ReplayI2CBus:
    """smbus2-like bus with i2c_rdwr(*msgs): checks each transaction against the capture and fills the reads."""

    def __init__(self, player: Player):
        self.player = player

    def i2c_rdwr(self, *msgs: Any) -> None:
        shape = [(m.addr, "r", m.len) if is_read(m) else (m.addr, "w", bytes(ctypes.string_at(m.buf, m.len)).hex())
                 for m in msgs]
        recorded, err = self.player.i2c_transaction(shape)
        if err:
            raise OSError(err, "I2C transfer failed (replayed)")
        for msg, rec in zip(msgs, recorded):
            if is_read(msg):
                data = bytes.fromhex(rec["r"])
                ctypes.memmove(msg.buf, data, min(len(data), msg.len))

    def close(self) -> None:
        pass


# --- opening a replayed board ----------------------------------------------------------------------------------


def resolve_capture_path(path: str) -> Path:
    """A capture path as given, else relative to the repository (so replay://fixtures/... works anywhere)."""
    candidate = Path(path)
    if candidate.exists() or candidate.is_absolute():
        return candidate
    in_repo = REPO_ROOT / candidate
    return in_repo if in_repo.exists() else candidate


def open_replay_board(path: str, timing: str = "fast", **options: Any) -> Board:
    """The board a capture recorded, played back through the driver that made it."""
    capture = Capture.load(resolve_capture_path(path))
    player = Player(capture, timing)
    header = capture.header
    name = f"replay://{path}"
    if capture.transport == "serial":
        transport = SerialTransport(ReplayPort(player), name=name)
        return serial_board_on(transport, protocol=header.get("protocol"), profile=header.get("profile"),
                               axes=header.get("axes"), wait_for_boot=False, discard_backlog=False, **options)
    if capture.transport == "hid":
        return ProtocolBoard(HidTransport(ReplayHidDevice(player), name=name), **options)
    from devices.i2c.board import open_i2c  # noqa: PLC0415 - smbus2 and the chip drivers only for an I2C capture

    i2c_options = {**header.get("options", {}), **options}
    if header.get("clock") == "virtual":  # the session ran on a fake clock: replay on the same one, no sleeping
        i2c_options.setdefault("clock", VirtualClock(float(header.get("clock_start", 0.0))))
    return open_i2c(ReplayI2CBus(player), **i2c_options)


class ReplayBackend(Backend):
    """replay://path: a recorded capture played back through the driver that made it."""

    scheme = "replay"
    form = "replay://path/to/capture.jsonl[?timing=fast|real]"
    options = {"timing": str}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_replay_board(target, **options)
