"""Write the shared test vectors: frames.json, records.json (for Python) and frames.txt, records.txt (for C).

    python firmware_protocol/vectors/generate.py [--out DIR]

Output is deterministic (no randomness, no timestamps), so the committed files must equal a fresh run;
a test checks that. Every vector states its expected frames and counters here, literally; before writing,
the script checks them against two decoders (a plain whole-stream reference and FrameDecoder fed whole,
byte by byte and at the listed splits) and stops if any disagree.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import math
import struct
import sys
from binascii import crc_hqx
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # use this tree's package, installed or not

from firmware_protocol import cobs_codec  # noqa: E402
from firmware_protocol.framing import MAX_ENCODED, MIN_BODY, Frame, FrameDecoder, encode_frame  # noqa: E402
from firmware_protocol.messages import (  # noqa: E402
    Ack, Cal, CalWhich, Capability, Commit, ErrorCode, FactoryReset, GetCal, Identify, Identity, Log,
    Message, Nak, Revert, Sample, Sensor, SetCal, StreamStart, StreamStop, encode_message)
from firmware_protocol.record import CalibrationRecord, RecordError  # noqa: E402

HERE = Path(__file__).resolve().parent
Vector = dict[str, Any]  # one test vector, as it goes into the JSON file
Counts = dict[str, int]

TYPICAL_RECORD = CalibrationRecord(
    method=4,
    hard_iron_uT=(12.5, -7.25, 30.0),
    soft_iron=(1.05, 0.02, -0.01, 0.02, 0.97, 0.03, -0.01, 0.03, 1.01),
    deviation_deg=(0.5, -1.2, 0.8, 0.1, -0.05),
    field_uT=48.9,
    dip_deg=64.2,
    quality_deg=0.8,
    timestamp=1718000000,
)

IDENTITY = Identity(
    protocol_version=1, fw_major=1, fw_minor=4, fw_patch=2,
    capabilities=Capability.CAN_STREAM | Capability.CAN_STORE | Capability.FACTORY_RESET | Capability.RATE_CONTROL,
    sensors=Sensor.ACCEL | Sensor.GYRO | Sensor.MAG,
    accel_rate_hz=200, gyro_rate_hz=200, mag_rate_hz=100,
    accel_scale=9.80665 / 16384, gyro_scale=0.00013315805, mag_scale=0.15,
    unique_id=bytes.fromhex("deadbeef01020304"), name="magcal-ref-board",
)

SAMPLE = Sample(timestamp_us=123456789, sample_counter=4660, flags=0,
                accel=(12, -34, -16384), gyro=(3, -2, 1), mag=(120, -45, 310))

# (name, message, seq, description): one golden frame per message type, plus a few extras.
GOLDEN = [
    ("identify", Identify(1, 1), 0, "IDENTIFY: host speaks versions 1..1"),
    ("identity", IDENTITY, 0x17, "IDENTITY of a reference board"),
    ("stream_start", StreamStart(100), 1, "STREAM_START at 100 Hz"),
    ("stream_stop", StreamStop(), 2, "STREAM_STOP (empty payload, 5-byte body)"),
    ("sample", SAMPLE, 3, "SAMPLE, level and still"),
    ("sample_no_new_mag", dataclasses.replace(SAMPLE, flags=1, sample_counter=4661, timestamp_us=123461789), 4,
     "SAMPLE with NO_NEW_MAG"),
    ("sample_zeros", Sample(0, 0, 0, (0, 0, 0), (0, 0, 0), (0, 0, 0)), 0, "SAMPLE of all zeros (COBS worst case)"),
    ("get_cal", GetCal(CalWhich.STORED), 5, "GET_CAL stored"),
    ("cal", Cal(5, CalWhich.STORED, TYPICAL_RECORD), 0x21, "CAL answering GET_CAL seq 5"),
    ("set_cal", SetCal(TYPICAL_RECORD), 6, "SET_CAL with the typical record"),
    ("commit", Commit(), 7, "COMMIT"),
    ("revert", Revert(), 8, "REVERT"),
    ("factory_reset", FactoryReset(), 9, "FACTORY_RESET"),
    ("ack", Ack(7, Commit.TYPE), 0x22, "ACK of COMMIT seq 7"),
    ("nak", Nak(6, SetCal.TYPE, ErrorCode.OUT_OF_RANGE), 0x23, "NAK OUT_OF_RANGE of SET_CAL seq 6"),
    ("log", Log(1, "calibration committed"), 0x24, "LOG info"),
    ("log_max_payload", Log(2, ("magcal-" * 35)[:244]), 0xFF, "LOG with the maximum 245-byte payload"),
]


def frame_of(msg: Message, seq: int) -> Frame:
    return Frame(1, msg.TYPE, seq, msg.pack())


def body_frame(body: bytes) -> bytes:
    """Wire bytes of an arbitrary body (any CRC) with its delimiter."""
    return cobs_codec.py_encode(body) + b"\x00"


def with_crc(head: bytes) -> bytes:
    return head + crc_hqx(head, 0xFFFF).to_bytes(2, "little")


def counts(crc: int = 0, framing: int = 0, oversize: int = 0, seq_gaps: int = 0) -> Counts:
    return {"crc_errors": crc, "framing_errors": framing, "oversize": oversize, "seq_gaps": seq_gaps}


def vector(name: str, description: str, stream: bytes, frames: Sequence[Frame], expected: Counts,
           splits: Iterable[int] = (), message: Message | None = None) -> Vector:
    v = {"name": name, "description": description, "stream": stream.hex(), "splits": list(splits),
         "frames": [{"version": f.version, "type": f.type, "seq": f.seq, "payload": f.payload.hex()} for f in frames],
         "counts": expected}
    if message is not None:
        v["message"] = {"class": type(message).__name__, "fields": to_json(message)}
    return v


def to_json(value: Any) -> Any:
    """Message or record fields as plain JSON values (bytes as hex, enums as ints, records as objects)."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (enum.IntEnum, enum.IntFlag)):
        return int(value)
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).hex()
    if isinstance(value, (tuple, list)):
        return [to_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "nan", "inf", "-inf": strict JSON has no such numbers
    return value


def frame_vectors() -> list[Vector]:
    vectors = []
    for name, msg, seq, description in GOLDEN:
        # Round the message through its payload so JSON floats are the binary32 values on the wire.
        wire_msg = type(msg).unpack(msg.pack())
        vectors.append(vector(name, description, encode_message(msg, seq), [frame_of(msg, seq)], counts(),
                              message=wire_msg))

    stop, stop_f = encode_message(StreamStop(), 2), frame_of(StreamStop(), 2)
    sample, sample_f = encode_message(SAMPLE, 3), frame_of(SAMPLE, 3)
    ack, ack_f = encode_message(Ack(7, 6), 0x22), frame_of(Ack(7, 6), 0x22)

    vectors += [
        vector("leading_delimiter", "a 0x00 before the frame flushes receiver garbage; it is not an error",
               b"\x00" + stop, [stop_f], counts()),
        vector("idle_fill", "runs of 0x00 around and between frames are idle fill",
               b"\x00\x00\x00" + stop + b"\x00\x00" + sample + b"\x00\x00\x00", [stop_f, sample_f],
               counts(seq_gaps=0)),
        vector("only_idle", "nothing but delimiters", b"\x00" * 16, [], counts()),
        vector("back_to_back", "consecutive frames with consecutive sequence numbers",
               stop + sample + encode_message(Commit(), 4), [stop_f, sample_f, frame_of(Commit(), 4)], counts()),
        vector("split_byte_by_byte", "a SAMPLE frame fed one byte at a time", sample, [sample_f], counts(),
               splits=range(1, len(sample))),
        vector("split_uneven", "three frames fed in uneven pieces, cuts inside and on frame boundaries",
               stop + sample + ack, [stop_f, sample_f, ack_f], counts(seq_gaps=(0x22 - 3 - 1)),
               splits=(1, 2, 6, 7, 20, len(stop + sample) - 1, len(stop + sample), len(stop + sample) + 3)),
        vector("garbage_invalid_cobs", "invalid COBS (code 7 with 3 bytes left) before a frame: 1 framing error",
               b"\x07\x11\x22\x33\x00" + stop, [stop_f], counts(framing=1)),
        vector("garbage_bad_crc", "valid COBS decoding to 6 bytes with a wrong CRC before a frame: 1 CRC error",
               b"\x07abcdef\x00" + stop, [stop_f], counts(crc=1)),
        vector("starts_mid_frame", "the stream starts inside a SAMPLE frame: one error, then resync",
               sample[9:] + sample, [sample_f], counts(framing=1)),
        vector("bad_crc", "a SAMPLE body with one payload byte changed after the CRC was computed, then a good frame",
               body_frame(_flip(with_crc(bytes((1, Sample.TYPE, 3)) + SAMPLE.pack()), 10)) + stop,
               [stop_f], counts(crc=1)),
        vector("crc_big_endian", "CRC stored big-endian instead of little-endian is a CRC error",
               body_frame(_crc_swapped(bytes((1, Commit.TYPE, 7)))) + stop, [stop_f], counts(crc=1)),
        vector("zero_injected", "a 0x00 injected into a SAMPLE frame splits it into two bad chunks",
               sample[:12] + b"\x00" + sample[12:] + stop, [stop_f], counts(crc=2)),
        vector("short_bodies", "chunks decoding to 4 bytes and to 0 bytes are framing errors",
               cobs_codec.py_encode(b"\x01\x03\x05\x00") + b"\x00\x01\x00" + stop, [stop_f], counts(framing=2)),
        vector("truncated", "the stream ends inside a frame: no frame and no error yet", sample[:20], [], counts()),
        vector("no_final_delimiter", "a whole frame without its delimiter is not delivered yet", sample[:-1], [],
               counts()),
        vector("truncated_then_frame", "a frame cut short by the leading delimiter of the next frame",
               sample[:-7] + b"\x00" + stop, [stop_f], counts(framing=1)),
        vector("boundary_251", "a 251-byte chunk (the longest a sender makes) is decoded (valid COBS, bad CRC)",
               b"\x01" * 251 + b"\x00" + stop, [stop_f], counts(crc=1)),
        vector("oversize_252", "a 252-byte chunk is oversize: discarded, counted once", b"\x41" * 252 + b"\x00" + stop,
               [stop_f], counts(oversize=1)),
        vector("longest_frame", "a 245-byte LOG payload: the longest frame, 252 bytes on the wire",
               encode_message(Log(1, "x" * 244), 1) + stop, [frame_of(Log(1, "x" * 244), 1), stop_f], counts()),
        vector("oversize_long", "a 600-byte chunk fed in pieces is counted once and never buffered whole",
               b"\x41" * 600 + b"\x00" + stop, [stop_f], counts(oversize=1), splits=(100, 251, 252, 253, 400, 600)),
        vector("oversize_two", "two oversize chunks in a row count 2", b"\x41" * 300 + b"\x00" + b"\x42" * 260
               + b"\x00" + stop, [stop_f], counts(oversize=2)),
        vector("wrong_version", "version byte 2 with a good CRC is delivered (the board answers NAK)",
               body_frame(with_crc(bytes((2, Identify.TYPE, 0, 2, 5)))), [Frame(2, Identify.TYPE, 0, b"\x02\x05")],
               counts()),
        vector("wrong_version_zero", "version byte 0 with a good CRC is delivered",
               body_frame(with_crc(bytes((0, Commit.TYPE, 1)))), [Frame(0, Commit.TYPE, 1, b"")], counts()),
        vector("unknown_type", "an unknown type with a good CRC is delivered (the board answers NAK UNKNOWN_TYPE)",
               encode_frame(0x55, 10, b"\x01\x02"), [Frame(1, 0x55, 10, b"\x01\x02")], counts()),
        vector("seq_wrap", "sequence numbers 254, 255, 0, 1: no gaps",
               b"".join(encode_message(Ack(s, 6), s) for s in (254, 255, 0, 1)),
               [frame_of(Ack(s, 6), s) for s in (254, 255, 0, 1)], counts()),
        vector("seq_gap", "sequence numbers 10 then 13: 2 frames missing (host-side seq_gaps)",
               encode_message(Ack(1, 6), 10) + encode_message(Ack(2, 6), 13),
               [frame_of(Ack(1, 6), 10), frame_of(Ack(2, 6), 13)], counts(seq_gaps=2)),
    ]
    for v in vectors:
        _check_frame_vector(v)
    return vectors


def _flip(body: bytes, index: int) -> bytes:
    return body[:index] + bytes((body[index] ^ 0x01,)) + body[index + 1:]


def _crc_swapped(head: bytes) -> bytes:
    return head + crc_hqx(head, 0xFFFF).to_bytes(2, "big")


def _reference_decode(stream: bytes) -> tuple[list[Frame], Counts]:
    """Whole-stream decoding straight from SPEC.md, independent of FrameDecoder's incremental tricks."""
    frames: list[Frame] = []
    got = counts()
    last = None
    for chunk in stream.split(b"\x00")[:-1]:  # the piece after the last delimiter is unfinished
        if not chunk:
            continue
        if len(chunk) > MAX_ENCODED:
            got["oversize"] += 1
            continue
        try:
            body = cobs_codec.py_decode(chunk)
        except cobs_codec.CobsError:
            got["framing_errors"] += 1
            continue
        if len(body) < MIN_BODY:
            got["framing_errors"] += 1
        elif crc_hqx(body[:-2], 0xFFFF) != int.from_bytes(body[-2:], "little"):
            got["crc_errors"] += 1
        else:
            if last is not None:
                got["seq_gaps"] += (body[2] - last - 1) % 256
            last = body[2]
            frames.append(Frame(body[0], body[1], body[2], body[3:-2]))
    return frames, got


def feed_pieces(decoder: FrameDecoder, stream: bytes, cuts: Iterable[int]) -> list[Frame]:
    frames: list[Frame] = []
    bounds = [0, *cuts, len(stream)]
    for start, end in zip(bounds, bounds[1:]):
        frames += decoder.feed(stream[start:end])
    return frames


def _check_frame_vector(v: Vector) -> None:
    stream = bytes.fromhex(v["stream"])
    want = [Frame(f["version"], f["type"], f["seq"], bytes.fromhex(f["payload"])) for f in v["frames"]]
    results = {"reference": _reference_decode(stream)}
    for label, cuts in (("whole", []), ("bytewise", range(1, len(stream))), ("splits", v["splits"])):
        decoder = FrameDecoder()
        frames = feed_pieces(decoder, stream, cuts)
        got = {k: getattr(decoder, k) for k in v["counts"]}
        results[label] = (frames, got)
    for label, (frames, got) in results.items():
        if frames != want or got != v["counts"]:
            raise SystemExit(f"vector {v['name']}: {label} decoding gives {frames} {got}, "
                             f"expected {want} {v['counts']}")


def _f32_step(value: float, steps: int) -> float:
    """The binary32 value `steps` representable numbers further from zero than `value` (nearer for steps < 0)."""
    bits = struct.unpack("<I", struct.pack("<f", value))[0]  # sign-magnitude: +1 grows the magnitude
    return struct.unpack("<f", struct.pack("<I", bits + steps))[0]


def record_vectors() -> list[Vector]:
    r = TYPICAL_RECORD

    def soft(index: int, value: float) -> CalibrationRecord:
        s = list(r.soft_iron)
        s[index] = value
        return dataclasses.replace(r, soft_iron=tuple(s))

    def hard(value: float) -> CalibrationRecord:
        return dataclasses.replace(r, hard_iron_uT=(r.hard_iron_uT[0], value, r.hard_iron_uT[2]))

    def dev(index: int, value: float) -> CalibrationRecord:
        d = list(r.deviation_deg)
        d[index] = value
        return dataclasses.replace(r, deviation_deg=tuple(d))

    nan, inf = float("nan"), float("inf")
    cases = [
        ("identity", "the identity record (nothing stored)", CalibrationRecord.identity(), "ok"),
        ("typical", "a plausible ellipsoid-fit result", r, "ok"),
        ("method_external", "method 255 (written by another tool)", dataclasses.replace(r, method=255), "ok"),
        ("hard_iron_limit", "hard-iron component exactly 600 uT", hard(600.0), "ok"),
        ("hard_iron_negative_limit", "hard-iron component exactly -600 uT", hard(-600.0), "ok"),
        ("hard_iron_over", "hard-iron component just above 600 uT", hard(_f32_step(600.0, 1)), "out_of_range"),
        ("hard_iron_under", "hard-iron component just below -600 uT", hard(_f32_step(-600.0, 1)), "out_of_range"),
        ("hard_iron_900", "hard iron (900, -900, 900) uT: no board has that",
         dataclasses.replace(r, hard_iron_uT=(900.0, -900.0, 900.0)), "out_of_range"),
        ("hard_iron_huge", "hard iron 1e30 uT", hard(1e30), "out_of_range"),
        ("hard_iron_nan", "NaN hard-iron component", hard(nan), "out_of_range"),
        ("hard_iron_inf", "infinite hard-iron component", hard(-inf), "out_of_range"),
        ("soft_diag_low_limit", "soft-iron diagonal exactly 0.2 (binary32)", soft(4, 0.2), "ok"),
        ("soft_diag_low", "soft-iron diagonal just below 0.2", soft(4, _f32_step(0.2, -1)), "out_of_range"),
        ("soft_diag_high_limit", "soft-iron diagonal exactly 5.0", soft(8, 5.0), "ok"),
        ("soft_diag_high", "soft-iron diagonal just above 5.0", soft(8, _f32_step(5.0, 1)), "out_of_range"),
        ("soft_diag_negative", "negative soft-iron diagonal", soft(0, -1.0), "out_of_range"),
        ("soft_offdiag_below_one", "soft-iron off-diagonal just below 1.0", soft(1, _f32_step(1.0, -1)), "ok"),
        ("soft_offdiag_one", "soft-iron off-diagonal exactly 1.0", soft(1, 1.0), "out_of_range"),
        ("soft_offdiag_minus_one", "soft-iron off-diagonal exactly -1.0", soft(5, -1.0), "out_of_range"),
        ("soft_nan", "NaN soft-iron entry", soft(3, nan), "out_of_range"),
        ("soft_condition_10", "soft iron diag(4.5, 0.45, 0.45): 2-norm condition 10, Frobenius 14.3",
         dataclasses.replace(r, soft_iron=(4.5, 0, 0, 0, 0.45, 0, 0, 0, 0.45)), "ok"),
        ("soft_condition_high", "soft iron diag(5, 0.25, 0.25): Frobenius condition 28.3",
         dataclasses.replace(r, soft_iron=(5.0, 0, 0, 0, 0.25, 0, 0, 0, 0.25)), "out_of_range"),
        ("soft_near_singular", "soft iron rows (1, 0.99, 0), (0.99, 1, 0), (0, 0, 1): within the element limits, "
         "nearly singular", dataclasses.replace(r, soft_iron=(1.0, 0.99, 0, 0.99, 1.0, 0, 0, 0, 1.0)), "out_of_range"),
        ("soft_mirror", "soft iron rows (0.5, 0.9, 0), (0.9, 0.5, 0), (0, 0, 1): determinant < 0 (a mirror image)",
         dataclasses.replace(r, soft_iron=(0.5, 0.9, 0, 0.9, 0.5, 0, 0, 0, 1.0)), "out_of_range"),
        ("deviation_limit", "deviation coefficient exactly 45 deg", dev(0, 45.0), "ok"),
        ("deviation_over", "deviation coefficient just above 45 deg", dev(2, _f32_step(45.0, 1)), "out_of_range"),
        ("deviation_under", "deviation coefficient just below -45 deg", dev(4, _f32_step(-45.0, 1)), "out_of_range"),
        ("deviation_inf", "infinite deviation coefficient", dev(1, inf), "out_of_range"),
        ("field_zero", "field exactly 0 uT", dataclasses.replace(r, field_uT=0.0), "ok"),
        ("field_negative_zero", "field -0.0 uT (compares equal to 0)", dataclasses.replace(r, field_uT=-0.0), "ok"),
        ("field_low_limit", "field exactly 15 uT", dataclasses.replace(r, field_uT=15.0), "ok"),
        ("field_limit", "field exactly 95 uT", dataclasses.replace(r, field_uT=95.0), "ok"),
        ("field_negative", "field just below 0 uT", dataclasses.replace(r, field_uT=-1e-30), "out_of_range"),
        ("field_tiny", "field just above 0 uT (neither unknown nor a field)", dataclasses.replace(r, field_uT=1e-30),
         "out_of_range"),
        ("field_under", "field just below 15 uT", dataclasses.replace(r, field_uT=_f32_step(15.0, -1)),
         "out_of_range"),
        ("field_over", "field just above 95 uT", dataclasses.replace(r, field_uT=_f32_step(95.0, 1)),
         "out_of_range"),
        ("field_nan", "NaN field", dataclasses.replace(r, field_uT=nan), "out_of_range"),
        ("dip_limits", "dip exactly 90 deg", dataclasses.replace(r, dip_deg=90.0), "ok"),
        ("dip_negative_limit", "dip exactly -90 deg", dataclasses.replace(r, dip_deg=-90.0), "ok"),
        ("dip_over", "dip just above 90 deg", dataclasses.replace(r, dip_deg=_f32_step(90.0, 1)), "out_of_range"),
        ("dip_under", "dip just below -90 deg", dataclasses.replace(r, dip_deg=_f32_step(-90.0, 1)), "out_of_range"),
        ("dip_nan", "NaN dip", dataclasses.replace(r, dip_deg=nan), "out_of_range"),
        ("quality_zero", "quality exactly 0", dataclasses.replace(r, quality_deg=0.0), "ok"),
        ("quality_negative", "quality just below 0", dataclasses.replace(r, quality_deg=-1e-30), "out_of_range"),
        ("quality_inf", "infinite quality", dataclasses.replace(r, quality_deg=inf), "out_of_range"),
        ("format_version_0", "record format version 0", dataclasses.replace(r, format_version=0), "out_of_range"),
        ("format_version_2", "record format version 2", dataclasses.replace(r, format_version=2), "out_of_range"),
    ]
    items = [(name, description, record.pack(), expect) for name, description, record, expect in cases]
    typical = r.pack()
    items += [
        ("bad_crc", "typical record with its last CRC byte changed", typical[:-1] + bytes((typical[-1] ^ 1,)),
         "bad_crc"),
        ("bad_crc_body", "typical record with a body byte changed", _flip(typical, 20), "bad_crc"),
        ("crc_before_range", "out of range AND bad CRC: the CRC is checked first",
         _flip(hard(nan).pack(), 91), "bad_crc"),
        ("bad_length_91", "one byte short", typical[:91], "bad_length"),
        ("bad_length_93", "one byte too many", typical + b"\x00", "bad_length"),
        ("bad_length_0", "empty", b"", "bad_length"),
    ]
    vectors = []
    for name, description, data, expect in items:
        v = {"name": name, "description": description, "hex": data.hex(), "expect": expect}
        try:
            v["fields"] = to_json(CalibrationRecord.unpack(data, validate=False))
        except RecordError:
            pass
        _check_record_vector(v)
        vectors.append(v)
    return vectors


def _check_record_vector(v: Vector) -> None:
    try:
        CalibrationRecord.unpack(bytes.fromhex(v["hex"]))
        got = "ok"
    except RecordError as exc:
        got = exc.code
    if got != v["expect"]:
        raise SystemExit(f"record {v['name']}: unpack gives {got}, expected {v['expect']}")


def _json_text(key: str, vectors: list[Vector], note: str) -> str:
    return json.dumps({"generated_by": "firmware_protocol/vectors/generate.py", "note": note, key: vectors},
                      indent=1, ensure_ascii=False, allow_nan=False) + "\n"


TXT_HEADER = [
    "# magcal protocol shared test vectors, written by firmware_protocol/vectors/generate.py (do not edit).",
    "# One item per line, fields separated by single spaces, hex lowercase, '-' for empty hex, no blank lines.",
]


def frames_text(vectors: list[Vector]) -> str:
    lines = TXT_HEADER + [
        "# vector <name> / stream <hex> / split <k>* / frame <type> <seq> <payload hex>* / "
        "counts <crc_errors> <framing_errors> <oversize> / end",
        "# Feed the stream whole, byte by byte, and cut at the split offsets: each must give the same frames and "
        "counts.",
    ]
    for v in vectors:
        lines.append(f"# {v['description']}")
        for f in v["frames"]:
            if f["version"] != 1:
                lines.append(f"# delivered frame has version byte {f['version']}")
        if v["counts"]["seq_gaps"]:
            lines.append(f"# host-side seq_gaps {v['counts']['seq_gaps']}")
        lines.append(f"vector {v['name']}")
        lines.append(f"stream {v['stream'] or '-'}")
        lines += [f"split {k}" for k in v["splits"]]
        lines += [f"frame {f['type']} {f['seq']} {f['payload'] or '-'}" for f in v["frames"]]
        c = v["counts"]
        lines.append(f"counts {c['crc_errors']} {c['framing_errors']} {c['oversize']}")
        lines.append("end")
    return "\n".join(lines) + "\n"


def records_text(vectors: list[Vector]) -> str:
    lines = TXT_HEADER + ["# record <name> / hex <bytes> / expect <ok|bad_crc|bad_length|out_of_range> / end",
                          "# Checks in order: length, then CRC-32, then ranges."]
    for v in vectors:
        lines += [f"# {v['description']}", f"record {v['name']}", f"hex {v['hex'] or '-'}",
                  f"expect {v['expect']}", "end"]
    return "\n".join(lines) + "\n"


def build() -> dict[str, str]:
    """The four files as {name: text}."""
    frames, records = frame_vectors(), record_vectors()
    return {
        "frames.json": _json_text("vectors", frames, "counts are FrameDecoder counters after the whole stream"),
        "records.json": _json_text("records", records, "expect is the result of unpacking with validation"),
        "frames.txt": frames_text(frames),
        "records.txt": records_text(records),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="directory to write into (default: beside this file)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in build().items():
        (args.out / name).write_bytes(text.encode("utf-8"))
    print(f"wrote {', '.join(build())} to {args.out}")


if __name__ == "__main__":
    main()
