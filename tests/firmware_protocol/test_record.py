import dataclasses
import math
import struct

import pytest

from firmware_protocol.crc import crc32
from firmware_protocol.errors import ErrorCode, ProtocolError
from firmware_protocol.record import METHOD_IDS, RECORD_SIZE, CalibrationRecord, RecordError


def outcome(data):
    try:
        CalibrationRecord.unpack(data)
    except RecordError as exc:
        return exc.code
    return "ok"


def test_record_vectors(record_vectors):
    expects = {v["expect"] for v in record_vectors}
    assert expects == {"ok", "bad_crc", "bad_length", "out_of_range"}
    for vector in record_vectors:
        assert outcome(bytes.fromhex(vector["hex"])) == vector["expect"], vector["name"]


def test_identity_record_layout():
    data = CalibrationRecord.identity().pack()
    assert len(data) == RECORD_SIZE == 92
    assert data[0] == 1 and data[1] == METHOD_IDS["identity"] == 0
    soft = struct.unpack_from("<9f", data, 16)
    assert soft == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    assert data[4:16] == bytes(12) and data[52:88] == bytes(36)
    assert int.from_bytes(data[88:], "little") == crc32(data[:88])
    assert CalibrationRecord.unpack(data) == CalibrationRecord.identity()


def test_field_offsets():
    record = CalibrationRecord(method=2, flags=0, hard_iron_uT=(1.5, 2.5, 3.5),
                               soft_iron=(1.0, 0.5, 0.25, 0.0, 2.0, 0.0, 0.0, 0.0, 4.0),
                               deviation_deg=(1.0, 2.0, 3.0, 4.0, 5.0), field_uT=50.0, dip_deg=-60.0,
                               quality_deg=0.5, timestamp=0x01020304)
    data = record.pack()
    assert struct.unpack_from("<3f", data, 4) == (1.5, 2.5, 3.5)
    assert struct.unpack_from("<2f", data, 16 + 4) == (0.5, 0.25)
    assert struct.unpack_from("<5f", data, 52) == (1.0, 2.0, 3.0, 4.0, 5.0)
    assert struct.unpack_from("<fff", data, 72) == (50.0, -60.0, 0.5)
    assert data[84:88] == b"\x04\x03\x02\x01"
    assert CalibrationRecord.unpack(data) == record


def test_values_are_rounded_to_binary32():
    record = CalibrationRecord(field_uT=48.9)
    back = CalibrationRecord.unpack(record.pack())
    assert back.field_uT != 48.9 and math.isclose(back.field_uT, 48.9, rel_tol=1e-7)


def test_list_inputs_become_tuples():
    record = CalibrationRecord(hard_iron_uT=[1.0, 2.0, 3.0])
    assert record.hard_iron_uT == (1.0, 2.0, 3.0)
    assert record == CalibrationRecord(hard_iron_uT=(1.0, 2.0, 3.0))


@pytest.mark.parametrize("changes, words", [
    (dict(hard_iron_uT=(0.0, 600.5, 0.0)), "hard-iron"),
    (dict(hard_iron_uT=(900.0, -900.0, 900.0)), "hard-iron"),
    (dict(hard_iron_uT=(1e30, 0.0, 0.0)), "hard-iron"),
    (dict(soft_iron=(5.0, 0, 0, 0, 0.25, 0, 0, 0, 0.25)), "condition number"),
    (dict(soft_iron=(0.5, 0.9, 0, 0.9, 0.5, 0, 0, 0, 1)), "mirror image"),
    (dict(soft_iron=(0.1, 0, 0, 0, 1, 0, 0, 0, 1)), "diagonal"),
    (dict(soft_iron=(1, 0, 0, 0, 1, 0, 0, 0, 5.5)), "diagonal"),
    (dict(soft_iron=(1, 0, 0, 0, 1, -1.0, 0, 0, 1)), "off-diagonal"),
    (dict(deviation_deg=(0, 0, 0, 46.0, 0)), "deviation"),
    (dict(field_uT=-1.0), "field strength"),
    (dict(field_uT=95.5), "field strength"),
    (dict(field_uT=14.9), "field strength"),
    (dict(field_uT=1e-3), "field strength"),
    (dict(dip_deg=-91.0), "dip"),
    (dict(quality_deg=-0.1), "quality"),
    (dict(format_version=2), "format version 2"),
    (dict(dip_deg=float("nan")), "not a finite number"),
    (dict(soft_iron=(1, 0, 0, 0, float("inf"), 0, 0, 0, 1)), "not a finite number"),
])
def test_every_rejection_range(changes, words):
    record = dataclasses.replace(CalibrationRecord.identity(), **changes)
    with pytest.raises(RecordError, match=words) as info:
        record.validate()
    assert info.value.code == "out_of_range" and info.value.error_code == ErrorCode.OUT_OF_RANGE
    with pytest.raises(RecordError):
        CalibrationRecord.unpack(record.pack())
    assert CalibrationRecord.unpack(record.pack(), validate=False) is not None


def test_bad_length_and_crc_codes():
    data = CalibrationRecord.identity().pack()
    for length in (0, 1, 91, 93, 100):
        with pytest.raises(RecordError, match=f"is {length} bytes") as info:
            CalibrationRecord.unpack((data * 2)[:length])
        assert info.value.code == "bad_length" and info.value.error_code == ErrorCode.BAD_LENGTH
    for index in range(92):
        corrupt = bytearray(data)
        corrupt[index] ^= 0x80
        with pytest.raises(RecordError) as info:
            CalibrationRecord.unpack(bytes(corrupt))
        assert info.value.code == "bad_crc" and info.value.error_code == ErrorCode.BAD_CRC
    assert issubclass(RecordError, ProtocolError)


def test_pack_refuses_values_that_do_not_fit():
    with pytest.raises(RecordError, match="3 hard-iron"):
        CalibrationRecord(hard_iron_uT=(1.0, 2.0)).pack()
    with pytest.raises(RecordError, match="wire type"):
        CalibrationRecord(timestamp=-1).pack()
    with pytest.raises(RecordError, match="wire type"):
        CalibrationRecord(method=256).pack()


def test_physical_bounds_are_ardupilots():
    """ArduPilot libraries/AP_Compass: COMPASS_OFFS_MAX 1800 mGauss per axis, CompassCalibrator.cpp field radius
    150..950 mGauss, diagonals 0.2..5, off-diagonals below 1 (1 mGauss = 0.1 µT)."""
    from firmware_protocol import record as r
    assert r.HARD_IRON_MAX_UT == 600.0  # above ArduPilot's 1800 mGauss: phones read real 550 µT offsets
    assert r.FIELD_RANGE_UT == (150 * 0.1, 950 * 0.1)
    assert r.SOFT_IRON_DIAGONAL == (0.2, 5.0) and r.SOFT_IRON_OFF_DIAGONAL_MAX == 1.0


def test_soft_iron_condition_matches_numpy():
    import numpy as np

    from firmware_protocol.record import soft_iron_acceptable, soft_iron_condition
    rng = np.random.default_rng(4)
    for _ in range(200):
        matrix = np.eye(3) + rng.normal(scale=0.4, size=(3, 3))
        cond = soft_iron_condition(matrix.ravel())
        assert math.isclose(cond, np.linalg.cond(matrix, "fro"), rel_tol=1e-9)
        assert cond >= np.linalg.cond(matrix) * (1 - 1e-12)  # never below the 2-norm condition number
        assert soft_iron_acceptable(matrix.ravel()) == (np.linalg.det(matrix) > 0 and cond <= 15.0)
    # every matrix with 2-norm condition number 10 passes, whatever its middle singular value
    for middle in (0.45, 1.0, 4.5):
        assert soft_iron_acceptable(np.diag([4.5, middle, 0.45]).ravel())


def test_field_zero_means_unknown():
    assert CalibrationRecord(field_uT=0.0).validate() and CalibrationRecord(field_uT=-0.0).validate()
    assert CalibrationRecord(field_uT=15.0).validate() and CalibrationRecord(field_uT=95.0).validate()
