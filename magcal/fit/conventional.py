"""The conventional correction (the paper's reference [7], Foster & Elkaim): ellipse to circle in the x-y plane.

Fit a general conic to (mx, my) by the ellipse-specific direct least squares of Fitzgibbon, in Halir and Flusser's
numerically stable form; move its centre to the origin, rotate to its principal axes, scale them to a circle whose
radius is the geometric mean of the semi-axes, rotate back. The last three steps are one symmetric matrix, the
square root of the ellipse's quadratic form. The heading is 2-D: atan2(-my', mx'), no tilt compensation.
"""

from __future__ import annotations

import numpy as np

from magcal.fit.common import (FitData, FitResult, calibration_heading, field_spread, heading_rms_vs_gyro,
                               make_calibration)
from magcal.fit.quality import Gates
from magcal.threads import single_threaded_blas

MAX_AXIS_RATIO = 3.0


class EllipseFitError(ValueError):
    """The points do not determine an ellipse (too few, collinear, or a hyperbola fits better)."""


def fit_ellipse(x: np.ndarray, y: np.ndarray, weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centre (2,) and quadratic form Q (2, 2) with (p - c)^T Q (p - c) = 1 on the ellipse; weighted Halir-Flusser."""
    if len(x) < 5:
        raise EllipseFitError(f"an ellipse needs at least 5 points, got {len(x)}")
    # Centre and scale first: the conic's design matrix is badly conditioned in raw µT.
    mx, my = float(np.mean(x)), float(np.mean(y))
    scale = float(np.sqrt(np.mean((x - mx) ** 2 + (y - my) ** 2))) or 1.0
    u, v = (x - mx) / scale, (y - my) / scale
    sw = np.ones_like(u) if weight is None else np.sqrt(weight)
    d1 = np.column_stack([u * u, u * v, v * v]) * sw[:, None]
    d2 = np.column_stack([u, v, np.ones_like(u)]) * sw[:, None]
    s1, s2, s3 = d1.T @ d1, d1.T @ d2, d2.T @ d2
    try:
        t = -np.linalg.solve(s3, s2.T)
    except np.linalg.LinAlgError:
        raise EllipseFitError("the points are collinear") from None
    m = s1 + s2 @ t
    m = np.array([m[2] / 2.0, -m[1], m[0] / 2.0])  # C1^-1 M for the constraint 4ac - b^2 = 1
    _, vecs = np.linalg.eig(m)
    vecs = np.real(vecs)
    cond = 4.0 * vecs[0] * vecs[2] - vecs[1] ** 2
    good = np.flatnonzero(cond > 0)
    if good.size == 0:
        raise EllipseFitError("no ellipse fits the points")
    a1 = vecs[:, good[0]]
    a, b, c, d, e, f = np.concatenate([a1, t @ a1])
    q = np.array([[a, b / 2.0], [b / 2.0, c]])
    centre = np.linalg.solve(2.0 * q, [-d, -e])
    value = float(centre @ q @ centre + d * centre[0] + e * centre[1] + f)
    q = q / -value
    if not np.all(np.linalg.eigvalsh(q) > 0):
        raise EllipseFitError("the fitted conic is not an ellipse")
    return np.array([mx, my]) + scale * centre, q / scale**2


def circle_matrix(q: np.ndarray) -> tuple[np.ndarray, float]:
    """The symmetric matrix that maps the ellipse (p - c)^T Q (p - c) = 1 onto a circle, and that circle's radius."""
    vals, vecs = np.linalg.eigh(q)
    semi_axes = 1.0 / np.sqrt(vals)
    radius = float(np.sqrt(semi_axes.prod()))
    return radius * (vecs @ np.diag(np.sqrt(vals)) @ vecs.T), radius


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False) -> FitResult:
    gates = Gates("conventional", force)
    quality = gates.level_turn(data)
    try:
        centre, q = fit_ellipse(data.mag[:, 0], data.mag[:, 1], data.weight)
    except EllipseFitError as exc:
        gates.bounds([str(exc)])  # refuses (or, forced, warns and falls back to no correction)
        centre, q = np.zeros(2), np.eye(2) / np.mean(np.linalg.norm(data.mag[:, :2], axis=1)) ** 2
    w2, radius = circle_matrix(q)
    ratio = float(np.sqrt(np.linalg.eigvalsh(q).max() / np.linalg.eigvalsh(q).min()))
    problems = []
    if ratio > MAX_AXIS_RATIO:
        problems.append(f"ellipse axis ratio {ratio:.2f} above {MAX_AXIS_RATIO}")
    if not 2.0 <= radius <= 200.0:
        problems.append(f"horizontal field {radius:.1f} µT outside 2-200 µT")
    quality["bound_problems"] = gates.bounds(problems)
    soft = np.eye(3)
    soft[:2, :2] = w2
    corrected_xy = (data.mag[:, :2] - centre) @ w2.T
    quality["field_spread"] = gates.field_steady(field_spread(corrected_xy))
    quality["fit_rms_uT"] = float(np.sqrt(np.mean((np.linalg.norm(corrected_xy, axis=1) - radius) ** 2)))
    cal = make_calibration([centre[0], centre[1], 0.0], soft, np.zeros(5), "2d", radius, np.nan, "conventional", {})
    heading = calibration_heading(cal, data)
    quality["est_heading_rms_deg"] = heading_rms_vs_gyro(heading, data.yaw, data.weight)
    cal.quality = dict(quality)
    return FitResult(cal, data.t, heading, "conventional", quality=quality, warnings=gates.warnings)
