"""Calibration: correction and heading maths, validation, the JSON file and its versions, the record fields."""

import json
import math

import numpy as np
import pytest

from magcal.calibration import Calibration, CalibrationError
from magcal.errors import InputDataError, UsageError

SOFT = np.array([[1.05, 0.02, 0.01], [0.0, 0.97, -0.03], [0.01, -0.03, 1.01]])


def make(**overrides):
    values = dict(hard_iron=[12.5, -3.25, 40.0], soft_iron=SOFT, deviation=[0.5, 1.0, -0.25, 0.1, 0.0],
                  heading_mode="tilt", field_uT=44.0, dip_deg=69.0, method="ellipsoid",
                  quality={"fit_rms_deg": 0.4, "est_heading_rms_deg": 0.9}, device={"name": "sim", "uid": "42"},
                  created="2025-01-02T03:04:05Z")
    values.update(overrides)
    return Calibration(**values)


def level_field(heading_deg, h=16.0, z=40.0):
    """Body-frame field of a level board at a heading (FRD: mx = H cos psi, my = -H sin psi)."""
    psi = np.radians(heading_deg)
    return np.column_stack([h * np.cos(psi), -h * np.sin(psi), np.full_like(psi, z)])


def test_correct_is_soft_iron_times_raw_minus_hard_iron():
    cal = make()
    raw = np.array([[20.0, 5.0, 30.0], [-7.0, 11.0, 52.0]])
    expected = np.array([SOFT @ (r - cal.hard_iron) for r in raw])
    np.testing.assert_allclose(cal.correct(raw), expected, rtol=1e-12)
    np.testing.assert_allclose(cal.correct(raw[0]), expected[0], rtol=1e-12)


def test_correct_keeps_rows_without_a_reading_nan():
    out = Calibration.identity().correct(np.array([[1.0, 2.0, 3.0], [np.nan] * 3]))
    assert np.isnan(out[1]).all() and np.allclose(out[0], [1, 2, 3])


def test_level_heading_follows_the_frd_convention():
    cal = Calibration.identity(heading_mode="2d")
    headings = np.array([0.0, 45.0, 90.0, 180.0, 270.0, 359.0])
    np.testing.assert_allclose(cal.heading(level_field(headings)), headings, atol=1e-9)


def test_tilt_compensated_heading_recovers_heading_of_a_tilted_board():
    # Nav field (north, down) rotated into a body with known ZYX angles; the heading must come back.
    from scipy.spatial.transform import Rotation

    cal = Calibration.identity(heading_mode="tilt")
    field_ned = np.array([16.0, 0.0, 41.0])
    for yaw, pitch, roll in [(30, 20, -15), (200, -35, 40), (300, 5, 170)]:
        body_to_ned = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True)
        m = body_to_ned.inv().apply(field_ned)
        h = cal.heading(m[None, :], math.radians(roll), math.radians(pitch))
        assert h[0] == pytest.approx(yaw, abs=1e-9)


def test_tilt_mode_needs_roll_and_pitch():
    with pytest.raises(CalibrationError, match="roll and pitch"):
        Calibration.identity(heading_mode="tilt").heading(level_field(np.array([10.0])))


def test_deviation_curve_is_subtracted():
    a, b, c, d, e = 1.0, 2.0, -1.5, 0.5, 0.25
    cal = Calibration.identity(heading_mode="2d")
    cal.deviation = np.array([a, b, c, d, e])
    h = np.array([10.0, 100.0, 250.0])
    r = np.radians(h)
    expected = h - (a + b * np.sin(r) + c * np.cos(r) + d * np.sin(2 * r) + e * np.cos(2 * r))
    np.testing.assert_allclose(cal.heading(level_field(h)), expected % 360, atol=1e-9)


def test_heading_wraps_into_0_360():
    cal = Calibration.identity(heading_mode="2d")
    cal.deviation = np.array([2.0, 0, 0, 0, 0])
    out = cal.heading(level_field(np.array([1.0])))
    assert out[0] == pytest.approx(359.0)


@pytest.mark.parametrize("field, value, message", [
    ("hard_iron", [1.0, 2.0], "shape"),
    ("hard_iron", [1.0, np.nan, 2.0], "finite"),
    ("soft_iron", np.zeros((3, 3)), "not invertible"),
    ("soft_iron", np.diag([1.0, 1.0, -1.0]), "mirror"),
    ("deviation", [0.0] * 4, "shape"),
    ("heading_mode", "3d", "heading_mode"),
    ("field_uT", -5.0, "field_uT"),
    ("dip_deg", 95.0, "dip_deg"),
    ("quality", {"fit_rms_deg": "good"}, "number"),
    ("method", "", "method"),
])
def test_construction_refuses_bad_numbers(field, value, message):
    with pytest.raises(CalibrationError, match=message):
        make(**{field: value})


def test_calibration_error_is_bad_input_data_with_the_usage_code():
    assert issubclass(CalibrationError, InputDataError) and issubclass(CalibrationError, ValueError)
    assert not issubclass(CalibrationError, UsageError) and CalibrationError.exit_code == 2


def test_identity_changes_nothing():
    cal = Calibration.identity(44.0, 69.0)
    raw = np.array([[3.0, -4.0, 40.0]])
    np.testing.assert_array_equal(cal.correct(raw), raw)
    assert (cal.method, cal.field_uT, cal.dip_deg) == ("identity", 44.0, 69.0)


def test_equality_is_the_same_numbers_and_the_same_metadata():
    assert make() == make() and not (make() != make())
    assert make(dip_deg=math.nan, quality={"n_mag": math.nan}) == make(dip_deg=math.nan, quality={"n_mag": math.nan})
    soft = SOFT.copy()
    soft[2, 2] = np.nextafter(soft[2, 2], 2.0)  # one unit in the last place
    for different in (make(soft_iron=soft), make(hard_iron=[12.5, -3.25, 40.5]), make(deviation=[0, 1, 0, 0, 0]),
                      make(heading_mode="2d"), make(field_uT=math.nan), make(dip_deg=68.0), make(method="joint"),
                      make(quality={"fit_rms_deg": 0.4}), make(device=None), make(created="2025-01-02T03:04:06Z"),
                      make(tool_version="0.0.1")):
        assert make() != different and different != make()
    assert make() != "a calibration" and make() in [Calibration.identity(), make()]
    with pytest.raises(TypeError):
        hash(make())  # mutable: no hash that would change under a dict's feet


# ---------------------------------------------------------------------------------------------------------------
# The file


def test_save_load_round_trip(tmp_path):
    cal = make(dip_deg=math.nan)
    path = tmp_path / "cal.json"
    cal.save(path)
    back = Calibration.load(path)
    np.testing.assert_array_equal(back.soft_iron, cal.soft_iron)
    np.testing.assert_array_equal(back.hard_iron, cal.hard_iron)
    np.testing.assert_array_equal(back.deviation, cal.deviation)
    assert math.isnan(back.dip_deg)
    assert back.to_dict() == json.loads(path.read_text())
    assert (back.method, back.heading_mode, back.quality, back.device, back.created) == (
        cal.method, cal.heading_mode, cal.quality, cal.device, cal.created)
    assert back == cal


def test_saved_file_is_readable_json_with_units_in_the_keys(tmp_path):
    path = tmp_path / "cal.json"
    make().save(path)
    text = path.read_text()
    data = json.loads(text)
    assert data["format_version"] == 1
    assert data["hard_iron_uT"] == [12.5, -3.25, 40.0]
    assert '"soft_iron": [\n    [1.05, 0.02, 0.01],' in text
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_version_1_file_written_by_hand_is_read(tmp_path):
    # A frozen v1 file: future versions must keep reading exactly this.
    v1 = {
        "format_version": 1, "method": "linear", "heading_mode": "2d",
        "hard_iron_uT": [1, 2, 0], "soft_iron": [[1.1, 0, 0], [0, 0.9, 0], [0, 0, 1]],
        "deviation_deg": [0, 0.5, 0, 0, 0], "field_uT": None, "dip_deg": None,
        "quality": {"fit_rms_deg": 0.7}, "device": None, "created": "2024-05-06T07:08:09Z", "tool_version": "0.0.9",
    }
    path = tmp_path / "old.json"
    path.write_text(json.dumps(v1))
    cal = Calibration.load(path)
    assert cal.method == "linear" and cal.heading_mode == "2d" and cal.tool_version == "0.0.9"
    assert math.isnan(cal.field_uT)
    np.testing.assert_array_equal(cal.soft_iron, np.diag([1.1, 0.9, 1.0]))


def test_newer_version_is_refused_naming_both_versions(tmp_path):
    path = tmp_path / "CAL.json"
    data = make().to_dict()
    data["format_version"] = 3
    path.write_text(json.dumps(data))
    with pytest.raises(InputDataError) as info:
        Calibration.load(path)
    assert str(info.value) == f"{path} has format version 3; this magcal reads up to 1 — upgrade magcal."


@pytest.mark.parametrize("text, message", [
    ('{"format_version": 1, "method": "lin', "broken or truncated at line 1"),
    ("hello", "broken or truncated"),
    ("[1, 2]", "not an object"),
    ('{"method": "linear"}', "no format_version"),
    ('{"format_version": "1"}', "invalid format version"),
])
def test_broken_files_are_refused_naming_the_file(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(InputDataError, match=message) as info:
        Calibration.load(path)
    assert str(info.value).startswith(str(path))


@pytest.mark.parametrize("key", ["hard_iron_uT", "soft_iron", "heading_mode", "created"])
def test_missing_field_is_refused(tmp_path, key):
    data = make().to_dict()
    del data[key]
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputDataError, match=f"{path} is missing the field '{key}'"):
        Calibration.load(path)


@pytest.mark.parametrize("key, value, message", [
    ("soft_iron", [[1, 0], [0, 1]], "shape"),
    ("soft_iron", [[1, 0, 0], [0, 1, 0], [0, 0, True]], "shape"),
    ("hard_iron_uT", [1, "2", 3], "shape"),
    ("field_uT", "44", "number or null"),
    ("soft_iron", [[1, 0, 0], [0, 1, 0], [0, 0, 0]], "not invertible"),
])
def test_bad_values_in_the_file_are_refused(tmp_path, key, value, message):
    data = make().to_dict()
    data[key] = value
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputDataError, match=message) as info:
        Calibration.load(path)
    assert str(info.value).startswith(str(path))


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(InputDataError, match="does not exist"):
        Calibration.load(tmp_path / "nope.json")


# ---------------------------------------------------------------------------------------------------------------
# The firmware record


def test_record_fields_round_trip_through_the_92_byte_record():
    from firmware_protocol.record import CalibrationRecord

    cal = make()
    record = CalibrationRecord(**cal.to_record_fields())
    back = CalibrationRecord.unpack(record.pack())
    again = Calibration.from_record_fields(vars(back))
    np.testing.assert_allclose(again.hard_iron, cal.hard_iron, rtol=1e-6)
    np.testing.assert_allclose(again.soft_iron, cal.soft_iron, rtol=1e-6)
    np.testing.assert_allclose(again.deviation, cal.deviation, rtol=1e-6, atol=1e-7)
    assert again.field_uT == pytest.approx(44.0) and again.dip_deg == pytest.approx(69.0)
    assert again.method == "ellipsoid" and again.heading_mode == "tilt"
    assert again.quality == {"est_heading_rms_deg": pytest.approx(0.9)}
    assert again.created == "2025-01-02T03:04:05Z"
    assert record.timestamp == 1735787045


def test_record_fields_map_unknowns():
    fields = Calibration.identity().to_record_fields()
    assert fields["method"] == 0 and fields["field_uT"] == 0.0 and fields["quality_deg"] == 0.0
    assert make(method="my-own").to_record_fields()["method"] == 255
    planar = Calibration.from_record_fields({**make().to_record_fields(), "method": 2})
    assert planar.heading_mode == "2d"


def test_record_fields_refuse_unknown_method_and_missing_keys():
    fields = make().to_record_fields()
    with pytest.raises(CalibrationError, match="unknown method id 99"):
        Calibration.from_record_fields({**fields, "method": 99})
    del fields["soft_iron"]
    with pytest.raises(CalibrationError, match="soft_iron"):
        Calibration.from_record_fields(fields)
