"""One owner fits a session: every method once, its cross-validation once, one attitude track (the live EKF aside)."""

from collections import Counter

import numpy as np
import pytest

from devices import open_board
from magcal import ekf
from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused
from magcal.fit import preparation, registry
from magcal.fit.preparation import prepare
from magcal.fit.session_fit import fit_session
from magcal.methods import FITTED_NAMES
from magcal.session import GuidedSession, SessionOptions, virtual_hand_for
from magcal.simulation import simulated_recording


@pytest.fixture
def spies(monkeypatch):
    """Counts each method's fits on the whole data ("full") and on a cross-validation half ("half"), and the
    attitude tracks."""
    calls = Counter()
    lengths = {}

    def spy(name, fit_from_data):
        def counted(data, force=False):
            whole = lengths.setdefault(name, len(data))  # the first call of a session is on the whole data
            calls[(name, "full" if len(data) == whole else "half")] += 1
            return fit_from_data(data, force=force)
        return counted

    for name, fn in list(registry.DATA_FITS.items()):
        monkeypatch.setitem(registry.DATA_FITS, name, spy(name, fn))
    original = ekf.track_attitude

    def tracked(*args, **kwargs):
        calls["track_attitude"] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(ekf, "track_attitude", tracked)
    monkeypatch.setattr(preparation, "track_attitude", tracked)
    return calls


def test_a_calibrate_session_runs_each_method_once_and_tracks_the_attitude_once(tmp_path, spies):
    board = open_board("sim://?seed=1")
    options = SessionOptions(out_dir=tmp_path, yes=True, plot=True)
    result = GuidedSession(board, options, hand=virtual_hand_for(board)).run()
    assert result.exit_code == 0, result.message
    assert {row["method"] for row in result.fit.table} == set(FITTED_NAMES)
    assert spies["track_attitude"] == 1
    for name in FITTED_NAMES:
        assert spies[(name, "full")] == 1, name
        assert spies[(name, "half")] == 2, name   # one two-fold cross-validation


def test_the_chosen_result_is_a_copy_and_the_table_rows_come_from_the_same_fits():
    rec = simulated_recording(place="A", seed=0)
    session = fit_session(prepare(rec), every_method=True)
    chosen = session.result()
    joint = session.fits["joint"].forced
    assert chosen.method == "joint" and chosen is not joint
    assert np.array_equal(chosen.heading, joint.heading)
    assert "cv_heading_rms_deg" in chosen.quality and "cv_heading_rms_deg" not in joint.quality
    rows = {row["method"]: row for row in session.rows()}
    assert rows["joint"]["evidence_deg"] == pytest.approx(chosen.quality["cv_heading_rms_deg"])


def test_a_named_method_refused_by_its_gate_raises_the_gate_s_own_sentence():
    rec = simulated_recording(place="A", seed=0)
    data = prepare(rec)
    tilted = data.subset(np.arange(len(data)))
    tilted.roll = np.full(len(data), np.radians(30.0))   # a 2-D method cannot take a board held this far off level
    session = fit_session(tilted, "linear")
    with pytest.raises(CalibrationRefused, match="tilted up to 30°"):
        session.result()
    assert session.fits["linear"].forced is not None and set(session.fits) == {"linear"}
    forced = fit_session(tilted, "linear", force=True).result()
    assert forced.warnings and forced.warnings[0].startswith("forced past a quality gate: the board was tilted")


def test_the_current_calibration_is_kept_unless_a_method_is_clearly_better():
    rec = simulated_recording(place="A", seed=0)
    data = prepare(rec)
    good = fit_session(data).result()
    again = fit_session(data, current=Calibration.from_dict(good.calibration.to_dict())).result()
    assert again.quality["kept_current"] == 1.0 and again.method == "current"
    assert "no method is clearly better" in again.reason


def test_magcal_fit_on_a_session_recording_reproduces_the_session(tmp_path):
    """The recording's fit_part column names the rows and parts (level, tilted circle) the session fitted, and
    the session fits its samples as the recording stores them: `magcal fit` on it gives the same method and
    calibration."""
    from click.testing import CliRunner

    from magcal.cli import cli as main

    board = open_board("sim://?seed=1")
    result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True),
                           hand=virtual_hand_for(board)).run()
    assert result.exit_code == 0, result.message
    session_cal = Calibration.load(result.calibration_path)
    assert result.fit.quality.get("vertical_from_tilted_circle") == 1.0  # the tilted circle was used
    out = tmp_path / "refit.json"
    run = CliRunner().invoke(main, ["fit", str(result.recording_path), "-o", str(out), "--json"])
    assert run.exit_code == 0, run.output
    refit = Calibration.load(out)
    assert refit.method == session_cal.method == result.fit.method
    for name in ("hard_iron", "soft_iron", "deviation"):
        assert np.allclose(getattr(refit, name), getattr(session_cal, name), rtol=0, atol=1e-6), name
    assert refit.field_uT == pytest.approx(session_cal.field_uT, abs=1e-6)
    assert refit.dip_deg == pytest.approx(session_cal.dip_deg, abs=1e-6)
