import importlib.util
import math
import struct
from pathlib import Path
from binascii import crc_hqx

from cobs import cobs as cobs_package

import firmware_protocol
from firmware_protocol.framing import Frame
from firmware_protocol.messages import MESSAGE_TYPES, decode_message

VECTORS_DIR = Path(firmware_protocol.__file__).parent / "vectors"

FILES = ("frames.json", "records.json", "frames.txt", "records.txt")


def load_generator():
    spec = importlib.util.spec_from_file_location("vectors_generate", VECTORS_DIR / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_vectors_equal_a_fresh_run(tmp_path):
    load_generator().main(["--out", str(tmp_path)])
    for name in FILES:
        fresh, committed = (tmp_path / name).read_bytes(), (VECTORS_DIR / name).read_bytes()
        assert fresh == committed, f"{name} is stale: rerun generate.py"


def test_every_message_type_has_a_golden_vector(frame_vectors):
    covered = {v["frames"][0]["type"] for v in frame_vectors if "message" in v}
    assert covered == set(MESSAGE_TYPES)


def plain(value):
    """Decoded message fields in the JSON spelling (see generate.to_json)."""
    generator = load_generator()
    return generator.to_json(value)


def test_golden_frames_decode_to_their_messages(frame_vectors):
    for vector in frame_vectors:
        if "message" not in vector:
            continue
        f = vector["frames"][0]
        msg = decode_message(Frame(f["version"], f["type"], f["seq"], bytes.fromhex(f["payload"])))
        assert type(msg).__name__ == vector["message"]["class"]
        assert plain(msg) == vector["message"]["fields"], vector["name"]
        assert msg.pack() == bytes.fromhex(f["payload"])


def test_golden_identify_and_sample_bytes_built_independently(frame_vectors):
    by_name = {v["name"]: v for v in frame_vectors}

    def wire(body):
        return cobs_package.encode(body + struct.pack("<H", crc_hqx(body, 0xFFFF))) + b"\x00"

    assert bytes.fromhex(by_name["identify"]["stream"]) == wire(bytes([1, 0x01, 0, 1, 1]))
    sample = struct.pack("<IHB9hH", 123456789, 4660, 0, 12, -34, -16384, 3, -2, 1, 120, -45, 310, 0)
    assert bytes.fromhex(by_name["sample"]["stream"]) == wire(bytes([1, 0x82, 3]) + sample)
    assert len(sample) == 27 and len(wire(bytes([1, 0x82, 3]) + sample)) == 34


def test_text_files_carry_the_same_vectors(frame_vectors, record_vectors):
    parsed, current = [], None
    for line in (VECTORS_DIR / "frames.txt").read_text(encoding="ascii").splitlines():
        if line.startswith("#"):
            continue
        key, *rest = line.split(" ")
        if key == "vector":
            current = {"name": rest[0], "splits": [], "frames": []}
        elif key == "stream":
            current["stream"] = "" if rest[0] == "-" else rest[0]
        elif key == "split":
            current["splits"].append(int(rest[0]))
        elif key == "frame":
            current["frames"].append((int(rest[0]), int(rest[1]), "" if rest[2] == "-" else rest[2]))
        elif key == "counts":
            current["counts"] = tuple(map(int, rest))
        elif key == "end":
            parsed.append(current)
        else:
            raise AssertionError(f"unknown line {line!r}")
    assert [p["name"] for p in parsed] == [v["name"] for v in frame_vectors]
    for p, v in zip(parsed, frame_vectors):
        assert p["stream"] == v["stream"] and p["splits"] == v["splits"]
        assert p["frames"] == [(f["type"], f["seq"], f["payload"]) for f in v["frames"]]
        c = v["counts"]
        assert p["counts"] == (c["crc_errors"], c["framing_errors"], c["oversize"])
    records = (VECTORS_DIR / "records.txt").read_text(encoding="ascii").splitlines()
    names = [line.split(" ")[1] for line in records if line.startswith("record ")]
    assert names == [r["name"] for r in record_vectors]


def test_record_vector_fields_are_strict_json(record_vectors):
    nan = [r for r in record_vectors if r["name"] == "hard_iron_nan"][0]
    assert nan["fields"]["hard_iron_uT"][1] == "nan"
    assert math.isclose(nan["fields"]["hard_iron_uT"][0], 12.5)


def test_spec_worked_examples_match_the_vectors(frame_vectors):
    spec = (VECTORS_DIR.parent / "SPEC.md").read_text(encoding="utf-8")
    by_name = {v["name"]: v for v in frame_vectors}
    for name in ("identify", "sample", "ack"):
        spaced = " ".join(bytes.fromhex(by_name[name]["stream"]).hex(" ").split())
        assert spaced in spec, f"SPEC.md worked example for {name} is stale"
    assert " ".join(bytes.fromhex(by_name["stream_stop"]["stream"]).hex(" ").split()) in spec
