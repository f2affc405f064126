"""Each calibration method against known truth: exact synthetic data first, then the simulator."""

import numpy as np
import pytest

from devices.simulated import Place, simulate
from magcal.angles import wrap_180
from magcal.fit import FitResult, fit
from magcal.fit.common import FitData, fit_deviation, apply_deviation
from magcal.fit.conventional import circle_matrix, fit_ellipse
from magcal.fit.ellipsoid import fit_quadric, refine
from magcal.fit.registry import RECORDING_FITS
from magcal.fit import joint, linear, sinusoidal
from magcal.recording import Recording

RNG = np.random.default_rng(7)


def planar_data(hard, soft2, psi0_deg=30.0, n=720, field=22.0, noise=0.0, wobble_deg=0.0):
    """Readings of a level board turning once: raw = D (H cos psi, -H sin psi) + h, D = soft2^-1."""
    yaw = np.linspace(0, 2 * np.pi, n, endpoint=False)
    psi = yaw + np.radians(psi0_deg)
    b = np.column_stack([field * np.cos(psi), -field * np.sin(psi), np.full(n, 40.0)])
    d = np.eye(3)
    d[:2, :2] = np.linalg.inv(soft2)
    raw = b @ d.T + hard + noise * RNG.standard_normal((n, 3))
    tilt = np.radians(wobble_deg) * np.sin(np.arange(n) * 0.37)
    return FitData.build(np.arange(n) * 0.05, raw, tilt, tilt[::-1].copy(), yaw), np.degrees(psi) % 360


SOFT2 = np.array([[1.08, 0.06], [0.06, 0.93]])
HARD = np.array([6.0, -4.0, 9.0])


def test_ellipse_fit_recovers_centre_and_shape_exactly():
    data, _ = planar_data(HARD, SOFT2)
    centre, q = fit_ellipse(data.mag[:, 0], data.mag[:, 1])
    assert centre == pytest.approx(HARD[:2], abs=1e-8)
    w2, radius = circle_matrix(q)
    # up to a scale, the circle matrix is the true 2x2 soft iron
    assert w2 / np.sqrt(np.linalg.det(w2)) == pytest.approx(SOFT2 / np.sqrt(np.linalg.det(SOFT2)), abs=1e-8)


def test_conventional_heading_is_exact_on_a_clean_ellipse_up_to_rotation():
    data, truth = planar_data(HARD, SOFT2)
    from magcal.fit.conventional import fit_from_data

    result = fit_from_data(data)
    err = wrap_180(result.heading - truth)
    # symmetric correction: exact up to a constant rotation (the paper's method cannot know north better)
    assert np.std(err) < 1e-6
    assert result.calibration.heading_mode == "2d"


def test_linear_intercept_is_a_circular_mean_without_wrap_jumps():
    phi = np.linspace(0, 360, 400, endpoint=False)
    alpha = (phi + 350.0 + RNG.normal(0, 0.5, phi.size)) % 360  # b = 350: every naive mean would be ~180 off
    a, b = linear.fit_line(alpha, phi, np.ones_like(phi), fit_slope=False)
    assert a == 1.0 and wrap_180(b - 350.0) == pytest.approx(0.0, abs=0.1)
    alpha = (1.02 * phi + 350.0) % 360
    a, b = linear.fit_line(alpha, phi, np.ones_like(phi), fit_slope=True)
    assert a == pytest.approx(1.02, abs=1e-9) and wrap_180(b - 350.0) == pytest.approx(0.0, abs=1e-6)


def test_linear_session_heading_and_transferable_curve():
    data, truth = planar_data(np.array([2.0, -1.0, 0.0]), np.eye(2))
    result = linear.fit_from_data(data)
    err = wrap_180(result.heading - truth)
    assert np.std(err) < 1e-9  # phi + b with an exact gyro: a constant offset at most...
    assert abs(np.mean(err)) < 0.01  # ...and a hard iron's azimuth error averages out over the circle
    # The deviation curve carries most of a small hard iron's error to a calibration without the gyro
    transferred = result.calibration.heading(data.mag)
    raw_error = np.sqrt(np.mean(wrap_180(np.degrees(np.arctan2(-data.mag[:, 1], data.mag[:, 0])) - truth) ** 2))
    assert np.sqrt(np.mean(wrap_180(transferred - truth) ** 2)) < 0.1 * raw_error


def test_sinusoidal_fit_is_exact_on_model_data():
    data, truth = planar_data(HARD, SOFT2)
    result = sinusoidal.fit_from_data(data)
    assert result.calibration.hard_iron[:2] == pytest.approx(HARD[:2], abs=1e-6)
    err = wrap_180(result.heading - truth)
    assert np.std(err) < 1e-6  # exact shape; north is the mean of the two phases, a fraction of a degree off
    assert abs(np.mean(err)) < 1.0


def test_quadric_and_refinement_recover_a_3d_calibration():
    n = 3000
    directions = RNG.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    soft = np.array([[1.05, 0.03, -0.02], [0.03, 0.96, 0.04], [-0.02, 0.04, 1.01]])
    hard = np.array([12.0, -7.0, 20.0])
    raw = 45.0 * directions @ np.linalg.inv(soft).T + hard
    h, s = fit_quadric(raw)
    assert h == pytest.approx(hard, abs=1e-6)
    assert s * 45.0 == pytest.approx(soft, abs=1e-6)
    h2, s2, rms = refine(raw + RNG.normal(0, 0.3, raw.shape), np.ones(n), h, s)
    assert h2 == pytest.approx(hard, abs=0.1) and rms < 0.02


def test_deviation_curve_round_trip():
    h = np.linspace(0, 360, 500, endpoint=False)
    coef = np.array([1.5, -3.0, 2.0, 0.7, -1.1])
    truth = h - (coef @ np.vstack([np.ones_like(h), np.sin(np.radians(h)), np.cos(np.radians(h)),
                                   np.sin(np.radians(2 * h)), np.cos(np.radians(2 * h))]))
    fitted = fit_deviation(h, truth % 360)
    assert fitted == pytest.approx(coef, abs=1e-9)
    assert np.abs(wrap_180(apply_deviation(h, fitted) - truth)).max() < 1e-9


CLEAN_ROOM = Place("clean", "no world-fixed objects", hard_iron_uT=(8.0, -5.0, 11.0),
                   distortion=((1.04, 0.02, 0.01), (0.02, 0.97, -0.01), (0.01, -0.01, 1.0)))


def _sim(place, seed=1, **kw):
    sim = simulate(place, seed=seed, **kw)
    return Recording.from_columns(sim.columns, sim.metadata), sim


def _turn_rms(rec, heading):
    t = rec.t[rec.has_mag]
    turn = (t >= float(rec.metadata["turn_start_s"])) & (t <= float(rec.metadata["turn_end_s"]))
    return float(np.sqrt(np.mean(wrap_180(heading[turn] - rec.extra["heading_true"][rec.has_mag][turn]) ** 2)))


def test_joint_recovers_the_board_in_a_clean_room():
    rec, sim = _sim(CLEAN_ROOM)
    result = fit(rec, "joint")
    assert isinstance(result, FitResult) and result.method == "joint"
    # 0.6 µT of a 22.5 µT horizontal field is 1.5° of heading at worst; the gyro bias left after a hand-held
    # 3 s still (yaw sway) moves the fitted offset by about that much.
    assert result.calibration.hard_iron[:2] == pytest.approx(sim.true_calibration.hard_iron[:2], abs=0.6)
    assert result.calibration.dip_deg == pytest.approx(62.0, abs=3.0)
    assert _turn_rms(rec, result.heading) < 1.2  # sensor noise alone is ~0.8° per reading
    assert result.quality["gyro_scale_error"] == pytest.approx(0.0, abs=1e-5)  # held unless asked for


def test_joint_estimates_the_gyro_scale_in_a_clean_room_when_asked():
    from devices.simulated import SensorSpec

    spec = SensorSpec(gyro_bias_sigma=0.0, gyro_bias_walk=0.0, gyro_scale_sigma=0.02)  # a pure scale error
    rec, sim = _sim(CLEAN_ROOM, seed=3, sensors=spec)
    scale_z = float(sim.metadata["gyro_scale"].split()[2])
    assert abs(scale_z) > 0.005
    result = RECORDING_FITS["joint"](rec, estimate_gyro_scale=True)
    # the EKF's yaw runs (1 + scale_z) too fast, so the model heading needs 1 / (1 + scale_z) of it. One turn
    # determines this only roughly (mostly through the still periods before and after it): right sign and size.
    expected = 1.0 / (1.0 + scale_z) - 1.0
    assert 0.5 < result.quality["gyro_scale_error"] / expected < 2.0


@pytest.mark.parametrize("method", ["conventional", "linear", "sinusoidal", "joint"])
def test_every_planar_capable_method_beats_no_correction_at_place_b(method):
    rec, _ = _sim("B", seed=2)
    raw = _turn_rms(rec, np.degrees(np.arctan2(-rec.mag[rec.has_mag, 1], rec.mag[rec.has_mag, 0])) % 360)
    result = fit(rec, method)
    assert result.heading.shape == result.t.shape == (int(rec.has_mag.sum()),)
    assert np.all((result.heading >= 0) & (result.heading < 360))
    assert _turn_rms(rec, result.heading) < 0.8 * raw


def test_joint_model_jacobian_matches_finite_differences():
    from scipy.optimize._numdiff import approx_derivative

    rec, _ = _sim("C", seed=0)
    from magcal.fit.preparation import prepare

    data = prepare(rec).subset(np.arange(0, 3000, 15))
    saved = joint.N_HARMONICS
    try:
        joint.N_HARMONICS = 2  # the optional nav-field Fourier terms too
        model = joint.JointModel(data)
        p = joint.start_params(data)
        p[joint._N_BASE:] = RNG.normal(0, 2, p.size - joint._N_BASE)
        p[12] = 0.01
        numeric = approx_derivative(model.residual, p)
        assert np.abs(model.jacobian(p) - numeric).max() < 1e-5 * np.abs(numeric).max()
    finally:
        joint.N_HARMONICS = saved


def test_unknown_method_is_a_usage_error():
    from magcal.errors import UsageError

    rec, _ = _sim("A", seed=0)
    with pytest.raises(UsageError, match="unknown fit method 'bogus'"):
        fit(rec, "bogus")
