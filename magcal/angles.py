"""Small angle helpers shared by the EKF, the fits and the calibration file: wrapping, differences, circular mean,
unwrapping, and the two pieces of heading maths every heading uses (tilt compensation, the deviation curve).

Degrees are the unit of headings; `wrap_pi` is the one radian helper, for filter innovations. Frames: body FRD,
nav NED, heading = atan2(-y, x) clockwise from north. Every function takes a scalar or an array and returns a float
or an ndarray to match.
"""

from __future__ import annotations

import math

import numpy as np


def _out(x: np.ndarray, like) -> float | np.ndarray:
    """Return a Python float for scalar input, an ndarray otherwise."""
    return float(x) if np.ndim(like) == 0 else x


def wrap_360(deg):
    """Wrap degrees into [0, 360)."""
    x = np.mod(np.asarray(deg, dtype=float), 360.0)
    # np.mod(-1e-15, 360) rounds to exactly 360.0, which is outside the interval.
    x = np.where(x >= 360.0, 0.0, x)
    return _out(x, deg)


def wrap_180(deg):
    """Wrap degrees into (-180, 180]."""
    x = np.asarray(deg, dtype=float)
    x = x - 360.0 * np.ceil((x - 180.0) / 360.0)
    return _out(x, deg)


def wrap_pi(rad):
    """Wrap radians into (-pi, pi]."""
    x = np.asarray(rad, dtype=float)
    x = x - 2.0 * math.pi * np.ceil((x - math.pi) / (2.0 * math.pi))
    return _out(x, rad)


def angle_diff(a_deg, b_deg):
    """The signed difference a - b in degrees, the short way round, in (-180, 180]."""
    return wrap_180(np.asarray(a_deg, dtype=float) - np.asarray(b_deg, dtype=float))


def unwrap_deg(deg):
    """Remove the 360-degree jumps of a wrapped heading series so it runs continuously (first value kept)."""
    x = np.asarray(deg, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"unwrap_deg needs a 1-D series of angles, got shape {x.shape}.")
    return np.unwrap(x, period=360.0)


def tilt_compensated(mx, my, mz, roll, pitch):
    """The field's horizontal components (Xh, Yh) once roll and pitch (radians, ZYX) are undone."""
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    return mx * cp + my * sr * sp + mz * cr * sp, my * cr - mz * sr


def deviation_basis(h_deg) -> np.ndarray:
    """The compass deviation curve's terms at heading(s) h: 1, sin h, cos h, sin 2h, cos 2h (last axis)."""
    h = np.radians(np.asarray(h_deg, dtype=float))
    return np.stack([np.ones_like(h), np.sin(h), np.cos(h), np.sin(2 * h), np.cos(2 * h)], axis=-1)


def deviation_deg(h_deg, coef):
    """The deviation A + B sin h + C cos h + D sin 2h + E cos 2h (degrees) at heading(s) h, coef = A..E."""
    return deviation_basis(h_deg) @ np.asarray(coef, dtype=float)


def circular_mean(deg, weights=None) -> float:
    """The mean direction of angles in degrees, in [0, 360); refuses angles that cancel out (no mean direction)."""
    x = np.radians(np.asarray(deg, dtype=float).ravel())
    if x.size == 0:
        raise ValueError("circular_mean needs at least one angle.")
    w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=float).ravel()
    if w.shape != x.shape:
        raise ValueError(f"circular_mean got {x.size} angles but {w.size} weights.")
    if np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
        raise ValueError("circular_mean weights must be finite, non-negative and not all zero.")
    s = float(np.sum(w * np.sin(x)))
    c = float(np.sum(w * np.cos(x)))
    # A resultant this short means the angles are spread evenly round the circle and the mean is noise.
    if math.hypot(s, c) <= 1e-9 * float(w.sum()):
        raise ValueError("circular_mean is undefined: the angles cancel out (spread evenly round the circle).")
    return wrap_360(math.degrees(math.atan2(s, c)))
