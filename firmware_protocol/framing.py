"""Frames on the wire: COBS(version, type, seq, payload, CRC-16 LE) followed by one 0x00 delimiter.

`FrameDecoder` is the one decoder every transport and driver uses. It works on whole chunks: each feed()
splits its bytes on the delimiter and hands complete chunks to C-backed COBS and CRC. A batch of good,
consecutive frames (a healthy link) is checked with map/join/compare over the whole batch, so no Python
bytecode runs per frame; anything else is judged frame by frame. Only the unfinished tail is kept between
calls, and that tail never exceeds MAX_ENCODED bytes.
"""

import sys
from array import array
from binascii import crc_hqx
from collections.abc import Callable, Sequence
from itertools import repeat
from operator import itemgetter
from typing import Any, NamedTuple

from .cobs_codec import DECODE_ERRORS, decode_raw, encode_raw
from .errors import FrameError

VERSION = 1
DELIMITER = b"\x00"
HEADER_SIZE = 3  # version, type, seq
CRC_SIZE = 2
MAX_PAYLOAD = 245
MIN_BODY = HEADER_SIZE + CRC_SIZE  # 5
MAX_BODY = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE  # 250
MAX_ENCODED = MAX_BODY + 1  # 251: COBS of the longest body; a longer chunk counts as oversize (SPEC.md §2.1)
MAX_WIRE_FRAME = MAX_ENCODED + 1  # 252, with its delimiter


class Frame(NamedTuple):
    """One decoded frame with a good CRC: header fields as ints, payload as bytes."""

    version: int
    type: int
    seq: int
    payload: bytes


_make_frame: Callable[..., Frame] = tuple.__new__  # skips namedtuple's argument parsing on the hot path

# Bulk path helpers: C-level callables, so checking a batch of frames runs no Python bytecode per frame.
_HEAD: Callable[[bytes], bytes] = itemgetter(slice(None, -2))  # body without its CRC
_CRC_BYTES: Callable[[bytes], bytes] = itemgetter(slice(-2, None))
_PAYLOAD: Callable[[bytes], bytes] = itemgetter(slice(3, -2))
_VERSION: Callable[[Any], int] = itemgetter(0)
_TYPE: Callable[[Any], int] = itemgetter(1)
_SEQ: Callable[[Any], int] = itemgetter(2)
_SEQ_CYCLE = bytes(range(256)) * 2
_BIG_ENDIAN = sys.byteorder == "big"


def _consecutive(start: int, count: int) -> bytes:
    """The sequence numbers start, start+1, ... (mod 256) of `count` frames in a row, as bytes."""
    laps = _SEQ_CYCLE[start:start + 256] * (count // 256 + 1)
    return laps[:count]


def encode_frame(msg_type: int, seq: int, payload: bytes = b"", version: int = VERSION) -> bytes:
    """Build the wire bytes of one frame: COBS-encoded body plus the trailing 0x00 delimiter."""
    for name, value in (("message type", msg_type), ("sequence number", seq), ("version", version)):
        if not isinstance(value, int) or not 0 <= value <= 255:
            raise FrameError(f"Frame {name} must be an integer 0..255, got {value!r}.")
    payload = bytes(payload)
    if len(payload) > MAX_PAYLOAD:
        raise FrameError(f"Frame payload is {len(payload)} bytes; the maximum is {MAX_PAYLOAD}.")
    body = bytes((version, msg_type, seq)) + payload
    body += crc_hqx(body, 0xFFFF).to_bytes(2, "little")
    return encode_raw(body) + DELIMITER


class FrameDecoder:
    """Incremental decoder: feed() any pieces of the byte stream, get back the complete good frames.

    Counters (SPEC.md "Decoder behaviour"): `crc_errors`, `framing_errors`, `oversize`, `seq_gaps`
    (frames missing between consecutive delivered frames, by sequence number), and `frames`
    (frames delivered).
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget buffered bytes, the last sequence number and all counters."""
        self._pending = b""
        self._discarding = False  # inside an oversize chunk: drop bytes until the next delimiter
        self._last_seq: int | None = None
        self.crc_errors = 0
        self.framing_errors = 0
        self.oversize = 0
        self.seq_gaps = 0
        self.frames = 0

    @property
    def buffered(self) -> int:
        """Bytes of an unfinished chunk held for the next feed() (never more than MAX_ENCODED)."""
        return len(self._pending)

    def counters(self) -> dict[str, int]:
        """The counters as a dict, for logs and status output."""
        return {
            "frames": self.frames,
            "crc_errors": self.crc_errors,
            "framing_errors": self.framing_errors,
            "oversize": self.oversize,
            "seq_gaps": self.seq_gaps,
        }

    def feed(self, data: bytes) -> list[Frame]:
        """Take the next bytes of the stream; return the list of frames they complete, in order."""
        bodies = self.feed_bodies(data)
        if not bodies:
            return []
        count = len(bodies)
        return list(map(_make_frame, repeat(Frame, count),
                        zip(bytes(map(_VERSION, bodies)), bytes(map(_TYPE, bodies)), bytes(map(_SEQ, bodies)),
                            map(_PAYLOAD, bodies))))

    def feed_bodies(self, data: bytes) -> list[bytes]:
        """As feed(), but each good frame comes back as its whole decoded body (version, type, seq, payload,
        CRC) instead of a Frame: for bulk readers (firmware_protocol.samples.split_samples) that slice many
        bodies at once and would only take the Frames apart again. Counters are kept exactly as by feed()."""
        if not data:
            return []
        if type(data) is not bytes:
            data = bytes(data)
        if self._discarding:
            end = data.find(0)
            if end < 0:
                return []
            self._discarding = False
            data = data[end + 1:]
        if self._pending:
            data = self._pending + data
        chunks = data.split(DELIMITER)
        tail = chunks.pop()
        if len(tail) > MAX_ENCODED:
            self.oversize += 1
            self._discarding = True
            self._pending = b""
        else:
            self._pending = tail
        if not chunks:
            return []
        if b"" in chunks:  # idle fill between delimiters is not an error
            chunks = [chunk for chunk in chunks if chunk]
            if not chunks:
                return []
        # One C call per chunk. Any oversize or invalid chunk sends the batch down the careful path.
        if max(map(len, chunks)) > MAX_ENCODED:
            bodies = self._decode_carefully(chunks)
        else:
            try:
                bodies = list(map(decode_raw, chunks))
            except DECODE_ERRORS:
                bodies = self._decode_carefully(chunks)
        if self._all_good(bodies):
            return bodies
        return self._judge_each(bodies)

    def _all_good(self, bodies: Sequence[bytes]) -> bool:
        """True (and counted) when every body is long enough, has a good CRC and follows its predecessor's
        sequence number: the common case of a healthy link, checked with C-level map/join/compare over the
        whole batch instead of a Python step per frame (bench/protocol.py measures it against such a loop)."""
        count = len(bodies)
        if not count or min(map(len, bodies)) < MIN_BODY:
            return False
        stored = array("H", b"".join(map(_CRC_BYTES, bodies)))
        if _BIG_ENDIAN:  # pragma: no cover - the wire is little-endian
            stored.byteswap()
        if list(map(crc_hqx, map(_HEAD, bodies), repeat(0xFFFF, count))) != stored.tolist():
            return False
        seqs = bytes(map(_SEQ, bodies))
        last = self._last_seq
        if seqs != _consecutive(seqs[0] if last is None else (last + 1) & 0xFF, count):
            return False
        self._last_seq = seqs[-1]
        self.frames += count
        return True

    def _judge_each(self, bodies: Sequence[bytes]) -> list[bytes]:
        """The good bodies, judging them one by one and counting every short, corrupt or missing frame."""
        good: list[bytes] = []
        append = good.append
        last = self._last_seq
        gaps = short = bad_crc = 0
        for body in bodies:
            if len(body) < MIN_BODY:
                short += 1
            elif crc_hqx(body[:-2], 0xFFFF) != body[-2] | body[-1] << 8:
                bad_crc += 1
            else:
                seq = body[2]
                if last is not None:
                    gaps += (seq - last - 1) & 0xFF
                last = seq
                append(body)
        self._last_seq = last
        self.seq_gaps += gaps
        self.framing_errors += short
        self.crc_errors += bad_crc
        self.frames += len(good)
        return good

    def _decode_carefully(self, chunks: Sequence[bytes]) -> list[bytes]:
        """COBS-decode chunk by chunk, counting oversize and invalid COBS; returns the decoded bodies."""
        bodies = []
        for chunk in chunks:
            if len(chunk) > MAX_ENCODED:
                self.oversize += 1
                continue
            try:
                bodies.append(decode_raw(chunk))
            except DECODE_ERRORS:
                self.framing_errors += 1
        return bodies
