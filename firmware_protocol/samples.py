"""Bulk path for SAMPLE frames: unpack many payloads at once into flat arrays (stdlib `array`, no numpy).

`split_samples(decoder.feed_bodies(data))` is the drivers' path: a batch of SAMPLE bodies straight to
columns with strided slices, no object per sample (bench/protocol.py: about 1.4x a plain per-frame
cobs/crc_hqx/struct loop). `decode_samples(frames)` does the same from Frame objects. Columns are arrays
so a driver can hand them to numpy without a copy (`numpy.frombuffer(block.counts, dtype="<i2")`).
"""

from __future__ import annotations

import sys
from array import array
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from itertools import repeat
from operator import itemgetter
from typing import Any

from .framing import HEADER_SIZE, MIN_BODY, VERSION, Frame
from .messages import Sample

SAMPLE_TYPE = Sample.TYPE
_FIELDS_SIZE = Sample.FIELDS_SIZE  # 25: the bytes a receiver needs; the reserved u16 after them is ignored


def _typecode(size: int) -> str:
    """The array typecode of an unsigned integer of `size` bytes on this platform."""
    for code in ("I", "L"):
        if array(code).itemsize == size:
            return code
    raise RuntimeError(f"No unsigned {size}-byte array type on this platform.")  # pragma: no cover


_U32 = _typecode(4)
_SAMPLE_BODY = MIN_BODY + 27  # 32: header, the 27-byte payload of every sender, CRC
_PAYLOAD: Callable[[bytes], bytes] = itemgetter(slice(HEADER_SIZE, -2))
_VERSION: Callable[[Any], int] = itemgetter(0)
_TYPE: Callable[[Any], int] = itemgetter(1)
_SEQ: Callable[[Any], int] = itemgetter(2)


@dataclass
class SampleBlock:
    """Many SAMPLE payloads as columns. `counts` holds 9 int16 per sample: ax ay az gx gy gz mx my mz."""

    timestamp_us: array[int]  # u32, device clock, wraps at 2**32
    sample_counter: array[int]  # u16, wraps at 2**16
    flags: bytes  # one byte per sample; bit0 NO_NEW_MAG
    counts: array[int]  # int16, 9 per sample, raw counts in body FRD axes
    rejected: int = 0  # SAMPLE frames skipped: payload shorter than 25 bytes or wrong version

    def __len__(self) -> int:
        return len(self.timestamp_us)

    def sample(self, index: int) -> Sample:
        """Sample `index` as a Sample message (slow path, for tests and debugging)."""
        c = self.counts[9 * index:9 * index + 9]
        return Sample(self.timestamp_us[index], self.sample_counter[index], self.flags[index],
                      tuple(c[0:3]), tuple(c[3:6]), tuple(c[6:9]))


_FRAME_PAYLOAD: Callable[[Frame], bytes] = itemgetter(3)
_FIELD_TIMESTAMP: Callable[[bytes], bytes] = itemgetter(slice(0, 4))
_FIELD_COUNTER: Callable[[bytes], bytes] = itemgetter(slice(4, 6))
_FIELD_FLAGS: Callable[[bytes], int] = itemgetter(6)
_FIELD_COUNTS: Callable[[bytes], bytes] = itemgetter(slice(7, _FIELDS_SIZE))


def decode_samples(frames: Sequence[Frame]) -> SampleBlock:
    """Unpack every SAMPLE frame in `frames` (other types are skipped) into one SampleBlock, in order."""
    count = len(frames)
    types = bytes(map(_TYPE, frames))
    wanted = types.count(SAMPLE_TYPE)
    if wanted == count and bytes(map(_VERSION, frames)).count(VERSION) == count:
        payloads = list(map(_FRAME_PAYLOAD, frames))
    else:
        payloads = [f[3] for f in frames if f[1] == SAMPLE_TYPE and f[0] == VERSION]
    if payloads and min(map(len, payloads)) < _FIELDS_SIZE:
        payloads = [p for p in payloads if len(p) >= _FIELDS_SIZE]
    # map() over C-level itemgetters: one pass per column without a Python step per sample.
    timestamps = array(_U32, b"".join(map(_FIELD_TIMESTAMP, payloads)))
    counters = array("H", b"".join(map(_FIELD_COUNTER, payloads)))
    flags = bytes(map(_FIELD_FLAGS, payloads))
    counts = array("h", b"".join(map(_FIELD_COUNTS, payloads)))
    if sys.byteorder == "big":  # pragma: no cover - the wire is little-endian
        for column in (timestamps, counters, counts):
            column.byteswap()
    return SampleBlock(timestamps, counters, flags, counts, rejected=wanted - len(payloads))


def concatenate(blocks: Sequence[SampleBlock]) -> SampleBlock:
    """One SampleBlock holding the samples of `blocks` in order."""
    if len(blocks) == 1:
        return blocks[0]
    timestamps, counters, counts = array(_U32), array("H"), array("h")
    flags: list[bytes] = []
    rejected = 0
    for block in blocks:
        timestamps += block.timestamp_us
        counters += block.sample_counter
        counts += block.counts
        flags.append(block.flags)
        rejected += block.rejected
    return SampleBlock(timestamps, counters, b"".join(flags), counts, rejected=rejected)


def split_samples(bodies: Sequence[bytes]) -> tuple[SampleBlock, list[Frame]]:
    """(SampleBlock of the SAMPLE frames, [Frame] of every other frame) from FrameDecoder.feed_bodies() output.

    A stream of samples is a batch of equal 32-byte bodies: their fields are then cut out of one joined
    buffer with strided slices (C loops over the whole batch, no Python step or object per sample), which is
    what lets the drivers' path keep up with a plain per-frame cobs/crc/struct loop (bench/protocol.py).
    Anything else (other types, other lengths, another version) takes the general path, with equal results.
    """
    count = len(bodies)
    if not count:
        return _empty_block(), []
    if set(map(len, bodies)) == {_SAMPLE_BODY}:
        joined = b"".join(bodies)
        if (joined[0::_SAMPLE_BODY] == bytes((VERSION,)) * count
                and joined[1::_SAMPLE_BODY] == bytes((SAMPLE_TYPE,)) * count):
            return _block_from_sample_bodies(joined, count), []
    types = bytes(map(_TYPE, bodies))
    frames = list(map(tuple.__new__, repeat(Frame, count),
                      zip(bytes(map(_VERSION, bodies)), types, bytes(map(_SEQ, bodies)), map(_PAYLOAD, bodies))))
    if SAMPLE_TYPE not in types:
        return _empty_block(), frames
    others = [f for f in frames if f[1] != SAMPLE_TYPE]
    return decode_samples(frames), others


def _empty_block() -> SampleBlock:
    return SampleBlock(array(_U32), array("H"), b"", array("h"))


def _interleave(joined: bytes, offset: int, width: int, count: int) -> bytearray:
    """The `width`-byte field at `offset` of every 32-byte body in `joined`, packed back to back."""
    out = bytearray(width * count)
    for k in range(width):
        out[k::width] = joined[offset + k::_SAMPLE_BODY]
    return out


def _block_from_sample_bodies(joined: bytes, count: int) -> SampleBlock:
    """SampleBlock from `count` joined 32-byte SAMPLE bodies (header 3 bytes, payload 27, CRC 2)."""
    timestamps = array(_U32, _interleave(joined, 3, 4, count))
    counters = array("H", _interleave(joined, 7, 2, count))
    flags = joined[9::_SAMPLE_BODY]
    # The nine counts start at body offset 10, an even offset: int16 words 5..13 of each 16-word body.
    words = array("h", joined)
    counts = array("h", bytes(18 * count))
    for k in range(9):
        counts[k::9] = words[5 + k::_SAMPLE_BODY // 2]
    if sys.byteorder == "big":  # pragma: no cover - the wire is little-endian
        for column in (timestamps, counters, counts):
            column.byteswap()
    return SampleBlock(timestamps, counters, flags, counts)


def counter_gaps(counters: Iterable[int], previous: int | None = None) -> tuple[int, int | None]:
    """Samples lost according to the wrapping u16 sample_counter: sum of (c - previous - 1) mod 2**16.

    `previous` is the last counter of the block before (None at stream start). Returns (lost, last counter).
    """
    lost = 0
    for value in counters:
        if previous is not None:
            lost += (value - previous - 1) & 0xFFFF
        previous = value
    return lost, previous
