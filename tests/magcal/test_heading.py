"""The heading filter: simulator truth, calibration and deviation applied, disturbance gating, real BROAD data."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.errors import InputDataError
from magcal.heading import (HeadingSettings, estimate_mag_delay, headings_for, integrate_gyro, rotation_matrices,
                            track_heading)
from magcal.recording import Recording, read_recording

FIELD_UT, DIP_DEG = 48.0, 62.0  # the simulator's place A
HARD = np.array([4.7, -3.3, 7.6])
SOFT = np.array([[0.98, -0.01, -0.005], [-0.01, 1.015, 0.004], [-0.005, 0.004, 0.99]])


def clean_recording(seed=1, **options):
    """A simulated turn in an undistorted field (so heading_true is what a perfect compass reads)."""
    from devices.simulated import simulate

    sim = simulate(place="A", seed=seed, distortion_scale=0.0, **options)
    return Recording.from_columns(sim.columns, sim.metadata)


@pytest.fixture(scope="module")
def clean():
    return clean_recording()


def rms_error(heading, truth):
    ok = ~np.isnan(truth)
    err = (heading[ok] - truth[ok] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))


def distorted(rec, hard=HARD, soft=SOFT):
    """The recording as a board with this hard and soft iron would read it."""
    out = rec.select(slice(None))
    out.mag = rec.mag @ np.linalg.inv(soft).T + hard
    return out


def test_true_calibration_gives_the_true_heading(clean):
    rec = distorted(clean)
    cal = Calibration(hard_iron=HARD, soft_iron=SOFT, deviation=np.zeros(5), heading_mode="tilt",
                      field_uT=FIELD_UT, dip_deg=DIP_DEG, method="external")
    track = track_heading(rec, cal)
    rms, worst = rms_error(track.heading, rec.extra["heading_true"])
    assert rms < 0.5 and worst < 1.0  # measured 0.16 / 0.43
    assert rms_error(track.roll, rec.extra["roll_true"])[0] < 0.5
    assert track.mag_rejected_fraction < 0.05
    uncalibrated = track_heading(rec, Calibration.identity(FIELD_UT, DIP_DEG), HeadingSettings.ungated())
    assert rms_error(uncalibrated.heading, rec.extra["heading_true"])[0] > 5.0  # measured 11.5


def test_headings_for_returns_one_heading_per_magnetometer_row():
    rec = clean_recording(seed=2, mag_rate_hz=20)
    t, heading = headings_for(rec, Calibration.identity(FIELD_UT, DIP_DEG))
    assert len(t) == rec.has_mag.sum() < len(rec)
    np.testing.assert_array_equal(t, rec.t[rec.has_mag])
    assert np.all((heading >= 0) & (heading < 360))
    assert rms_error(heading, rec.extra["heading_true"][rec.has_mag])[0] < 0.5  # measured 0.08


def test_deviation_curve_is_taken_out(clean):
    # Turn the field about the vertical so that a compass reads h with h - deviation(h) = true heading.
    cal = Calibration.identity(FIELD_UT, DIP_DEG)
    cal.deviation = np.array([1.0, 3.0, -2.0, 0.5, 2.0])
    truth = clean.extra["heading_true"]
    h = truth.copy()
    for _ in range(30):
        h = truth + cal.deviation_at(h)
    angles = np.column_stack([truth, clean.extra["pitch_true"], clean.extra["roll_true"]])
    down_body = Rotation.from_euler("ZYX", angles, degrees=True).inv().apply([0.0, 0.0, 1.0])
    rec = clean.select(slice(None))
    rec.mag = Rotation.from_rotvec(down_body * np.radians(truth - h)[:, None]).apply(clean.mag)
    assert rms_error(track_heading(rec, cal).heading, truth)[0] < 0.5  # measured 0.16
    assert rms_error(track_heading(rec, Calibration.identity(FIELD_UT, DIP_DEG)).heading, truth)[0] > 2.0


def test_planar_calibration_is_used_while_level(clean):
    cal = Calibration(hard_iron=np.zeros(3), soft_iron=np.eye(3), deviation=np.zeros(5), heading_mode="2d",
                      field_uT=FIELD_UT, dip_deg=np.nan, method="linear")
    track = track_heading(clean, cal)
    assert rms_error(track.heading, clean.extra["heading_true"])[0] < 1.5  # measured 0.69 (no tilt compensation)


def test_disturbance_burst_is_coasted_through(clean):
    """A steel tool near the board for 2 s: the gyro carries the heading and the coasted rows are reported."""
    rec = clean.select(slice(None))
    rec.mag = clean.mag.copy()
    burst = (rec.t >= 12.0) & (rec.t < 14.0)
    rec.mag[burst] += np.array([0.0, 15.0, 5.0])
    cal = Calibration.identity(FIELD_UT, DIP_DEG)
    gated = track_heading(rec, cal)
    ungated = track_heading(rec, cal, HeadingSettings.ungated())
    truth = rec.extra["heading_true"]
    assert rms_error(gated.heading[burst], truth[burst])[1] < 2.0  # measured 0.43
    assert rms_error(ungated.heading[burst], truth[burst])[1] > 10.0  # measured 24.8
    assert gated.coasted[burst].mean() > 0.9
    assert gated.coasted[~burst].mean() < 0.1
    assert 0.05 < gated.coasted_fraction < 0.15  # 2 s of a 30 s recording
    assert gated.longest_coast_s == pytest.approx(2.0, abs=0.5)


def test_magnetometer_lag_is_measured(clean):
    lag_rows = 3  # 30 ms at 100 Hz
    mag = clean.mag.copy()
    mag[lag_rows:] = clean.mag[:-lag_rows]
    mag[:lag_rows] = clean.mag[0]
    rotations = rotation_matrices(integrate_gyro(clean.gyro, np.diff(clean.t)))
    delay = estimate_mag_delay(clean.t, mag, clean.has_mag, rotations, clean.gyro, min_rate=0.1)
    assert delay == pytest.approx(0.030, abs=0.008)  # measured 0.0275
    assert abs(estimate_mag_delay(clean.t, clean.mag, clean.has_mag, rotations, clean.gyro, min_rate=0.1)) < 0.008


def test_recording_without_magnetometer_is_refused(clean):
    rec = clean.select(slice(None))
    rec.mag = np.full_like(clean.mag, np.nan)
    with pytest.raises(InputDataError, match="no magnetometer readings"):
        track_heading(rec, Calibration.identity())


def test_saved_field_from_another_place_is_relearned(clean):
    """The calibration's saved field 30 % too strong and its dip 20° off: the filter learns the local field."""
    rec = distorted(clean)
    right = Calibration(hard_iron=HARD, soft_iron=SOFT, deviation=np.zeros(5), heading_mode="tilt",
                        field_uT=FIELD_UT, dip_deg=DIP_DEG, method="external")
    wrong = Calibration(hard_iron=HARD, soft_iron=SOFT, deviation=np.zeros(5), heading_mode="tilt",
                        field_uT=1.3 * FIELD_UT, dip_deg=DIP_DEG - 20.0, method="external")
    truth = rec.extra["heading_true"]
    good, moved = track_heading(rec, right), track_heading(rec, wrong)
    assert rms_error(moved.heading, truth)[0] < 0.5  # measured 0.16, as with the right field
    assert abs(rms_error(moved.heading, truth)[0] - rms_error(good.heading, truth)[0]) < 0.05
    assert moved.field_uT == pytest.approx(FIELD_UT, rel=0.02) and moved.dip_deg == pytest.approx(DIP_DEG, abs=1.0)
    assert moved.coasted_fraction < 0.05
    assert any("learned from the recording" in note for note in moved.notes)
    assert any("the calibration's, which the recording agrees with" in note for note in good.notes)


def field_from_truth(rec, field_uT, dip_deg):
    """The body-frame field a perfect magnetometer reads at the recording's true attitude (ZYX truth columns)."""
    rotation = Rotation.from_euler("ZYX", np.column_stack(
        [rec.extra["heading_true"], rec.extra["pitch_true"], rec.extra["roll_true"]]), degrees=True).as_matrix()
    b = field_uT * np.array([np.cos(np.radians(dip_deg)), 0.0, np.sin(np.radians(dip_deg))])
    return np.einsum("nji,j->ni", rotation, b)


def test_new_steady_field_is_taken_up_after_a_step():
    """Carried to another room at 25 s: the field drops to 36 µT with a 50° dip. The new field is steady while
    the board turns, so it becomes the reference and the heading stays right after the step."""
    sim_rec = clean_recording(seed=3, turns=3, turn_s=60)
    rec = sim_rec.select(slice(None))
    after = rec.t >= 25.0
    noise = sim_rec.mag - field_from_truth(sim_rec, FIELD_UT, DIP_DEG)
    assert np.std(noise[rec.has_mag]) < 0.5  # the truth columns reproduce the simulator's field
    rec.mag = sim_rec.mag.copy()
    rec.mag[after] = field_from_truth(sim_rec, 36.0, 50.0)[after] + noise[after]
    track = track_heading(rec, Calibration.identity(FIELD_UT, DIP_DEG))
    truth = rec.extra["heading_true"]
    late = rec.t >= 30.0
    assert rms_error(track.heading[late], truth[late])[0] < 1.0  # measured 0.20
    assert track.coasted[late].mean() < 0.05
    assert any("a new steady field was taken up 1 time(s)" in note for note in track.notes)


def test_never_ends_without_a_heading(clean):
    """Every reading far from the field and from each other (a field that jumps at random, ten times too strong):
    still a heading at every row, and nearly the whole recording reported as coasted."""
    rec = clean.select(slice(None))
    rng = np.random.default_rng(5)
    rec.mag = rng.normal(size=clean.mag.shape) * 500.0
    track = track_heading(rec, Calibration.identity(FIELD_UT, DIP_DEG))
    assert np.isfinite(track.heading).all()
    assert track.coasted_fraction > 0.95  # measured 0.993


def test_no_usable_reading_still_gives_a_heading(clean):
    """A planar calibration on a board that is never level: no reading is usable, yet every row gets a heading,
    all of it is reported as coasted, and a note says the readings were used as read."""
    rec = clean.select(slice(None))
    tilt = Rotation.from_euler("x", 40, degrees=True).as_matrix()  # the board held 40° rolled throughout
    rec.accel, rec.gyro, rec.mag = clean.accel @ tilt.T, clean.gyro @ tilt.T, clean.mag @ tilt.T
    cal = Calibration(hard_iron=np.zeros(3), soft_iron=np.eye(3), deviation=np.zeros(5), heading_mode="2d",
                      field_uT=FIELD_UT, dip_deg=np.nan, method="linear")
    track = track_heading(rec, cal)
    assert np.isfinite(track.heading).all()
    assert track.coasted_fraction == 1.0
    assert any("looked disturbed" in note for note in track.notes)


def test_gyro_bias_without_a_still_period_is_estimated(clean):
    """No still period and a gyro bias of 0.02 rad/s on every axis: the refinement finds it from the motion."""
    rec = clean.select(clean.t >= 3.5)  # the simulator's still start cut off
    rec.gyro = rec.gyro + 0.02
    track = track_heading(rec, Calibration.identity(FIELD_UT, DIP_DEG))
    true_bias = np.array([float(v) for v in clean.metadata["gyro_bias"].split()]) + 0.02
    assert np.abs(track.gyro_bias - true_bias).max() < 0.003  # measured 0.002
    assert rms_error(track.heading, rec.extra["heading_true"])[0] < 1.0  # measured 0.17


# ---------------------------------------------------------------------------------------------------------------
# Real data: BROAD, optical heading reference. Bounds are what the filter measured plus a margin
# (bench/heading.py prints the table with VQF beside it).


def broad_calibration(rec, rows=None):
    """Identity with the field strength and dip measured on quasi-static rows (BROAD is already calibrated)."""
    f = np.linalg.norm(rec.accel, axis=1)
    quiet = rec.has_mag & (np.abs(f - np.median(f)) < 0.3) & (np.linalg.norm(rec.gyro, axis=1) < 0.5)
    if rows is not None:
        quiet &= rows
    m = rec.mag[quiet]
    dip = np.degrees(np.arcsin(np.sum(m * -rec.accel[quiet] / f[quiet, None], axis=1) / np.linalg.norm(m, axis=1)))
    return Calibration.identity(float(np.median(np.linalg.norm(m, axis=1))), float(np.median(dip)))


@pytest.mark.parametrize("name, bound, offset_free_bound", [
    ("broad_01_slow_rotation.csv", 3.5, 1.2),  # measured 3.12 and 0.90 (VQF 3.18 and 0.91)
    ("broad_04_slow_rotation_breaks.csv", 2.0, 0.6),  # measured 1.69 and 0.35 (VQF 1.21 and 0.69)
])
def test_broad_heading_error(broad_file, name, bound, offset_free_bound):
    """Most of the error is a constant offset: BROAD's truth takes its north from the field at the rest pose, and
    where the board turns the field points 2.5-3.4° away (docs/heading.md). Taken out, what is left is the
    filter's own error, bounded tighter."""
    rec = read_recording(broad_file(name))
    track = track_heading(rec, broad_calibration(rec))
    truth = rec.extra["heading_true"]
    assert rms_error(track.heading, truth)[0] < bound
    rows = ~np.isnan(truth)
    assert np.std(wrap_180(track.heading[rows] - truth[rows])) < offset_free_bound


@pytest.mark.slow
def test_broad_magnet_attached(broad_file):
    """A magnet fixed to the board from 7.6 s to 68.1 s, about (0.1, 0.2, 6.1) µT in the body frame. The filter
    finds it as a body-fixed offset from the turns (from 13.6 s, when the board starts turning), with the board's
    own calibration; with the magnet's hard iron in the calibration it finds the magnet's removal instead."""
    rec = read_recording(broad_file("broad_36_attached_magnet.csv"))
    magnet_on = (rec.t > 7.6) & (rec.t < 68.1)
    identity = broad_calibration(rec, ~magnet_on)
    track = track_heading(rec, identity)
    # measured 1.93 (VQF 3.39; 3.33 before the offset was looked for, 2.60 with the gated filter of 5344cc3)
    assert rms_error(track.heading, rec.extra["heading_true"])[0] < 2.4
    (run,) = track.body_offsets
    assert 12.0 < run.start_s < 17.0 and 67.0 < run.end_s < 70.0  # measured 15.0 to 69.0
    assert np.linalg.norm(np.array(run.offset_uT) - [0.1, 0.2, 6.1]) < 0.8  # measured (0.3, 0.2, 5.6)
    magnet = Calibration(hard_iron=np.array([0.1, 0.2, 6.1]), soft_iron=np.eye(3), deviation=np.zeros(5),
                         heading_mode="tilt", field_uT=identity.field_uT, dip_deg=identity.dip_deg, method="external")
    track = track_heading(rec, magnet)
    assert rms_error(track.heading, rec.extra["heading_true"])[0] < 2.3  # measured 1.90 (VQF 1.83)
    (run,) = track.body_offsets
    assert 67.0 < run.start_s < 70.0  # measured 68.0 s
    assert np.linalg.norm(np.array(run.offset_uT) + [0.1, 0.2, 6.1]) < 0.8  # measured (-0.2, -0.3, -5.6)
    assert track.coasted[magnet_on & rec.has_mag].mean() < 0.15  # measured 0.02


# ---------------------------------------------------------------------------------------------------------------
# Real data in the repository: fixtures/real (CeCILL v2.1, see its README), a phone walking through a disturbed
# room, with the baselines' own ellipsoid calibration.

REAL = Path(__file__).resolve().parents[2] / "fixtures" / "real"


def real_excerpt():
    meta = json.loads((REAL / "nexus5_dist_texting_meta.json").read_text())
    fit = meta["ellipsoid_fit_on_calib"]
    cal = Calibration(hard_iron=np.array(fit["center"]), soft_iron=np.array(fit["W"]), deviation=np.zeros(5),
                      heading_mode="tilt", field_uT=meta["field_uT_on_calib"], dip_deg=meta["dip_deg_on_calib"],
                      method="ellipsoid")
    truth = np.genfromtxt(REAL / "nexus5_dist_texting_truth.csv", delimiter=",", names=True)
    return read_recording(REAL / "nexus5_dist_texting_test.csv"), cal, truth["t"], truth["heading_true"]


def rms_on_truth_rows(track, t_truth, h_truth):
    """The scoring rule of the real cases: each truth row matched to the output row with the same t."""
    k = np.searchsorted(track.t, t_truth)
    assert np.allclose(track.t[k], t_truth, atol=1e-6)
    err = (track.heading[k] - h_truth + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2)))


def test_real_excerpt_disturbed_room_heading():
    """30 s of walking through a disturbed room: the learned field and disturbance weights keep the heading
    within 6° RMS (measured 4.3; the same filter trusting every reading: 37.0; vqf started on the same window
    with the same calibration: 27.8), and a saved field 30 % and 20° wrong changes nothing."""
    rec, cal, t_truth, h_truth = real_excerpt()
    track = track_heading(rec, cal)
    assert rms_on_truth_rows(track, t_truth, h_truth) < 6.0
    assert 0.3 < track.coasted_fraction < 0.7  # measured 0.47
    assert track.body_offsets == []  # the room's disturbances are fixed in space, not a body offset
    ungated = track_heading(rec, cal, HeadingSettings.ungated())
    assert rms_on_truth_rows(ungated, t_truth, h_truth) > 20.0
    moved = Calibration(hard_iron=cal.hard_iron, soft_iron=cal.soft_iron, deviation=np.zeros(5), heading_mode="tilt",
                        field_uT=1.3 * cal.field_uT, dip_deg=cal.dip_deg - 20.0, method="ellipsoid")
    assert rms_on_truth_rows(track_heading(rec, moved), t_truth, h_truth) == pytest.approx(
        rms_on_truth_rows(track, t_truth, h_truth), abs=0.3)


def test_heading_cli_reports_the_coasted_share(run_cli, tmp_path):
    _, cal, _, _ = real_excerpt()
    cal.save(tmp_path / "cal.json")
    out = tmp_path / "h.csv"
    result = run_cli("heading", REAL / "nexus5_dist_texting_test.csv", "-c", tmp_path / "cal.json", "-o", out,
                     "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert 0.3 < summary["coasted_fraction"] < 0.7 and summary["longest_coast_s"] > 0
    assert summary["field_uT"] == pytest.approx(43, abs=3)  # learned here; the calibration says 47.1
    assert len(out.read_text().splitlines()) == summary["readings"] + 1
