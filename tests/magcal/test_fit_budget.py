"""The reading budget, the solver, MotionCal's coverage regions and the field-unit gates of the 3-D fits."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from motion3d import tumble  # noqa: E402

from magcal.errors import CalibrationRefused  # noqa: E402
from magcal.fit import DATA_FITS, budget, coverage, prepare  # noqa: E402
from magcal.fit.ellipsoid import outlier_mask, robust_ellipsoid  # noqa: E402
from magcal.fit.lsq import levenberg_marquardt  # noqa: E402

RNG = np.random.default_rng(7)


def _sphere(n, radius=45.0, centre=(10.0, -20.0, 30.0)):
    d = RNG.normal(size=(n, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_the_direction_cells_are_equal_area_and_about_as_many_as_ardupilot_keeps():
    d = RNG.normal(size=(200_000, 3))
    counts = np.bincount(budget.direction_cells(d / np.linalg.norm(d, axis=1, keepdims=True)))
    assert abs(budget.n_direction_cells() - budget.DIRECTION_CELLS) <= 5 and len(counts) == budget.n_direction_cells()
    assert counts.max() / counts.min() < 1.6  # equal areas up to the rounding of cells per band


def test_the_budget_is_bounded_spread_in_time_and_grows_only_with_coverage():
    many = _sphere(100_000)
    pick = budget.sphere_budget(many, np.array([10.0, -20.0, 30.0]), per_cell=2)
    assert len(pick) <= 2 * budget.n_direction_cells() and len(pick) > 1.9 * budget.n_direction_cells()
    assert np.all(np.diff(pick) > 0)  # in time order
    cap = many[(many[:, 2] - 30.0) > 40.0]  # a cap of the sphere: few cells, few readings kept
    assert len(budget.sphere_budget(cap, np.array([10.0, -20.0, 30.0]))) < 0.1 * len(pick)
    # a cell visited at two times keeps one reading of each visit
    cell = np.array([0] * 50 + [1] * 10 + [0] * 50)
    kept = budget.spread_in_cells(cell, per_cell=2)
    assert list(kept[cell[kept] == 0]) == [25, 85]
    turn = budget.yaw_budget(np.linspace(0, 6 * np.pi, 30_000))  # three turns
    assert len(turn) == budget.YAW_BINS * budget.PER_CELL


def test_motioncal_regions_have_equal_areas_and_gaps_count_as_motioncal_does():
    d = RNG.normal(size=(400_000, 3))
    counts = np.bincount(coverage.region(d), minlength=100)
    assert len(counts) == 100 and counts.min() > 0.9 * 4000 and counts.max() < 1.1 * 4000
    full = coverage.gaps(d[:5000])
    assert full.empty_share == 0.0 and full.passes
    half = coverage.gaps(d[d[:, 2] > 0][:5000])
    assert half.empty_share == 0.5 and not half.passes and "50 of 100 direction regions empty" in half.describe()
    assert half.gap_error >= 50.0 and [n for _, n, _ in half.by_band()] == [0, 0, 0, 34, 15, 1]


def test_levenberg_marquardt_finds_a_circle_through_outliers_with_the_cauchy_loss():
    angle = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    xy = np.column_stack([3 + 5 * np.cos(angle), -1 + 5 * np.sin(angle)]) + RNG.normal(0, 0.01, (200, 2))
    xy[:20] += 4.0  # a tenth of the points far off

    def residual(p):
        return np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1]) - p[2]

    def jacobian(p):
        r = np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1])
        return np.column_stack([-(xy[:, 0] - p[0]) / r, -(xy[:, 1] - p[1]) / r, -np.ones(len(r))])

    plain = levenberg_marquardt(residual, jacobian, [0.0, 0.0, 1.0])
    robust = levenberg_marquardt(residual, jacobian, plain.x, cauchy_scale=0.05)
    assert robust.converged and np.allclose(robust.x, [3.0, -1.0, 5.0], atol=0.01)
    assert not np.allclose(plain.x, [3.0, -1.0, 5.0], atol=0.1)  # least squares alone is pulled


def test_the_ellipsoid_rejects_outliers_by_its_stated_rule():
    mag = _sphere(3000) + RNG.normal(0, 0.3, (3000, 3))
    mag[::100] *= 1.3  # a glitch every hundredth reading: 30 % too strong
    hard, soft, figures = robust_ellipsoid(mag, np.ones(len(mag)))
    assert figures["outliers_rejected"] == 30
    assert np.allclose(hard, [10.0, -20.0, 30.0], atol=0.1)
    assert not outlier_mask(mag, hard, soft)[::100].any()


def test_a_sphere_with_the_residual_above_the_field_s_limits_is_refused_with_the_figures():
    """A sensor (or a field) far noisier than ArduPilot's fitness (16 mGauss) and MotionCal's magnitude
    variance (4.5 %) allow: the magnetometer-only ellipsoid is refused, saying both figures and both limits."""
    rec = tumble(seed=2, seconds=60.0, turn_rad_s=2.0, mag_noise=2.5)
    with pytest.raises(CalibrationRefused) as refused:
        DATA_FITS["ellipsoid"](prepare(rec))
    text = str(refused.value)
    assert "µT" in text and "ArduPilot refuses above 1.6 µT" in text and "MotionCal refuses above 4.5 %" in text
    clean = DATA_FITS["ellipsoid"](prepare(tumble(seed=2, seconds=60.0, turn_rad_s=2.0)))
    assert clean.quality["fit_rms_uT"] < 1.6 and clean.quality["field_spread"] < 0.045
