"""The magcal-protocol board driver (serial, HID and the in-process `sim://` board all use it).

Design: one thread, no reader thread. Every call reads the transport itself (a blocking read with a timeout, then
a drain of what is queued) and decodes whole chunks with the codec's bulk paths. Replies and samples share the
stream, so while a request waits for its reply, SAMPLE frames that arrive are kept for the next read_samples().
Why not pyserial's ReaderThread: a single thread is deterministic (captures replay byte for byte, tests never race),
needs no locks or thread shutdown, and costs no more CPU because reads block in the kernel until bytes arrive.
"""

from __future__ import annotations

import collections
import logging
import time
from typing import Any

import numpy as np

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode, ProtocolError
from firmware_protocol.framing import VERSION, FrameDecoder
from firmware_protocol.record import CalibrationRecord
from firmware_protocol.samples import concatenate, split_samples

from devices.board import Board, BoardInfo, Capability, Sample
from devices.drivers.pending import PendingReader
from devices.errors import BoardRejected, DeviceError, DeviceTimeout

log = logging.getLogger(__name__)

HOST_MIN_VERSION = VERSION
HOST_MAX_VERSION = VERSION
WHICH = {"active": m.CalWhich.ACTIVE, "staged": m.CalWhich.STAGED, "stored": m.CalWhich.STORED}

_HINTS: dict[int, str] = {
    ErrorCode.BAD_CRC: "the request was garbled on the way; try again",
    ErrorCode.BAD_LENGTH: "the request had the wrong length for this firmware",
    ErrorCode.UNKNOWN_TYPE: "this firmware does not know that request",
    ErrorCode.OUT_OF_RANGE: "a value is outside what the board accepts",
    ErrorCode.NOTHING_STAGED: "there is no staged calibration; send one first",
    ErrorCode.STORAGE_FAILURE: "the board could not read or write its storage",
    ErrorCode.BUSY: "the board is busy; try again in a moment",
    ErrorCode.UNSUPPORTED_VERSION: "the board speaks another protocol version",
}

_CAPABILITY_NAMES = {
    m.Capability.CAN_STREAM: Capability.STREAM,
    m.Capability.CAN_STORE: Capability.STORE,
    m.Capability.FACTORY_RESET: Capability.FACTORY_RESET,
    m.Capability.RATE_CONTROL: Capability.RATE_CONTROL,
    m.Capability.APPLIES_CAL: Capability.APPLIES_CALIBRATION,
}


def _request_name(msg_type: int) -> str:
    cls = m.MESSAGE_TYPES.get(msg_type)
    return cls.__name__.upper() if cls else f"request 0x{msg_type:02X}"


def board_info_from_identity(identity: m.Identity) -> BoardInfo:
    caps = identity.capabilities
    sensors = tuple(name for bit, name in ((m.Sensor.ACCEL, "accel"), (m.Sensor.GYRO, "gyro"), (m.Sensor.MAG, "mag"))
                    if identity.sensors & bit)
    return BoardInfo(
        name=identity.name or "magcal board",
        kind="magcal-protocol",
        firmware=f"{identity.fw_major}.{identity.fw_minor}.{identity.fw_patch}",
        protocol_version=identity.protocol_version,
        uid=bytes(identity.unique_id).hex(),
        sensors=sensors,
        rates_hz={"accel": float(identity.accel_rate_hz), "gyro": float(identity.gyro_rate_hz),
                  "mag": float(identity.mag_rate_hz)},
        can_store=bool(caps & m.Capability.CAN_STORE),
        capabilities=tuple(name for bit, name in _CAPABILITY_NAMES.items() if caps & bit),
    )


class StreamClock:
    """Unwraps the u32 µs device clock and the u16 sample counter across blocks; counts counter gaps."""

    def __init__(self):
        self.first_us = None
        self._last_ts = None       # last raw u32 timestamp
        self._last_unwrapped = 0   # its unwrapped value
        self._last_counter = None
        self.lost = 0

    def times(self, timestamps_us: np.ndarray) -> np.ndarray:
        """Seconds since the first sample of the stream, for a block of raw u32 timestamps."""
        ts = timestamps_us.astype(np.int64)
        if ts.size == 0:
            return np.zeros(0)
        if self._last_ts is None:
            self.first_us = int(ts[0])
            self._last_ts = int(ts[0])
            self._last_unwrapped = int(ts[0])
        steps = np.diff(np.concatenate(([self._last_ts], ts))) & 0xFFFFFFFF  # a wrap is a small positive step
        unwrapped = self._last_unwrapped + np.cumsum(steps)
        self._last_ts = int(ts[-1])
        self._last_unwrapped = int(unwrapped[-1])
        return (unwrapped - self.first_us) / 1e6

    def count(self, counters: np.ndarray) -> int:
        """Add the samples missing according to the wrapping u16 counter; returns how many this block lost."""
        c = counters.astype(np.int64)
        if c.size == 0:
            return 0
        first = self._last_counter is None
        previous = c[:1] if first else np.array([self._last_counter])
        gaps = (np.diff(np.concatenate((previous, c))) - 1) & 0xFFFF
        if first:
            gaps = gaps[1:]  # the stream's first sample has no predecessor
        self._last_counter = int(c[-1])
        lost = int(gaps.sum())
        self.lost += lost
        return lost


class ProtocolBoard(PendingReader, Board):
    """A board that speaks the magcal protocol over any byte transport."""

    def __init__(self, transport, *, request_timeout: float = 0.2, retries: int = 3, commit_timeout: float = 1.0,
                 identify: bool = True):
        self.transport = transport
        self.request_timeout = request_timeout
        self.retries = retries
        self.commit_timeout = commit_timeout
        self.decoder = FrameDecoder()
        self.logs: collections.deque[tuple[int, str]] = collections.deque(maxlen=200)  # (level, text) of LOGs
        self._tx_seq = 0
        self._replies: collections.deque[Any] = collections.deque()
        self._pending = []
        self._clock = StreamClock()
        self._rejected = 0
        self._deferred_error = None
        self._streaming = False
        self.identity: m.Identity | None = None
        self.info = BoardInfo(name=transport.name, kind="magcal-protocol")
        self._scales = np.ones(9)
        if identify:
            self.identify()

    @property
    def name(self) -> str:
        return self.transport.name

    # --- the byte stream ----------------------------------------------------------------------------------

    def _pump(self, timeout: float) -> bool:
        """Read once (waiting up to timeout) and sort the frames; True when any bytes came."""
        data = self.transport.read(timeout)
        if not data:
            return False
        # Samples stay in bulk (a SampleBlock per read) from the decoder to numpy: no object per sample.
        block, others = split_samples(self.decoder.feed_bodies(data))
        if len(block) or block.rejected:
            self._pending.append(block)
        for frame in others:
            if frame.type == m.Log.TYPE:
                self._log(frame)
            else:
                self._replies.append(frame)
        return True

    def _log(self, frame):
        try:
            msg = m.decode_message(frame)
        except ProtocolError:
            return
        self.logs.append((int(msg.level), msg.text))
        log.info("%s says: %s", self.name, msg.text)

    def _send(self, msg) -> int:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self.transport.write(m.encode_message(msg, seq))
        return seq

    def _take_reply(self, seq: int, request_type: int):
        """The decoded reply to request `seq` if it has arrived (stale replies to earlier tries are dropped)."""
        while self._replies:
            frame = self._replies.popleft()
            try:
                reply = m.decode_message(frame)
            except ProtocolError as exc:
                log.warning("%s sent a reply that does not decode: %s", self.name, exc)
                continue
            if isinstance(reply, m.Identity):
                if request_type == m.Identify.TYPE:
                    return reply
                continue
            if getattr(reply, "request_seq", None) != seq:
                continue  # a late answer to an earlier try
            return reply
        return None

    def _request(self, msg, timeout: float | None = None):
        """Send `msg` and return its reply, retrying on silence; a NAK raises BoardRejected."""
        timeout = self.request_timeout if timeout is None else timeout
        name = _request_name(msg.TYPE)
        for _attempt in range(1 + self.retries):
            seq = self._send(msg)
            deadline = time.monotonic() + timeout
            while True:
                reply = self._take_reply(seq, msg.TYPE)
                if reply is not None:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._pump(remaining)
            if reply is None:
                continue
            if isinstance(reply, m.Nak):
                code = reply.error_code
                code_name = code.name if isinstance(code, ErrorCode) else f"error {int(code)}"
                hint = _HINTS.get(code, "the firmware gave an error code this magcal does not know")
                raise BoardRejected(f"{self.info.name} refused {name} ({code_name}): {hint}.", code=code_name)
            return reply
        raise DeviceTimeout(f"{self.name} did not answer {name} after {1 + self.retries} tries "
                            f"({timeout * 1000:.0f} ms each); check that the board runs magcal firmware and that "
                            "the port and baud rate are right.")

    # --- Board interface ----------------------------------------------------------------------------------

    def identify(self) -> BoardInfo:
        reply = self._request(m.Identify(HOST_MIN_VERSION, HOST_MAX_VERSION))
        if not isinstance(reply, m.Identity):
            raise DeviceError(f"{self.name} answered IDENTIFY with {type(reply).__name__}; it is not a magcal board.")
        if not HOST_MIN_VERSION <= reply.protocol_version <= HOST_MAX_VERSION:
            raise DeviceError(f"{self.name} speaks magcal protocol version {reply.protocol_version}, this magcal "
                              f"speaks {HOST_MIN_VERSION}..{HOST_MAX_VERSION}; update magcal or the firmware.")
        for name, scale in (("accel", reply.accel_scale), ("gyro", reply.gyro_scale), ("mag", reply.mag_scale)):
            if not np.isfinite(scale) or scale <= 0:
                raise DeviceError(f"{self.name} reports a {name} scale of {scale}; its firmware is misconfigured.")
        self.identity = reply
        self._scales = np.repeat([reply.accel_scale, reply.gyro_scale, reply.mag_scale], 3).astype(np.float64)
        self.info = board_info_from_identity(reply)
        return self.info

    def _start_stream(self, rate_hz: float | None) -> None:
        rate = 0 if rate_hz is None else int(round(rate_hz))
        if not 0 <= rate <= 0xFFFF:
            raise DeviceError(f"A stream rate must be 0..65535 Hz, not {rate_hz}.")
        self._pending.clear()
        self._clock = StreamClock()
        self._request(m.StreamStart(rate))
        self._streaming = True

    def _stop_stream(self) -> None:
        self._request(m.StreamStop())
        self._streaming = False

    def _read_samples(self, timeout: float) -> list[Sample]:
        blocks = self._take_pending(timeout)
        return self._to_samples(blocks) if blocks else []

    def _to_samples(self, blocks) -> list[Sample]:
        block = concatenate(blocks)
        self._rejected += block.rejected
        if not len(block):
            return []
        t = self._clock.times(np.frombuffer(block.timestamp_us, dtype=np.uint32))
        self._clock.count(np.frombuffer(block.sample_counter, dtype=np.uint16))
        si = (np.frombuffer(block.counts, dtype=np.int16).reshape(-1, 9) * self._scales).tolist()
        no_mag = block.flags
        out = []
        for i, row in enumerate(si):
            mag = None if no_mag[i] & 1 else (row[6], row[7], row[8])
            out.append(Sample(float(t[i]), (row[0], row[1], row[2]), (row[3], row[4], row[5]), mag))
        return out

    @property
    def dropped_samples(self) -> int:
        return self._clock.lost + self._rejected

    def link_stats(self) -> dict:
        """Decoder counters plus dropped samples, for status output."""
        return {**self.decoder.counters(), "dropped_samples": self.dropped_samples}

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        try:
            reply = self._request(m.GetCal(WHICH[which]))
        except BoardRejected as exc:
            if exc.code == "NOTHING_STAGED":
                return None
            raise
        if not isinstance(reply, m.Cal):
            raise DeviceError(f"{self.name} answered GET_CAL with {type(reply).__name__}.")
        return reply.record

    def set_calibration(self, record) -> None:
        self._expect_ack(self._request(m.SetCal(record)), "SET_CAL")

    def commit(self) -> None:
        self._expect_ack(self._request(m.Commit(), timeout=self.commit_timeout), "COMMIT")

    def revert(self) -> None:
        self._expect_ack(self._request(m.Revert()), "REVERT")

    def factory_reset(self) -> None:
        self._expect_ack(self._request(m.FactoryReset(), timeout=self.commit_timeout), "FACTORY_RESET")

    def _expect_ack(self, reply, name):
        if not isinstance(reply, m.Ack):
            raise DeviceError(f"{self.name} answered {name} with {type(reply).__name__} instead of ACK.")

    def _close(self) -> None:
        self.transport.close()
