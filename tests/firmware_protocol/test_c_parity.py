"""C <-> Python parity beyond the fixed vectors: seeded random streams and records, judged by the Python codec,
must decode to the same frames, counters and record verdicts in the C reference library.

The fixed vectors (firmware_protocol/vectors) pin each rule once; random inputs find the cases nobody wrote down
(a delimiter inside a corrupted COBS group, a CRC that fails only with a particular payload length, a record
whose one out-of-range float sits in an odd slot). The expectations come from the Python side (its whole-stream
reference decoder and CalibrationRecord.unpack), written in the vector files' text format, and the C test binary
runs them exactly as it runs the committed vectors.
"""

import random
import struct
from binascii import crc32

import pytest

from firmware_protocol.framing import MAX_PAYLOAD, encode_frame
from firmware_protocol.record import RECORD_SIZE, CalibrationRecord, RecordError
from firmware_protocol.vectors import generate
from tests.firmware_protocol.test_c_library import CC, CLOSING, MAKE, make, run_tests
SEED, STREAMS, RECORDS = 20261221, 300, 300


def random_stream(rng: random.Random) -> bytes:
    """A few frames of random type, seq and payload, some of them damaged the ways a serial link damages them."""
    stream = b""
    for _ in range(rng.randint(1, 5)):
        payload = rng.randbytes(rng.choice([0, 1, 2, rng.randint(0, MAX_PAYLOAD)]))
        wire = bytearray(encode_frame(rng.randint(0, 255), rng.randint(0, 255), payload))
        damage = rng.random()
        if damage < 0.15 and len(wire) > 2:  # one flipped bit somewhere before the delimiter
            i = rng.randrange(len(wire) - 1)
            wire[i] ^= 1 << rng.randrange(8)
        elif damage < 0.25:  # the frame cut short, its rest lost
            wire = wire[:rng.randrange(1, len(wire))]
        elif damage < 0.30:  # line noise, delimiters included
            wire = bytearray(rng.randbytes(rng.randint(1, 300))) + wire
        stream += bytes(wire)
    return stream


def random_record(rng: random.Random) -> bytes:
    """A record's bytes: plausible values, sometimes one wild float, sometimes a bad CRC or a wrong length."""
    values = [rng.uniform(-80, 80) for _ in range(3)] + [rng.gauss(1 if i in (0, 4, 8) else 0, 0.05)
                                                        for i in range(9)]
    values += [rng.uniform(-5, 5) for _ in range(5)] + [rng.uniform(20, 70), rng.uniform(-90, 90), rng.uniform(0, 5)]
    if rng.random() < 0.3:
        values[rng.randrange(len(values))] = rng.choice([1e9, -1e9, float("nan"), float("inf"), 700.0, 91.0])
    record = CalibrationRecord(method=rng.choice([0, 1, 4, 5, 255, rng.randint(0, 255)]),
                               hard_iron_uT=values[0:3], soft_iron=values[3:12], deviation_deg=values[12:17],
                               field_uT=values[17], dip_deg=values[18], quality_deg=values[19],
                               timestamp=rng.randint(0, 2**32 - 1), flags=rng.choice([0, 0, rng.randint(0, 255)]),
                               format_version=rng.choice([1, 1, 1, 2]))
    data = bytearray(record.pack())
    roll = rng.random()
    if roll < 0.1:
        data[rng.randrange(88)] ^= 1 << rng.randrange(8)  # the CRC no longer matches
    elif roll < 0.15:
        data = data[:rng.randrange(RECORD_SIZE)] if rng.random() < 0.5 else data + rng.randbytes(rng.randint(1, 4))
    elif roll < 0.2:  # a float the packer would not write, with a CRC that matches it
        i = 4 + 4 * rng.randrange(20)
        data[i:i + 4] = struct.pack("<f", rng.choice([float("nan"), 3e38, -3e38]))
        data[88:92] = crc32(bytes(data[:88])).to_bytes(4, "little")
    return bytes(data)


def expected_record(data: bytes) -> str:
    try:
        CalibrationRecord.unpack(data)
    except RecordError as exc:
        return exc.code
    return "ok"


def parity_vectors(seed: int):
    rng = random.Random(seed)
    frames = []
    for n in range(STREAMS):
        stream = random_stream(rng)
        want, counted = generate._reference_decode(stream)
        cuts = sorted(rng.sample(range(1, len(stream)), min(3, len(stream) - 1))) if len(stream) > 1 else []
        frames.append(generate.vector(f"random_{n}", f"random stream {n} (seed {seed})", stream, want, counted,
                                      cuts))
    records = []
    for n in range(RECORDS):
        data = random_record(rng)
        records.append({"name": f"random_{n}", "description": f"random record {n} (seed {seed})", "hex": data.hex(),
                        "expect": expected_record(data)})
    return frames, records


def test_parity_inputs_cover_every_outcome():
    """The random inputs must exercise each verdict, or the parity run below proves little."""
    frames, records = parity_vectors(SEED)
    outcomes = {r["expect"] for r in records}
    assert outcomes == {"ok", "bad_crc", "bad_length", "out_of_range"}
    assert sum(v["counts"]["crc_errors"] for v in frames) > 10
    assert sum(v["counts"]["framing_errors"] for v in frames) > 10
    assert sum(len(v["frames"]) for v in frames) > 300


@pytest.mark.slow
@pytest.mark.skipif(CC is None or MAKE is None, reason="no C compiler or make: the C library cannot be built")
def test_c_library_agrees_with_python_on_random_streams_and_records(tmp_path):
    build = tmp_path / "build"
    result = make(build, "lib", "test_bin")
    if result.returncode != 0:
        pytest.fail(f"C build failed:\n{result.stdout}\n{result.stderr}")
    frames, records = parity_vectors(SEED)
    (tmp_path / "frames.txt").write_text(generate.frames_text(frames))
    (tmp_path / "records.txt").write_text(generate.records_text(records))
    run = run_tests(build / "test_magcal", tmp_path / "frames.txt", tmp_path / "records.txt")
    closing = CLOSING.findall(run.stdout)
    assert closing, f"no closing line:\n{run.stdout[-2000:]}"
    passed, failed = map(int, closing[-1])
    failures = [line for line in run.stdout.splitlines() if "FAIL" in line][:10]
    assert failed == 0 and run.returncode == 0, "\n".join(failures) or run.stdout[-2000:]
    assert passed >= STREAMS  # one case per frame vector; the records are one case of many checks
