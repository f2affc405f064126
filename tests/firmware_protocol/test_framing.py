import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import cobs_codec
from firmware_protocol.crc import crc16
from firmware_protocol.errors import FrameError
from firmware_protocol.framing import (MAX_ENCODED, MAX_PAYLOAD, MAX_WIRE_FRAME, Frame, FrameDecoder, encode_frame)

COUNTERS = ("crc_errors", "framing_errors", "oversize", "seq_gaps")


def frames_of(vector):
    return [Frame(f["version"], f["type"], f["seq"], bytes.fromhex(f["payload"])) for f in vector["frames"]]


def feed(decoder, stream, cuts):
    bounds = [0, *cuts, len(stream)]
    out = []
    for start, end in zip(bounds, bounds[1:]):
        out += decoder.feed(stream[start:end])
        assert decoder.buffered <= MAX_ENCODED
    return out


def counters(decoder):
    return {name: getattr(decoder, name) for name in COUNTERS}


def test_encode_frame_by_hand():
    # STREAM_STOP, seq 2: body 01 03 02 + CRC-16/IBM-3740 little-endian, COBS, delimiter.
    body = b"\x01\x03\x02"
    crc = crc16(body)
    assert crc == 0x8EBD
    assert encode_frame(0x03, 2) == b"\x06\x01\x03\x02\xbd\x8e\x00"


def test_encode_frame_rejects_bad_fields():
    with pytest.raises(FrameError, match="payload is 246 bytes"):
        encode_frame(0x90, 0, bytes(MAX_PAYLOAD + 1))
    with pytest.raises(FrameError, match="sequence number"):
        encode_frame(0x01, 256)
    with pytest.raises(FrameError, match="message type"):
        encode_frame(-1, 0)
    assert len(encode_frame(0x90, 0, b"\x01" * MAX_PAYLOAD)) == 252  # 250-byte body -> 251 COBS + delimiter


def test_every_vector_whole_bytewise_and_split(frame_vectors):
    assert len(frame_vectors) >= 30
    for vector in frame_vectors:
        stream = bytes.fromhex(vector["stream"])
        for cuts in ([], range(1, len(stream)), vector["splits"]):
            decoder = FrameDecoder()
            assert feed(decoder, stream, cuts) == frames_of(vector), vector["name"]
            assert counters(decoder) == vector["counts"], vector["name"]


def test_vectors_fed_at_random_cuts(frame_vectors):
    rng = random.Random(7)
    for vector in frame_vectors:
        stream = bytes.fromhex(vector["stream"])
        for _ in range(5):
            cuts = sorted(rng.sample(range(1, len(stream)), min(len(stream) - 1, rng.randrange(1, 6))))
            decoder = FrameDecoder()
            assert feed(decoder, stream, cuts) == frames_of(vector), vector["name"]
            assert counters(decoder) == vector["counts"], vector["name"]


def test_vectors_back_to_back_in_one_decoder(frame_vectors):
    # Counters add up across vectors when each stream is flushed by a delimiter first.
    decoder = FrameDecoder()
    expected = dict.fromkeys(("crc_errors", "framing_errors", "oversize"), 0)
    for vector in frame_vectors:
        decoder.feed(b"\x00")
        assert decoder.feed(bytes.fromhex(vector["stream"])) == frames_of(vector)
        for name in expected:
            expected[name] += vector["counts"][name]
        decoder.feed(b"\x00")  # ends the truncated stream's chunk: then it counts
        if vector["name"] == "truncated":
            expected["framing_errors"] += 1
        assert {name: getattr(decoder, name) for name in expected} == expected, vector["name"]


def test_truncated_chunk_counts_only_when_its_delimiter_arrives():
    frame = encode_frame(0x82, 3, bytes(27))
    decoder = FrameDecoder()
    assert decoder.feed(frame[:-5]) == []
    assert (decoder.crc_errors, decoder.framing_errors, decoder.buffered) == (0, 0, len(frame) - 5)
    decoder.feed(b"\x00")
    assert decoder.crc_errors + decoder.framing_errors == 1
    assert decoder.buffered == 0


def test_oversize_is_counted_when_the_252nd_byte_arrives_and_never_buffered():
    decoder = FrameDecoder()
    decoder.feed(b"\x41" * MAX_ENCODED)
    assert (decoder.oversize, decoder.buffered) == (0, MAX_ENCODED)
    decoder.feed(b"\x41")
    assert (decoder.oversize, decoder.buffered) == (1, 0)
    decoder.feed(b"\x41" * 5000)  # still the same chunk: dropped, not counted again
    assert (decoder.oversize, decoder.buffered) == (1, 0)
    frame = encode_frame(0x80, 9, b"\x01\x02")
    assert decoder.feed(b"\x42\x00" + frame) == [Frame(1, 0x80, 9, b"\x01\x02")]
    assert (decoder.oversize, decoder.framing_errors, decoder.crc_errors) == (1, 0, 0)


def test_delimiter_in_the_same_feed_as_the_overflow():
    decoder = FrameDecoder()
    frame = encode_frame(0x80, 1, b"\x05\x06")
    assert decoder.feed(b"\x41" * 300 + b"\x00" + frame + b"\x41" * 400) == [Frame(1, 0x80, 1, b"\x05\x06")]
    assert decoder.oversize == 2 and decoder.buffered == 0  # the unfinished 400-byte tail counts at once
    assert decoder.feed(b"\x00" + frame) == [Frame(1, 0x80, 1, b"\x05\x06")]
    assert decoder.oversize == 2


def test_seq_gaps_count_missing_frames_modulo_256():
    decoder = FrameDecoder()
    stream = b"".join(encode_frame(0x80, seq, b"\x00\x00") for seq in (250, 251, 3, 3, 4))
    assert [f.seq for f in decoder.feed(stream)] == [250, 251, 3, 3, 4]
    # 251 -> 3 misses 252..255,0,1,2 (7); the repeated 3 reads as 255 missing (a full wrap).
    assert decoder.seq_gaps == 7 + 255
    assert decoder.frames == 5


def test_bad_frames_do_not_move_the_sequence_tracking():
    decoder = FrameDecoder()
    good = [encode_frame(0x80, seq, b"") for seq in (1, 2, 3)]
    corrupt = bytearray(good[1])
    corrupt[3] ^= 0x40
    decoder.feed(good[0] + bytes(corrupt) + good[2])
    assert (decoder.crc_errors, decoder.seq_gaps) == (1, 1)


def test_reset_clears_buffer_and_counters():
    decoder = FrameDecoder()
    decoder.feed(b"\x05\x01\x00\x41" * 3 + b"\x41\x41")
    assert decoder.framing_errors == 3 and decoder.buffered == 3
    decoder.reset()
    assert decoder.counters() == dict(frames=0, crc_errors=0, framing_errors=0, oversize=0, seq_gaps=0)
    assert decoder.buffered == 0


def test_feed_accepts_bytearray_and_memoryview():
    frame = encode_frame(0x03, 2)
    decoder = FrameDecoder()
    assert decoder.feed(bytearray(frame[:3])) == []
    assert decoder.feed(memoryview(frame[3:])) == [Frame(1, 0x03, 2, b"")]


def test_the_longest_frame_a_sender_makes_is_the_longest_a_decoder_takes():
    """SPEC.md §2.1/§3: payload 0..245, body <= 250, chunk <= 251, frame <= 252 on the wire; the decoder's
    limit is exactly the longest chunk, so it never delivers a payload no sender may send (246 bytes)."""
    assert (MAX_PAYLOAD, MAX_ENCODED, MAX_WIRE_FRAME) == (245, 251, 252)
    longest = encode_frame(0x90, 0, b"\x01" * MAX_PAYLOAD)
    assert len(longest) == MAX_WIRE_FRAME
    decoder = FrameDecoder()
    assert decoder.feed(longest) == [Frame(1, 0x90, 0, b"\x01" * MAX_PAYLOAD)]
    head = bytes((1, 0x90, 0)) + b"\x01" * 246
    chunk = cobs_codec.encode(head + crc16(head).to_bytes(2, "little"))
    assert len(chunk) == MAX_ENCODED + 1
    assert decoder.feed(chunk + b"\x00") == [] and decoder.oversize == 1


# --- property tests ---------------------------------------------------------------------------------------

payloads = st.binary(max_size=MAX_PAYLOAD)
header_byte = st.integers(0, 255)


# Garbage with whole frames among it, so the property sees both rejected chunks and delivered frames.
streams = st.lists(st.one_of(st.binary(max_size=300), st.builds(encode_frame, header_byte, header_byte, payloads)),
                   max_size=8).map(b"".join)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=2000), streams), st.lists(st.integers(0, 2000), max_size=8))
def test_arbitrary_bytes_never_raise_and_never_overbuffer(data, cuts):
    """feed() takes any bytes without raising, buffers at most MAX_ENCODED (checked in feed()), and delivers only
    frames that stand whole between delimiters in the input, each counted once."""
    decoder = FrameDecoder()
    cuts = sorted(c for c in set(cuts) if 0 < c < len(data))
    frames = feed(decoder, data, cuts)
    assert decoder.frames == len(frames)
    delimited = b"\x00" + data
    for frame in frames:
        assert len(frame.payload) <= MAX_PAYLOAD
        assert b"\x00" + encode_frame(frame.type, frame.seq, frame.payload, version=frame.version) in delimited


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), header_byte, header_byte, payloads, st.integers(1, 64))
def test_valid_frame_after_any_garbage_and_a_delimiter_is_recovered(garbage, msg_type, seq, payload, piece):
    frame = encode_frame(msg_type, seq, payload)
    stream = garbage + b"\x00" + frame
    decoder = FrameDecoder()
    frames = feed(decoder, stream, range(piece, len(stream), piece))
    assert frames[-1] == Frame(1, msg_type, seq, payload)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(header_byte, header_byte, payloads, header_byte), min_size=1, max_size=6),
       st.integers(1, 300))
def test_any_frames_round_trip_through_the_decoder(items, piece):
    stream = b"".join(encode_frame(t, s, p, version=v) for t, s, p, v in items)
    decoder = FrameDecoder()
    frames = feed(decoder, stream, range(piece, len(stream), piece))
    assert frames == [Frame(v, t, s, p) for t, s, p, v in items]
    assert (decoder.crc_errors, decoder.framing_errors, decoder.oversize) == (0, 0, 0)


@settings(max_examples=200, deadline=None)
@given(header_byte, header_byte, payloads, st.data())
def test_any_single_byte_error_in_a_body_is_a_crc_error(msg_type, seq, payload, data):
    head = bytearray((1, msg_type, seq)) + payload
    body = head + crc16(bytes(head)).to_bytes(2, "little")
    index = data.draw(st.integers(0, len(body) - 1))
    body[index] ^= data.draw(st.integers(1, 255))  # an 8-bit burst: CRC-16 detects every burst up to 16 bits
    decoder = FrameDecoder()
    assert decoder.feed(cobs_codec.encode(bytes(body)) + b"\x00") == []
    assert (decoder.crc_errors, decoder.framing_errors) == (1, 0)
