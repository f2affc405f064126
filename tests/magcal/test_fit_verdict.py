"""`fit` judges its calibration as `calibrate` does (magcal.session.verdict): a poor one exits 1 unless --force, and
the verdict's numbers never round onto a limit they are beside."""

import json

import pytest
from click.testing import CliRunner

import magcal.cli_offline as cli_offline
from magcal.cli import cli
from magcal.session.verdict import refuse_poor, verdict


@pytest.mark.parametrize("error, label, shown", [
    (2.04, "acceptable", "2.04°"),    # the case: not "2.0° (good ≤ 2°)"
    (2.004, "acceptable", "2.004°"),
    (1.96, "good", "1.96°"),
    (2.0, "good", "2.0°"),
    (3.33, "acceptable", "3.3°"),
    (5.04, "poor", "5.04°"),
    (7.2, "poor", "7.2°"),
])
def test_the_verdict_shows_enough_digits_to_be_read_against_its_limits(error, label, shown):
    judged = verdict(error)
    assert judged.label == label
    assert f"estimated heading error {shown} RMS" in judged.reason


def test_a_poor_calibration_is_refused_unless_forced():
    with pytest.raises(Exception, match="is poor: estimated heading error 7.2° RMS") as caught:
        refuse_poor({"est_heading_rms_deg": 7.2}, force=False)
    assert caught.value.exit_code == 1
    judged, warnings = refuse_poor({"est_heading_rms_deg": 7.2}, force=True)
    assert judged.label == "poor" and "used anyway because of --force" in warnings[0]
    assert refuse_poor({"est_heading_rms_deg": 1.2}, force=False) == (verdict(1.2), [])


def test_a_poor_estimate_of_a_sound_and_clearly_better_calibration_is_kept_with_a_warning():
    """The estimate is heading against the gyro, so a disturbed room makes it poor however good the calibration:
    one that fits the field within ArduPilot's fitness and is clearly better than what it replaces is kept."""
    sound = {"est_heading_rms_deg": 9.4, "fit_rms_uT": 0.7, "improvement_z": 8.2}
    judged, warnings = refuse_poor(sound, force=False)
    assert judged.label == "poor" and "fits the field to 0.70 µT" in warnings[0] and "disturbed room" in warnings[0]
    for unsound in ({**sound, "fit_rms_uT": 1.7}, {**sound, "improvement_z": 1.5}, {"est_heading_rms_deg": 9.4,
                                                                                    "improvement_z": 8.2}):
        with pytest.raises(Exception, match="is poor"):
            refuse_poor(unsound, force=False)


@pytest.fixture
def poor_fit(monkeypatch):
    """`fit` whose method returns a calibration with an estimated error of 7.2° and a fit residual of 2.5 µT, above
    ArduPilot's fitness (the verdict is all under test)."""
    real_fit = cli_offline.fit_flight

    def fit(rec, **options):
        outcome = real_fit(rec, **{**options, "method": "conventional", "force": True})
        outcome.result.quality["est_heading_rms_deg"] = 7.2
        outcome.result.quality["fit_rms_uT"] = 2.5
        outcome.result.quality.pop("kept_current", None)
        return outcome

    monkeypatch.setattr(cli_offline, "fit_flight", fit)


def test_fit_exits_1_on_a_poor_calibration_and_saves_nothing(poor_fit, short_turn_files, tmp_path):
    out = tmp_path / "cal.json"
    run = CliRunner().invoke(cli, ["fit", str(short_turn_files / "turn.csv"), "-o", str(out)])
    assert run.exit_code == 1, run.output
    assert "is poor" in run.output and not out.exists()


def test_fit_force_takes_a_poor_calibration_with_a_warning(poor_fit, short_turn_files):
    run = CliRunner().invoke(cli, ["fit", str(short_turn_files / "turn.csv"), "--force", "--json"])
    assert run.exit_code == 0, run.output
    report = json.loads(run.stdout)
    assert report["verdict"]["label"] == "poor"
    assert any("is poor" in w for w in report["warnings"])
