"""Frames on the wire: COBS(version, type, seq, payload, CRC-16 LE) followed by one 0x00 delimiter.

`FrameDecoder` is the one decoder every transport and driver uses. It works on whole chunks: each feed()
splits its bytes on the delimiter and hands complete chunks to C-backed COBS and CRC, so its cost is a few
C calls per frame instead of a Python step per byte. Only the unfinished tail is kept between calls, and
that tail never exceeds MAX_ENCODED bytes.
"""

from binascii import crc_hqx
from collections import namedtuple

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

Frame = namedtuple("Frame", "version type seq payload")
Frame.__doc__ = "One decoded frame with a good CRC: header fields as ints, payload as bytes."

_make_frame = tuple.__new__  # skips namedtuple's argument parsing on the hot path


def encode_frame(msg_type, seq, payload=b"", version=VERSION):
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

    def __init__(self):
        self.reset()

    def reset(self):
        """Forget buffered bytes, the last sequence number and all counters."""
        self._pending = b""
        self._discarding = False  # inside an oversize chunk: drop bytes until the next delimiter
        self._last_seq = None
        self.crc_errors = 0
        self.framing_errors = 0
        self.oversize = 0
        self.seq_gaps = 0
        self.frames = 0

    @property
    def buffered(self):
        """Bytes of an unfinished chunk held for the next feed() (never more than MAX_ENCODED)."""
        return len(self._pending)

    def counters(self):
        """The counters as a dict, for logs and status output."""
        return {
            "frames": self.frames,
            "crc_errors": self.crc_errors,
            "framing_errors": self.framing_errors,
            "oversize": self.oversize,
            "seq_gaps": self.seq_gaps,
        }

    def feed(self, data):
        """Take the next bytes of the stream; return the list of frames they complete, in order."""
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
        return self._decode_chunks(chunks)

    def _decode_chunks(self, chunks):
        if b"" in chunks:  # idle fill between delimiters is not an error
            chunks = [chunk for chunk in chunks if chunk]
            if not chunks:
                return []
        # Fast path: one C call per chunk. Any oversize or invalid chunk sends the batch down the careful path.
        if max(map(len, chunks)) > MAX_ENCODED:
            bodies = self._decode_carefully(chunks)
        else:
            try:
                bodies = list(map(decode_raw, chunks))
            except DECODE_ERRORS:
                bodies = self._decode_carefully(chunks)
        frames = []
        append = frames.append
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
                append(_make_frame(Frame, (body[0], body[1], seq, body[3:-2])))
        self._last_seq = last
        self.seq_gaps += gaps
        self.framing_errors += short
        self.crc_errors += bad_crc
        self.frames += len(frames)
        return frames

    def _decode_carefully(self, chunks):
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
