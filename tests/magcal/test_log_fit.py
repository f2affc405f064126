"""The log fit against known truth (tests/magcal/flight_log.py): judged against the flown calibration, the
autopilot's yaw as a reference, and the motor interference."""

import numpy as np
import pytest

from magcal.calibration import Calibration
from magcal.earth_field import EarthField
from magcal.logs import motor_fit, reference_yaw
from magcal.logs.flight_fit import fit_flight
from tests.magcal.flight_log import flight, flown

HARD = np.array([12.0, -8.0, 20.0])
SOFT = np.array([[1.05, 0.02, 0.0], [0.02, 0.95, 0.01], [0.0, 0.01, 1.0]])  # corrected = SOFT @ (raw - HARD)
DECLINATION = 12.0
MOTOR_UT_PER_A = np.array([0.05, -0.03, 0.02])  # the motors' field in the raw readings


@pytest.fixture(scope="module")
def rec():
    return flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, declination_deg=DECLINATION)


def test_a_flown_calibration_better_than_any_fit_is_kept(rec):
    rec.current = flown(HARD, SOFT)  # the truth: nothing can be clearly better
    outcome = fit_flight(rec)
    assert outcome.kept_current
    assert outcome.calibration.method == "flown"
    assert outcome.calibration.device["params"] == rec.current.device["params"]
    assert "current flown calibration" in outcome.result.reason


def test_a_worse_flown_calibration_is_replaced(rec):
    rec.current = flown(HARD + [10.0, -6.0, 0.0], np.eye(3))  # 12 µT of horizontal hard iron wrong
    outcome = fit_flight(rec)
    assert not outcome.kept_current
    np.testing.assert_allclose(outcome.calibration.hard_iron[:2], HARD[:2], atol=1.0)
    # the file still says which autopilot and compass it is for, and what the vehicle flew with
    assert outcome.calibration.device["autopilot"] == "ardupilot"
    assert outcome.calibration.device["params"] == rec.current.device["params"]


@pytest.mark.parametrize("how", ["no method fits", "a fit outside the bounds"])
def test_a_flight_no_method_can_fit_within_the_bounds_keeps_the_flown_calibration(rec, monkeypatch, how):
    """Never worse than before: with a flown calibration in the log, a flight whose fits are all refused, or whose
    chosen fit is outside magcal.bounds (a deviation term beyond ±45°), keeps the flown one and says why; with an
    identity current the refusal stands."""
    from magcal.errors import CalibrationRefused
    from magcal.logs import flight_fit

    real = flight_fit.fit_input_session

    def spoiled(inp, method, **options):
        session = real(inp, method, **options)
        if how == "no method fits":
            session.chosen, session.refusal = None, CalibrationRefused("no method can calibrate this recording")
        else:
            session.chosen.calibration.deviation = np.array([60.0, 0.0, 0.0, 0.0, 0.0])
        return session

    monkeypatch.setattr(flight_fit, "fit_input_session", spoiled)
    rec.current = flown(HARD + [10.0, -6.0, 0.0], np.eye(3))
    outcome = fit_flight(rec)
    assert outcome.kept_current and outcome.calibration.method == "flown"
    assert "no method can replace the current flown calibration" in outcome.result.reason
    if how == "no method fits":
        rec.current = Calibration.identity()
        with pytest.raises(CalibrationRefused, match="no method can calibrate"):
            fit_flight(rec)


def test_the_agreement_table_takes_out_the_declination(rec):
    """A vehicle turning with known yaw: the true calibration agrees with the autopilot's yaw to the noise once
    the declination is taken out; a wrong one shows its error."""
    rec.current = flown(HARD + [10.0, -6.0, 0.0], np.eye(3))
    field = EarthField(57.0, -66.0, DECLINATION, "given")
    outcome = fit_flight(rec, earth_field=field)
    rows = {(r["candidate"], r["method"]): r for r in outcome.agreement}
    current = rows[("current", "flown")]
    chosen = rows[("chosen", outcome.result.method)]
    assert current["constant_deg"] == chosen["constant_deg"] == DECLINATION
    assert chosen["rms_deg"] < 2.0 and abs(chosen["median_deg"]) < 1.0
    assert current["rms_deg"] > 10.0
    assert {r["method"] for r in outcome.agreement if r["candidate"] == "method"} >= {"joint", "conventional"}
    assert all(r["level_rows"] == current["level_rows"] > 100 for r in outcome.agreement)


def test_without_a_declination_each_candidate_takes_out_its_own_constant(rec):
    ref = reference_yaw.reference_of(rec)
    truth = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "truth")
    agreement = reference_yaw.agreement(truth, rec.mag[rec.has_mag], ref)
    assert agreement.constant_deg == pytest.approx(DECLINATION, abs=0.3)
    assert agreement.rms_deg < 1.5


def test_the_reference_vetoes_a_replacement_it_clearly_disagrees_with(rec):
    """An autopilot whose yaw followed its own (wrong) compass calibration: the fit is clearly better on the gyro,
    but against that yaw it is clearly worse, so the flown calibration is kept, and --force says why it took it."""
    bad = flown(HARD + [10.0, -6.0, 0.0], np.eye(3))
    vehicle = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, declination_deg=DECLINATION)
    rows = vehicle.has_mag
    roll, pitch = np.radians(vehicle.extra["ref_roll"][rows]), np.radians(vehicle.extra["ref_pitch"][rows])
    vehicle.extra["ref_yaw"][rows] = (bad.heading(vehicle.mag[rows], roll, pitch) + DECLINATION) % 360.0
    vehicle.current = bad
    outcome = fit_flight(vehicle)
    assert outcome.kept_current and outcome.vetoed
    assert "autopilot's GPS-aided yaw clearly worse" in outcome.result.reason
    forced = fit_flight(vehicle, force=True)
    assert not forced.kept_current
    assert any("taken anyway because of --force" in w for w in forced.result.warnings)
    assert forced.calibration.forced


def test_a_recording_without_the_autopilots_attitude_says_so():
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT)
    for name in ("ref_yaw", "ref_roll", "ref_pitch"):
        del rec.extra[name]
    outcome = fit_flight(rec)
    assert outcome.agreement == [] and "no autopilot attitude" in outcome.reference_note
    assert outcome.motor.undetermined == "the log has no autopilot attitude to fit it against"


def test_the_motor_fit_recovers_a_known_compassmot():
    """ArduPilot adds MOT * current (mG/A) to cancel the motors' field d: MOT = -10 d."""
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, motor_uT_per_A=MOTOR_UT_PER_A)
    cal = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "truth")
    fit = motor_fit.fit_motor(rec, cal, reference_yaw.reference_of(rec))
    assert fit.determined and fit.kind == "current"
    expected = -10.0 * MOTOR_UT_PER_A
    assert np.all(np.abs(fit.mot_mG - expected) < 4 * fit.se_mG + 0.02)
    assert np.all(fit.se_mG < 0.1)
    assert fit.params(2) == {"COMPASS_MOTCT": 2.0, **{f"COMPASS_MOT2_{a}": pytest.approx(v)
                                                       for a, v in zip("XYZ", fit.mot_mG)}}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_motor_interference_is_undetermined(seed):
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, seed=seed)
    cal = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "truth")
    fit = motor_fit.fit_motor(rec, cal, reference_yaw.reference_of(rec))
    assert not fit.determined and "does not differ from zero" in fit.undetermined
    assert fit.params(1) == {}


def test_the_flown_compensation_is_what_a_new_one_must_beat():
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, motor_uT_per_A=MOTOR_UT_PER_A)
    cal = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "truth")
    already = flown(HARD, SOFT, motct=2, mot=-10.0 * MOTOR_UT_PER_A)
    fit = motor_fit.fit_motor(rec, cal, reference_yaw.reference_of(rec), already)
    assert not fit.determined and "the flown compensation" in fit.undetermined
    np.testing.assert_allclose(fit.flown_mG, -10.0 * MOTOR_UT_PER_A, atol=1e-6)


def test_throttle_is_used_when_the_log_has_no_current():
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, motor_uT_per_A=MOTOR_UT_PER_A)
    del rec.extra["batt_current"]
    cal = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "truth")
    fit = motor_fit.fit_motor(rec, cal, reference_yaw.reference_of(rec))
    assert fit.kind == "throttle" and fit.determined  # throttle = current / 30 here: MOT = -300 d
    assert np.all(np.abs(fit.mot_mG + 300.0 * MOTOR_UT_PER_A) < 4 * fit.se_mG + 0.5)
    assert fit.params(1)["COMPASS_MOTCT"] == 1.0
