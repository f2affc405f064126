"""SPEC.md's message table (§4) against the codec: one statement of lengths and request_seq, no contradictions.

The table is the place §4's length rule, §7's request/reply rule and §15's 25-byte SAMPLE all point to, so a
disagreement between any of them and the codec shows up here.
"""

import dataclasses
import re
from pathlib import Path

import pytest

from firmware_protocol import messages as m
from firmware_protocol.errors import BadLengthError, ErrorCode, ProtocolError
from firmware_protocol.framing import Frame
from firmware_protocol.record import CalibrationRecord

SPEC = Path(__file__).resolve().parents[2] / "firmware_protocol" / "SPEC.md"


def message_table():
    """{type: row dict} of the §4 table, keyed by its header cells."""
    text = SPEC.read_text(encoding="utf-8")
    section = text[text.index("## 4. Messages"):text.index("### 0x01 IDENTIFY")]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    header = [cell.strip() for cell in lines[0].strip("|").split("|")]
    rows = {}
    for line in lines[2:]:
        cells = dict(zip(header, (cell.strip() for cell in line.strip("|").split("|"))))
        rows[int(cells["type"], 16)] = cells
    return rows


def shortest_accepted(cls, sample_payload):
    """The shortest payload prefix the codec decodes, found by trying every length."""
    for length in range(len(sample_payload) + 1):
        try:
            cls.unpack(sample_payload[:length])
        except ProtocolError as exc:  # BadLengthError, or for SET_CAL a RecordError of the wrong length
            assert exc.error_code == ErrorCode.BAD_LENGTH, f"{cls.__name__} prefix of {length} bytes: {exc}"
            continue
        return length
    raise AssertionError(f"{cls.__name__} decodes no prefix of its own payload")


EXAMPLES = {
    m.Identify: m.Identify(),
    m.StreamStart: m.StreamStart(50),
    m.StreamStop: m.StreamStop(),
    m.GetCal: m.GetCal(m.CalWhich.STORED),
    m.SetCal: m.SetCal(CalibrationRecord.identity()),
    m.Commit: m.Commit(),
    m.Revert: m.Revert(),
    m.FactoryReset: m.FactoryReset(),
    m.Ack: m.Ack(3, 6),
    m.Identity: m.Identity(1, 1, 0, 0, m.Capability.CAN_STREAM, m.Sensor(7), 100, 100, 20, 0.001, 0.001, 0.15,
                           b"ABCDEFGH", ""),
    m.Sample: m.Sample(1, 2, 0, (1, 2, 3), (4, 5, 6), (7, 8, 9)),
    m.Cal: m.Cal(4, m.CalWhich.ACTIVE, CalibrationRecord.identity()),
    m.Nak: m.Nak(3, 6, m.ErrorCode.BUSY),
    m.Log: m.Log(1, ""),
}


def example(cls):
    return EXAMPLES[cls]


def test_the_table_lists_every_message_of_the_codec():
    assert set(message_table()) == set(m.MESSAGE_TYPES)


@pytest.mark.parametrize("msg_type", sorted(m.MESSAGE_TYPES))
def test_shortest_accepted_payload_matches_the_codec(msg_type):
    cls = m.MESSAGE_TYPES[msg_type]
    row = message_table()[msg_type]
    payload = example(cls).pack()
    shortest = shortest_accepted(cls, payload)
    written = re.match(r"\d+", row["shortest accepted"])
    assert written, row
    assert shortest == int(written.group()), f"{row['name']}: SPEC says {row['shortest accepted']}, codec {shortest}"
    if cls is m.SetCal:
        assert "exactly" in row["shortest accepted"]
        with pytest.raises(ProtocolError) as info:
            cls.unpack(payload + b"\x00")
        assert info.value.error_code == ErrorCode.BAD_LENGTH


@pytest.mark.parametrize("msg_type", sorted(m.MESSAGE_TYPES))
def test_request_seq_column_matches_the_codec(msg_type):
    cls = m.MESSAGE_TYPES[msg_type]
    row = message_table()[msg_type]
    carries = "request_seq" in {f.name for f in dataclasses.fields(cls)}
    expected = "—" if m.is_request(msg_type) else ("yes" if carries else "no")
    assert row["request_seq"] == expected, row["name"]


def test_a_25_byte_sample_is_valid_and_24_is_not():
    """§4 length rule and §15 agree: the reserved u16 at the end of SAMPLE is optional on receive."""
    from firmware_protocol.samples import decode_samples
    payload = example(m.Sample).pack()
    frames = [Frame(1, m.Sample.TYPE, 0, payload[:25]), Frame(1, m.Sample.TYPE, 1, payload[:24])]
    block = decode_samples(frames)
    assert len(block) == 1 and block.rejected == 1 and block.sample(0) == example(m.Sample)
    with pytest.raises(BadLengthError):
        m.decode_message(frames[1])


def test_physical_bounds_agree_in_spec_python_and_c():
    """SPEC.md §9, firmware_protocol/record.py and magcal_record.c state the same numbers."""
    from firmware_protocol import record
    spec = SPEC.read_text(encoding="utf-8")
    assert f"any |hard_iron| component > {record.HARD_IRON_MAX_UT:g} µT" in spec
    assert f"‖S‖_F·‖S⁻¹‖_F, is above {record.SOFT_IRON_CONDITION_MAX:g}" in spec
    low, high = record.FIELD_RANGE_UT
    assert f"nor within [{low:g}, {high:g}]" in spec
    c_source = (SPEC.parent / "c" / "magcal_record.c").read_text()
    defines = dict(re.findall(r"#define (\w+) ([0-9.]+)f?", c_source))
    assert float(defines["HARD_IRON_MAX_UT"]) == record.HARD_IRON_MAX_UT
    assert float(defines["SOFT_CONDITION_MAX"]) == record.SOFT_IRON_CONDITION_MAX
    assert (float(defines["FIELD_MIN_UT"]), float(defines["FIELD_MAX_UT"])) == record.FIELD_RANGE_UT
    assert (float(defines["SOFT_DIAG_MIN"]), float(defines["SOFT_DIAG_MAX"])) == record.SOFT_IRON_DIAGONAL
    assert float(defines["SOFT_OFFDIAG_LIMIT"]) == record.SOFT_IRON_OFF_DIAGONAL_MAX
    assert float(defines["DEVIATION_MAX_DEG"]) == record.DEVIATION_MAX_DEG
