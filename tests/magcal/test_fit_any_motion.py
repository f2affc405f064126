"""Fits on the motion people really record: no still period, 3-D hand motion, partial turns, boards already
calibrated (synthetic truth from tests/magcal/motion3d.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from motion3d import tumble  # noqa: E402

from magcal.calibration import Calibration  # noqa: E402
from magcal.cli import cli as main  # noqa: E402
from magcal.errors import CalibrationRefused, UsageError  # noqa: E402
from magcal.fit import DATA_FITS, evidence, fit, prepare  # noqa: E402
from magcal.fit.gyro_bias import estimate_gyro_bias, parse_gyro_bias  # noqa: E402
from magcal.recording import write_recording  # noqa: E402


# A tumble long and brisk enough to show the field from nearly every direction: what a 3-D fit needs
# (magcal.fit.coverage: MotionCal's gate, at most 15 of 100 regions empty).
COVERING = dict(seconds=60.0, turn_rad_s=2.0)


@pytest.mark.parametrize("kwargs, tolerance", [
    (dict(seed=1), 0.001),
    (dict(seed=3, gyro_bias=(-0.03, 0.0, 0.05)), 0.001),
    (dict(seed=2, level=True), 0.006),  # a level turn: the horizontal-ellipse calibration leaves more error
])
def test_gyro_bias_without_a_still_comes_from_the_fields(kwargs, tolerance):
    rec = tumble(**kwargs)
    found = estimate_gyro_bias(rec)
    assert found.source == "consistency"
    assert np.abs(found.bias - rec.metadata["true_gyro_bias"]).max() < tolerance


def test_a_still_period_is_used_when_there_is_one():
    found = estimate_gyro_bias(tumble(seed=4, still_s=6.0))
    assert found.source == "still"
    assert np.abs(found.bias - [0.01, -0.02, 0.015]).max() < 0.005


def test_gyro_bias_option():
    assert parse_gyro_bias("auto") is None
    assert parse_gyro_bias(None) is None
    assert np.array_equal(parse_gyro_bias("zero"), np.zeros(3))
    assert np.allclose(parse_gyro_bias("0.1,-0.2,0.3"), [0.1, -0.2, 0.3])
    for bad in ("1,2", "a,b,c", "nan,0,0"):
        with pytest.raises(UsageError, match="--gyro-bias"):
            parse_gyro_bias(bad)


def test_fit_command_takes_the_gyro_bias(tmp_path):
    path = tmp_path / "rec.csv"
    write_recording(path, tumble(seed=1, **COVERING))
    for option, source in (("zero", "zero"), ("0.01,-0.02,0.015", "given"), ("auto", "consistency")):
        run = CliRunner().invoke(main, ["fit", str(path), "--gyro-bias", option, "--json"])
        assert run.exit_code == 0, run.output
        assert json.loads(run.output)["gyro_bias"]["gyro_bias_source"] == source


def test_3d_motion_is_fitted_in_3d():
    rec = tumble(seed=5, **COVERING)
    result = fit(rec)
    assert result.method in ("ellipsoid", "joint")
    assert np.abs(result.calibration.hard_iron - rec.metadata["true_hard_iron"]).max() < 0.5
    assert abs(result.calibration.field_uT - 48.0) < 1.0
    assert result.quality["sphere_coverage"] > 0.5
    assert result.quality["direction_regions_empty"] <= 0.15
    # 3-D motion: the estimated heading error comes from the evidence, not from yaw against heading
    assert result.quality["est_heading_rms_deg"] < 3.0


def test_a_partial_level_turn_is_refused_naming_the_motion_that_is_missing():
    rec = tumble(seed=6, level=True, seconds=15.0, turns=0.4)  # about 145 degrees of a level turn
    with pytest.raises(CalibrationRefused) as refused:
        fit(rec)
    message = str(refused.value)
    assert "full circle" in message and "tip the board" in message


def test_an_already_calibrated_board_keeps_its_calibration(tmp_path):
    rec = tumble(seed=7, hard_iron=(0.0, 0.0, 0.0), **COVERING)
    result = fit(rec)
    assert result.method == "identity" and result.quality["kept_current"] == 1.0
    assert np.array_equal(result.calibration.hard_iron, np.zeros(3))
    assert np.isnan(result.calibration.field_uT)  # the current calibration, unchanged
    assert abs(result.quality["measured_field_uT"] - 48.0) < 1.0
    path = tmp_path / "rec.csv"
    write_recording(path, rec)
    run = CliRunner().invoke(main, ["fit", str(path), "-o", str(tmp_path / "cal.json")])
    assert run.exit_code == 0, run.output
    assert "kept the current calibration (identity)" in run.output
    assert Calibration.load(tmp_path / "cal.json").method == "identity"
    forced = CliRunner().invoke(main, ["fit", str(path), "--force", "--json"])
    assert forced.exit_code == 0 and json.loads(forced.output)["method"] != "identity"


def test_the_current_calibration_is_kept_when_no_candidate_beats_it(tmp_path):
    hard = (25.0, -10.0, 15.0)
    rec = tumble(seed=8, hard_iron=hard, **COVERING)
    truth = Calibration(hard_iron=np.array(hard), soft_iron=np.eye(3), deviation=np.zeros(5), heading_mode="tilt",
                        field_uT=48.0, dip_deg=60.0, method="ellipsoid")
    result = fit(rec, current=truth)
    assert result.method == "current"
    assert np.array_equal(result.calibration.hard_iron, hard)
    truth.save(tmp_path / "current.json")
    write_recording(tmp_path / "rec.csv", rec)
    run = CliRunner().invoke(main, ["fit", str(tmp_path / "rec.csv"), "--current", str(tmp_path / "current.json"),
                                    "--json"])
    assert run.exit_code == 0 and json.loads(run.output)["kept_current"] is True
    # a wrong current calibration is replaced
    wrong = Calibration.from_dict(truth.to_dict())
    wrong.hard_iron = np.array([5.0, 5.0, 5.0])
    assert fit(rec, current=wrong).method == "ellipsoid"


def test_evidence_grows_with_the_calibration_error():
    rec = tumble(seed=9, hard_iron=(10.0, 5.0, -5.0))
    data = prepare(rec)
    right = Calibration(hard_iron=np.array([10.0, 5.0, -5.0]), soft_iron=np.eye(3), deviation=np.zeros(5),
                        heading_mode="tilt", field_uT=48.0, dip_deg=60.0, method="ellipsoid")
    figures = []
    for error in (0.0, 3.0, 10.0):
        cal = Calibration.from_dict(right.to_dict())
        cal.hard_iron = cal.hard_iron + [error, 0.0, 0.0]
        figures.append(evidence.score(cal, data))
    assert figures[0].heading_rms_deg < figures[1].heading_rms_deg < figures[2].heading_rms_deg
    assert figures[0].field_spread < figures[2].field_spread
    assert figures[0].direction_rms_deg < 1.0  # noise and bias alone


def test_a_level_turn_takes_its_vertical_hard_iron_from_the_earth_field():
    from magcal.earth_field import EarthField

    rec = tumble(seed=10, level=True, hard_iron=(20.0, -15.0, 30.0), field_uT=48.0, dip_deg=60.0)
    result = fit(rec, method="joint", earth_field=EarthField(48.0, 60.0))
    assert abs(result.calibration.hard_iron[2] - 30.0) < 3.0
    assert abs(result.calibration.field_uT - 48.0) < 4.8
    assert result.calibration.dip_deg == 60.0


def test_earth_field_options(tmp_path):
    from magcal.earth_field import from_location, parse_earth_field

    assert parse_earth_field("50,53").strength_uT == 50.0
    for bad in ("50", "5,53", "50,95", "x,y"):
        with pytest.raises(UsageError):
            parse_earth_field(bad)
    grenoble = from_location("45.19,5.72")  # WMM: about 47.5 µT, dip 61°, declination 3° east
    assert 46.0 < grenoble.strength_uT < 49.0 and 60.0 < grenoble.dip_deg < 62.5
    assert 2.0 < grenoble.declination_deg < 4.5
    path = tmp_path / "rec.csv"
    write_recording(path, tumble(seed=11, level=True, seconds=20.0))
    both = CliRunner().invoke(main, ["fit", str(path), "--earth-field", "50,60", "--location", "45,5"])
    assert both.exit_code == 2 and "not both" in both.output
    located = CliRunner().invoke(main, ["fit", str(path), "--location", "45.19,5.72"])
    assert located.exit_code == 0, located.output
    assert "declination" in located.output


def test_a_partial_tumble_refuses_the_ellipsoid_and_holds_the_joint_fit_s_soft_iron():
    """25 s of slow tumbling shows the field from only about two thirds of MotionCal's 100 regions: the
    magnetometer-only ellipsoid is refused with the gaps and the threshold, and the joint fit falls back to what
    the gyro's rotations determine, the hard iron, with the soft iron held at identity (MotionCal's gate)."""
    rec = tumble(seed=5, seconds=25.0, turn_rad_s=0.8)
    data = prepare(rec)
    with pytest.raises(CalibrationRefused, match=r"direction regions empty \(at most 15 allowed"):
        DATA_FITS["ellipsoid"](data)
    joint = DATA_FITS["joint"](data)
    assert joint.quality["direction_regions_empty"] > 0.15 and joint.quality["soft_iron_held"] == 1.0
    assert np.allclose(joint.calibration.soft_iron, np.eye(3), atol=1e-3)
    assert np.abs(joint.calibration.hard_iron - rec.metadata["true_hard_iron"]).max() < 1.0


def test_a_board_that_barely_turned_gives_no_3d_calibration(monkeypatch):
    """A board held still: its readings are a ball of noise, as spread in 3-D as a sphere by the spread ratio,
    but the gyro shows the field in one direction; no fit can tell the board's iron from the field, forced or not.
    The front door refuses it first (magcal.plausibility); each 3-D fit refuses it on its own too."""
    from magcal.fit import preparation
    from magcal.plausibility import NoCalibrationMotion

    rec = tumble(seed=3, seconds=20.0, turn_rad_s=0.002)
    with pytest.raises(NoCalibrationMotion, match="did not turn"):
        prepare(rec)
    monkeypatch.setattr(preparation, "check_recording", lambda rec: None)
    data = prepare(rec)
    for method in ("joint", "ellipsoid"):
        with pytest.raises(CalibrationRefused, match="barely turned|distinct directions"):
            DATA_FITS[method](data, force=True)


PARTIAL_SOFT = [[1.05, 0.0, 0.0], [0.0, 0.96, 0.0], [0.0, 0.0, 1.0]]


def _full_circle_error(cal, hard, soft, field_uT=48.0, dip_deg=60.0):
    """RMS heading error (deg, constant offset removed) of `cal` over a whole level circle of true readings."""
    from magcal.angles import wrap_180

    psi = np.radians(np.arange(0.0, 360.0, 5.0))
    horizontal, vertical = field_uT * np.cos(np.radians(dip_deg)), field_uT * np.sin(np.radians(dip_deg))
    body = np.column_stack([horizontal * np.cos(psi), -horizontal * np.sin(psi), np.full(len(psi), vertical)])
    raw = body @ np.linalg.inv(soft).T + np.asarray(hard)
    err = wrap_180(cal.heading(raw, np.zeros(len(psi)), np.zeros(len(psi))) - np.degrees(psi))
    err = wrap_180(err - np.degrees(np.arctan2(np.mean(np.sin(np.radians(err))), np.mean(np.cos(np.radians(err))))))
    return float(np.sqrt(np.mean(err**2)))


def test_a_partial_level_turn_is_fitted_for_its_hard_iron_and_gains_with_the_uncertainty():
    """A phone turned through 314°, not 330°: the joint fit takes what the arc determines (hard iron and the two
    gains, no cross term, no deviation curve) and reports the heading uncertainty over the whole circle."""
    hard = (20.0, -15.0, 30.0)
    rec = tumble(seed=13, level=True, seconds=30.0 * 314 / 360 / 0.87, turns=314 / 360, hard_iron=hard,
                 soft_iron=PARTIAL_SOFT)
    result = fit(rec)
    assert result.method == "joint" and result.quality["partial_turn"] == 1.0
    assert result.quality["coverage_deg"] < 330.0
    soft = result.calibration.soft_iron
    assert abs(soft[0, 1]) < 1e-3 and not np.any(result.calibration.deviation)
    uncertainty = result.quality["heading_uncertainty_deg"]
    assert 0.0 < uncertainty < 3.0
    assert _full_circle_error(result.calibration, hard, PARTIAL_SOFT) < max(uncertainty, 0.5)


def test_a_level_turn_under_three_quarters_is_refused_saying_what_would_do():
    rec = tumble(seed=13, level=True, seconds=30.0 * 0.6 / 0.87, turns=0.6, hard_iron=(20.0, -15.0, 30.0),
                 soft_iron=PARTIAL_SOFT)
    with pytest.raises(CalibrationRefused, match="at least 270° the hard iron and gains alone"):
        fit(rec)
