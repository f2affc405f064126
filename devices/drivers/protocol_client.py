"""The protocol client: one request, one reply, over a framer (the transaction manager of the magcal protocol).

It owns sequence numbers, timeouts and retries, and checks that a reply answers its request: the sequence number it
echoes, the reply kind the request expects (IDENTITY for IDENTIFY, CAL for GET_CAL, ACK for the rest) and, for ACK
and NAK, the request type they echo. A NAK becomes BoardRejected with a hint saying what to do. Frames nobody asked
for are handed on: SAMPLE blocks to `on_samples`, LOG lines to `logs` and the logger.

Design: one thread, no reader thread. Every call reads the transport itself (a blocking read with a timeout, then
a drain of what is queued). Why not pyserial's ReaderThread: a single thread is deterministic (captures replay byte
for byte, tests never race), needs no locks or thread shutdown, and costs no more CPU because reads block in the
kernel until bytes arrive.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode, ProtocolError
from firmware_protocol.framing import MAX_WIRE_FRAME, Frame
from firmware_protocol.samples import SampleBlock

from devices.drivers.framer import StreamFramer
from devices.errors import BoardRejected, DeviceError, DeviceTimeout

log = logging.getLogger(__name__)

HINTS: dict[int, str] = {  # by NAK error code
    ErrorCode.BAD_CRC: "the request was garbled on the way; try again",
    ErrorCode.BAD_LENGTH: "the request had the wrong length for this firmware",
    ErrorCode.UNKNOWN_TYPE: "this firmware does not know that request",
    ErrorCode.OUT_OF_RANGE: "a value is outside what the board accepts",
    ErrorCode.NOTHING_STAGED: "there is no staged calibration; send one first",
    ErrorCode.STORAGE_FAILURE: "the board could not read or write its storage",
    ErrorCode.BUSY: "the board is busy; try again in a moment",
    ErrorCode.UNSUPPORTED_VERSION: "the board speaks another protocol version",
}
UNKNOWN_CODE_HINT = "the firmware gave an error code this magcal does not know"


def request_name(msg_type: int) -> str:
    """IDENTIFY, GET_CAL, ... as the user reads it in an error message."""
    cls = m.MESSAGE_TYPES.get(msg_type)
    return cls.__name__.upper() if cls else f"request 0x{msg_type:02X}"


def _ignore_samples(block: SampleBlock) -> None:
    """The default for a client whose caller does not stream: SAMPLE frames are dropped."""


class ProtocolClient:
    """Requests and replies on one framer; `board_name` is what a refusal calls the board (set after IDENTIFY)."""

    def __init__(self, framer: StreamFramer, *, timeout: float = 0.2, retries: int = 3,
                 on_samples: Callable[[SampleBlock], None] = _ignore_samples):
        self.framer = framer
        self.timeout = timeout
        self.retries = retries
        self.on_samples = on_samples
        self.board_name = framer.name
        self.logs: collections.deque[tuple[int, str]] = collections.deque(maxlen=200)  # (level, text) of LOGs
        self._tx_seq = 0
        self._replies: collections.deque[Frame] = collections.deque()

    @property
    def name(self) -> str:
        return self.framer.name

    # --- reading ------------------------------------------------------------------------------------------

    def pump(self, timeout: float) -> bool:
        """Read once (waiting up to timeout) and sort the frames; True when any bytes came."""
        received = self.framer.receive(timeout)
        if received is None:
            return False
        block, others = received
        if len(block) or block.rejected:
            self.on_samples(block)
        for frame in others:
            if frame.type == m.Log.TYPE:
                self._log(frame)
            else:
                self._replies.append(frame)
        return True

    def _log(self, frame: Frame) -> None:
        try:
            msg = m.decode_message(frame)
        except ProtocolError:
            return
        if not isinstance(msg, m.Log):
            return
        self.logs.append((int(msg.level), msg.text))
        log.info("%s says: %s", self.name, msg.text)

    # --- requests -----------------------------------------------------------------------------------------

    def _send(self, msg: m.Message) -> tuple[int, int]:
        """Send `msg`; its sequence number and its length on the wire."""
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        sent = self.framer.send(msg, seq)
        return seq, sent

    def reply_timeout(self, timeout: float, sent: int) -> float:
        """How long one try waits: the board's own time (`timeout`) plus the time the request and the longest
        reply take on the wire at the link's byte rate (a 99-byte SET_CAL takes 0.3 s at 3 ms per byte, longer
        than the 0.2 s a board needs to answer)."""
        byte_time = getattr(self.framer.transport, "byte_time_s", 0.0) or 0.0
        return timeout + (sent + MAX_WIRE_FRAME) * byte_time

    def _take_reply(self, seq: int, request: m.Message) -> m.Message | None:
        """The decoded reply to request `seq` if it has arrived (stale replies to earlier tries are dropped)."""
        while self._replies:
            frame = self._replies.popleft()
            try:
                reply = m.decode_message(frame)
            except ProtocolError as exc:
                log.warning("%s sent a reply that does not decode: %s", self.name, exc)
                continue
            if isinstance(reply, m.Identity):  # IDENTITY echoes no sequence number
                if isinstance(request, m.Identify):
                    return reply
                continue
            if getattr(reply, "request_seq", None) != seq:
                continue  # a late answer to an earlier try
            return reply
        return None

    def request(self, msg: m.Message, timeout: float | None = None) -> m.Message:
        """Send `msg` and return its reply, retrying on silence.

        A NAK raises BoardRejected, a reply of the wrong kind DeviceError, silence after every try DeviceTimeout.
        """
        timeout = self.timeout if timeout is None else timeout
        name = request_name(msg.TYPE)
        wait = timeout
        for _attempt in range(1 + self.retries):
            seq, sent = self._send(msg)
            wait = self.reply_timeout(timeout, sent)
            deadline = time.monotonic() + wait
            while True:
                reply = self._take_reply(seq, msg)
                if reply is not None:
                    return self._checked(msg, reply)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.pump(remaining)
        raise DeviceTimeout(f"{self.name} did not answer {name} after {1 + self.retries} tries "
                            f"({wait * 1000:.0f} ms each); check that the board runs magcal firmware and that "
                            "the port and baud rate are right.")

    def _checked(self, request: m.Message, reply: m.Message) -> m.Message:
        """`reply` if it is the answer `request` expects; raises BoardRejected for a NAK, DeviceError otherwise."""
        name = request_name(request.TYPE)
        echoed = getattr(reply, "request_type", request.TYPE)
        if echoed != request.TYPE:
            raise DeviceError(f"{self.name} answered {name} with {type(reply).__name__} for "
                              f"{request_name(echoed)}; its firmware mixes up requests.")
        if isinstance(reply, m.Nak):
            code = reply.error_code
            code_name = code.name if isinstance(code, ErrorCode) else f"error {int(code)}"
            hint = HINTS.get(code, UNKNOWN_CODE_HINT)
            raise BoardRejected(f"{self.board_name} refused {name} ({code_name}): {hint}.", code=code_name)
        expected = request.REPLY
        if expected is not None and not isinstance(reply, expected):
            detail = {m.Identity: "; it is not a magcal board", m.Ack: " instead of ACK"}.get(expected, "")
            raise DeviceError(f"{self.name} answered {name} with {type(reply).__name__}{detail}.")
        return reply
