from hypothesis import given
from hypothesis import strategies as st

from firmware_protocol.framing import Frame, FrameDecoder
from firmware_protocol.messages import Ack, Sample, encode_message
from firmware_protocol.samples import counter_gaps, decode_samples

i16 = st.integers(-32768, 32767)
vec3 = st.tuples(i16, i16, i16)
samples = st.builds(Sample, st.integers(0, 2**32 - 1), st.integers(0, 0xFFFF), st.integers(0, 255), vec3, vec3, vec3)


@given(st.lists(samples, max_size=40))
def test_bulk_decode_equals_one_by_one(items):
    stream = b"".join(encode_message(s, n % 256) for n, s in enumerate(items))
    stream += encode_message(Ack(1, 2), 0)  # other messages are skipped
    block = decode_samples(FrameDecoder().feed(stream))
    assert len(block) == len(items) and block.rejected == 0
    assert [block.sample(i) for i in range(len(block))] == items
    assert list(block.timestamp_us) == [s.timestamp_us for s in items]
    assert list(block.counts) == [v for s in items for v in (*s.accel, *s.gyro, *s.mag)]


def test_short_and_wrong_version_samples_are_rejected_and_counted():
    good = Sample(5, 6, 1, (1, 2, 3), (4, 5, 6), (7, 8, 9))
    frames = [Frame(1, Sample.TYPE, 0, good.pack()), Frame(1, Sample.TYPE, 1, good.pack()[:24]),
              Frame(2, Sample.TYPE, 2, good.pack()), Frame(1, Sample.TYPE, 3, good.pack()[:25] + b"extra!")]
    block = decode_samples(frames)
    assert block.rejected == 2
    assert [block.sample(i) for i in range(len(block))] == [good, good]
    assert block.flags == b"\x01\x01"


def test_counter_gaps_wrap_at_65536():
    assert counter_gaps([65534, 65535, 0, 1]) == (0, 1)
    assert counter_gaps([65535, 2], previous=65533) == (1 + 2, 2)  # 65534 missing, then 0 and 1
    assert counter_gaps([], previous=7) == (0, 7)


def _columns(block):
    return (list(block.timestamp_us), list(block.sample_counter), bytes(block.flags), list(block.counts),
            block.rejected)


@given(st.lists(samples, max_size=40), st.lists(st.integers(0, 3), max_size=40))
def test_split_samples_equals_feed_then_decode_samples(items, kinds):
    """The strided fast path (a batch of 32-byte SAMPLE bodies) and the general path (mixed frames, 25-byte and
    over-long samples) give what feed() + decode_samples() give, and hand back every other frame in order."""
    from firmware_protocol.messages import Log
    from firmware_protocol.samples import split_samples
    from firmware_protocol.framing import encode_frame
    wire = []
    for n, s in enumerate(items):
        kind = kinds[n] if n < len(kinds) else 0
        payload = s.pack() if kind != 1 else s.pack()[:25]
        wire.append(encode_frame(Sample.TYPE, n % 256, payload + (b"xy" if kind == 2 else b"")))
        if kind == 3:
            wire.append(encode_message(Log(1, f"log {n}"), 0))
    stream = b"".join(wire)
    frames = FrameDecoder().feed(stream)
    block, others = split_samples(FrameDecoder().feed_bodies(stream))
    assert _columns(block) == _columns(decode_samples(frames))
    assert others == [f for f in frames if f.type != Sample.TYPE]


def test_feed_bodies_counts_like_feed():
    good = [encode_message(Sample(n, n, 0, (1, 2, 3), (4, 5, 6), (7, 8, 9)), n) for n in range(6)]
    corrupt = bytearray(good[2])
    corrupt[5] ^= 0x10
    stream = good[0] + good[1] + bytes(corrupt) + good[3] + b"\x07\x01\x00" + good[5]
    a, b = FrameDecoder(), FrameDecoder()
    frames, bodies = a.feed(stream), b.feed_bodies(stream)
    assert a.counters() == b.counters() == dict(frames=4, crc_errors=1, framing_errors=1, oversize=0, seq_gaps=2)
    assert [(f.version, f.type, f.seq, f.payload) for f in frames] == [
        (body[0], body[1], body[2], body[3:-2]) for body in bodies]
