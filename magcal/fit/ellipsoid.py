"""Ellipsoid fit: 3-D hard iron and symmetric soft iron from the magnetometer alone (as MotionCal and ArduPilot).

Step 1, algebraic: the readings lie on a quadric x^T A x + 2 b^T x + c = 0; its ten coefficients are the smallest
singular direction of the design matrix (on centred, scaled readings, for conditioning). Its centre is the hard
iron and the square root of its normalised A is the soft iron.
Step 2, geometric: Levenberg-Marquardt on the sphere residual |S (m - h)| - 1 over the reading budget (one or two
readings per equal-area cell of directions, `magcal.fit.budget`; more adds run time, not accuracy), with the
analytic Jacobian, started from the better of step 1 and a closed-form sphere (`closed_form_seed`). Readings off
the fitted surface by more than the stated outlier rule (`outlier_mask`) are then dropped and step 2 run again.
S is then scaled to unit determinant, so the radius R is the field strength in the sensor's own mean gain.

The heading is tilt-compensated with the attitude filter's roll and pitch. The fit needs readings spread over
the sphere: a flat turn leaves the vertical hard iron and the dip undetermined, and the gate says so. Forced past
that gate, it falls back to what a flat turn does determine, the horizontal ellipse (`flat_turn_fit`).
"""

from __future__ import annotations

import numpy as np

from magcal.fit import budget
from magcal.fit.common import (MIN_SPREAD_RATIO, FitData, FitResult, calibration_heading, field_spread,
                               heading_rms_vs_gyro, horizontal, make_calibration, spread_ratio)
from magcal.fit.conventional import circle_matrix, fit_ellipse
from magcal.fit.lsq import levenberg_marquardt
from magcal.fit.quality import Gates, matrix_bound_problems, sphere_coverage
from magcal.threads import single_threaded_blas

NOISE_REL = 0.01  # expected residual relative to the radius (0.5 µT in 50 µT); scales the data against the priors
PRIOR_HARD_UT = 50.0
PRIOR_SOFT = 0.2
OUTLIER_SIGMAS = 4.0  # a Gaussian reading lies this far out once in 16,000
ELLIPSOID_PER_CELL = 16  # readings kept per direction cell (magcal.fit.budget): the fit has nine unknowns and is
#   cheap, and a noisy or disturbed sensor's calibration settles only over more readings of each direction
MIN_BUDGET = 30  # readings in distinct direction cells: an ellipsoid has nine unknowns
OUTLIER_FLOOR = 0.02  # of the field (1 µT in 50): noise-free simulated readings must not lose their edges


class QuadricFitError(ValueError):
    """The readings do not determine an ellipsoid."""


def _sym(p: np.ndarray) -> np.ndarray:
    return np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])


def _sqrtm_sym(a: np.ndarray) -> np.ndarray:
    vals, vecs = np.linalg.eigh(a)
    return vecs @ np.diag(np.sqrt(vals)) @ vecs.T


def fit_quadric(mag: np.ndarray, weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Algebraic ellipsoid: (hard iron h, S) with |S (m - h)| = 1 on the fitted surface."""
    mean = mag.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((mag - mean) ** 2, axis=1)))) or 1.0
    x, y, z = ((mag - mean) / scale).T
    sw = np.ones(len(mag)) if weight is None else np.sqrt(weight)
    design = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z,
                              np.ones_like(x)]) * sw[:, None]
    _, vecs = np.linalg.eigh(design.T @ design)
    v = vecs[:, 0]
    a, b, c = _sym(v[:6]), v[6:9], v[9]
    try:
        centre = -np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        raise QuadricFitError("the quadric has no centre") from None
    k = float(centre @ a @ centre - c)
    a_norm = a / k
    if not np.all(np.linalg.eigvalsh(a_norm) > 0):
        raise QuadricFitError("the fitted quadric is not an ellipsoid")
    return mean + scale * centre, _sqrtm_sym(a_norm) / scale


def refine(mag: np.ndarray, weight: np.ndarray, hard: np.ndarray,
           soft: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Levenberg-Marquardt on |S (m - h)| - 1; returns (h, S, RMS of the residual relative to the radius).

    Two weak priors ride along as extra residual rows: the hard iron near zero (sigma PRIOR_HARD_UT) and S near a
    scaled identity (sigma PRIOR_SOFT). Readings that cover the sphere outweigh them by orders of magnitude; they
    only keep a patchy coverage from sending poorly seen directions to absurd values.
    """
    sw = np.sqrt(weight) / NOISE_REL
    iu = [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]
    radius0 = 1.0 / float(np.cbrt(np.linalg.det(soft)))
    identity_upper = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])

    def unpack(p):
        return p[:3], _sym(p[3:])

    def residual(p):
        h, s = unpack(p)
        data = (np.linalg.norm((mag - h) @ s, axis=1) - 1.0) * sw
        prior = np.concatenate([h / PRIOR_HARD_UT, (p[3:] * radius0 - identity_upper) / PRIOR_SOFT])
        return np.concatenate([data, prior])

    def jacobian(p):
        h, s = unpack(p)
        d = mag - h
        u = d @ s  # S symmetric
        n = np.linalg.norm(u, axis=1)
        jac = np.zeros((len(mag) + 9, 9))
        jac[:len(mag), :3] = -(u @ s) / n[:, None]
        for col, (i, j) in enumerate(zip(*iu)):
            jac[:len(mag), 3 + col] = (u[:, i] * d[:, j] + (u[:, j] * d[:, i] if i != j else 0.0)) / n
        jac[:len(mag)] *= sw[:, None]
        jac[len(mag):len(mag) + 3, :3] = np.eye(3) / PRIOR_HARD_UT
        jac[len(mag) + 3:, 3:] = np.eye(6) * radius0 / PRIOR_SOFT
        return jac

    start = np.concatenate([hard, soft[iu]])
    solution = levenberg_marquardt(residual, jacobian, start)
    h, s = unpack(solution.x)
    data_resid = solution.fun[:len(mag)] * NOISE_REL / np.sqrt(weight)
    return h, s, float(np.sqrt(np.mean(data_resid**2)))


def flat_turn_fit(mag: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a flat turn does determine: the horizontal ellipse. Vertical hard iron 0, vertical gain the mean of
    the horizontal ones, no cross terms; the result is scaled so that |S (m - h)| is 1 on average."""
    centre, q = fit_ellipse(mag[:, 0], mag[:, 1], weight)
    w2, _ = circle_matrix(q)
    soft = np.eye(3) * float(np.mean(np.linalg.eigvalsh(w2)))
    soft[:2, :2] = w2
    hard = np.array([centre[0], centre[1], 0.0])
    return hard, soft / float(np.mean(np.linalg.norm((mag - hard) @ soft.T, axis=1)))


def sphere_fit(mag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form sphere (ArduPilot's first LM stage fits the same four unknowns): |m|^2 = 2 m.c + (R^2 - |c|^2)
    is linear in the centre c and k = R^2 - |c|^2. Returns (c, I / R)."""
    design = np.column_stack([2.0 * mag, np.ones(len(mag))])
    sol = np.linalg.lstsq(design, np.sum(mag**2, axis=1), rcond=None)[0]
    centre = sol[:3]
    radius_sq = float(sol[3] + centre @ centre)
    if not radius_sq > 0:
        raise QuadricFitError("no sphere fits the readings")
    return centre, np.eye(3) / np.sqrt(radius_sq)


def _misfit(mag: np.ndarray, hard: np.ndarray, soft: np.ndarray) -> float:
    """Median relative distance of the readings from the surface |S (m - h)| = 1."""
    return float(np.median(np.abs(np.linalg.norm((mag - hard) @ soft.T, axis=1) - 1.0)))


def closed_form_seed(mag: np.ndarray, weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The better of the algebraic ellipsoid and the sphere, by the median distance of the readings from each
    surface: the algebraic fit is biased, sometimes wildly, by readings off the ellipsoid (a fast hand, a
    disturbance); the sphere has no soft iron but no such failure."""
    seeds = []
    for fit in (lambda: fit_quadric(mag, weight), lambda: sphere_fit(mag)):
        try:
            seeds.append(fit())
        except (QuadricFitError, np.linalg.LinAlgError, ValueError):
            continue
    if not seeds:
        raise QuadricFitError("neither an ellipsoid nor a sphere fits the readings")
    return min(seeds, key=lambda seed: _misfit(mag, *seed))


def outlier_mask(mag: np.ndarray, hard: np.ndarray, soft: np.ndarray) -> np.ndarray:
    """True for readings to keep. The stated rule: a reading whose corrected field strength is more than
    OUTLIER_SIGMAS robust standard deviations (1.4826 MAD) and more than OUTLIER_FLOOR of the field away from the
    median is a glitch or a magnet passing, not the board's own distortion (MotionCal drops the reading farthest
    from the average field strength for the same reason, choose_discard_magcal)."""
    norm = np.linalg.norm((mag - hard) @ soft.T, axis=1)
    median = float(np.median(norm))
    deviation = np.abs(norm - median)
    sigma = 1.4826 * float(np.median(deviation))
    return deviation <= max(OUTLIER_SIGMAS * sigma, OUTLIER_FLOOR * median)


def robust_ellipsoid(mag: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """(hard iron, S, figures): the closed-form seed, refined on the reading budget (`magcal.fit.budget`: one or
    two readings per equal-area cell of directions around the seed's centre); then the outlier rule over every
    reading, and the refinement again on the budget of the readings kept."""
    hard, soft = closed_form_seed(mag, weight)
    keep = np.ones(len(mag), dtype=bool)
    for _ in range(2):
        rows = np.flatnonzero(keep)
        pick = rows[budget.sphere_budget(mag[rows], hard, ELLIPSOID_PER_CELL)]
        if len(pick) < MIN_BUDGET:
            raise QuadricFitError(f"the field was seen from only {len(pick)} distinct directions ({MIN_BUDGET} "
                                  "needed for an ellipsoid's nine unknowns)")
        hard, soft, _ = refine(mag[pick], weight[pick], hard, soft)
        keep = outlier_mask(mag, hard, soft)
    figures = {"budget_readings": float(len(pick)), "outliers_rejected": float(np.sum(~keep))}
    return hard, soft, figures


def magnetometer_only_fit(mag: np.ndarray, weight: np.ndarray, refined: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(hard iron, S) from the magnetometer alone, as a start for fits that also use the gyro: the ellipsoid
    (`robust_ellipsoid` when `refined`, else the closed-form seed), or on a flat turn the horizontal ellipse.
    Raises QuadricFitError or ValueError when the readings determine neither."""
    if spread_ratio(mag) < MIN_SPREAD_RATIO:
        return flat_turn_fit(mag, weight)
    if not refined:
        return closed_form_seed(mag, weight)
    hard, soft, _ = robust_ellipsoid(mag, weight)
    return hard, soft


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False) -> FitResult:
    gates = Gates("ellipsoid", force)
    quality = {"n_mag": gates.readings(len(data))}
    quality["spread_ratio"] = spread_ratio(data.mag)
    quality["sphere_coverage"] = sphere_coverage(data.mag)
    gates.refuse_if(
        quality["spread_ratio"] < MIN_SPREAD_RATIO,
        f"the readings lie nearly in one plane (spread ratio {quality['spread_ratio']:.2f}, at least "
        f"{MIN_SPREAD_RATIO} needed): a level turn determines only the horizontal calibration, which the joint and "
        "conventional fits use; for the ellipsoid's 3-D calibration, also tip the board nose up and down and roll "
        "it onto each side.",
    )
    flat = quality["spread_ratio"] < MIN_SPREAD_RATIO
    try:
        if flat:  # only reached when forced past the flat-turn gate
            hard, soft = flat_turn_fit(data.mag, data.weight)
        else:
            hard, soft, figures = robust_ellipsoid(data.mag, data.weight)
            quality.update(figures)
    except (QuadricFitError, ValueError, np.linalg.LinAlgError) as exc:
        gates.impossible(str(exc))
    det = np.linalg.det(soft)
    if not det > 0:
        gates.impossible("the fitted soft iron mirrors the field")
    radius = float(np.cbrt(1.0 / det))
    soft = soft * radius
    quality["bound_problems"] = gates.bounds(matrix_bound_problems(soft, radius))
    corrected = (data.mag - hard) @ soft.T
    quality["field_spread"] = gates.field_steady(field_spread(corrected))
    quality["fit_rms_uT"] = float(np.sqrt(np.mean((np.linalg.norm(corrected, axis=1) - radius) ** 2)))
    if not flat:
        quality.update(gates.directions(data, corrected))
        quality.update(gates.residual(quality["fit_rms_uT"], quality["field_spread"], radius))
    dip = _mean_dip_deg(corrected, data)
    cal = make_calibration(hard, soft, np.zeros(5), "tilt", radius, dip, "ellipsoid", {})
    heading = calibration_heading(cal, data)
    quality["est_heading_rms_deg"] = heading_rms_vs_gyro(heading, data.yaw, data.weight)
    cal.quality = dict(quality)
    return FitResult(cal, data.t, heading, "ellipsoid", quality=quality, warnings=gates.warnings)


def _mean_dip_deg(corrected: np.ndarray, data: FitData) -> float:
    """Inclination of the corrected field in the nav frame (deg, + down), from the attitude's roll and pitch."""
    xh, yh = horizontal(corrected, data.roll, data.pitch)
    sr, cr, sp, cp = np.sin(data.roll), np.cos(data.roll), np.sin(data.pitch), np.cos(data.pitch)
    down = -sp * corrected[:, 0] + cp * sr * corrected[:, 1] + cp * cr * corrected[:, 2]
    return float(np.degrees(np.arctan2(np.median(down), np.median(np.hypot(xh, yh)))))
