"""The gyro bias of a recording, with or without a still period.

A still period measures the bias directly (`magcal.ekf.estimate_still_bias`), and is used when there is one. Real
recordings often have none (a phone walked with a person, a board picked up and turned at once), so without one
the bias comes from the gyro's consistency with the two fields that do not move, over the whole motion:

    b_j = dR(beta)^T b_k,      dR(beta) = Q_k(beta)^T Q_j(beta)

for readings k, j a few seconds apart, where b is the corrected magnetometer field of a magnetometer-only
calibration (which needs no gyro) or the accelerometer's gravity, and Q(beta) the orientation integrated from
the gyro minus beta. To first order in a bias change delta, with A_j = sum_{i<=j} Q_i dt_i,

    dR(delta)^T b_k  =  p - [p]x Q_j^T A_j delta + dR^T [b_k]x Q_k^T A_k delta,      p = dR^T b_k

which is linear in delta: a few Gauss-Newton steps (re-integrating the gyro each time) with Cauchy weights, so
that a magnet passing by or a hand's acceleration stops pulling. The calibration's own error is orientation-
dependent and does not grow with the time between readings, while the bias term does, so pairs up to
PAIR_LAGS_S[-1] seconds apart make the bias precise. Gravity pairs are used only where the board is not
accelerating (|f| within QUIET_ACCEL of its median).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.ekf import NoStillPeriodError, estimate_still_bias
from magcal.errors import UsageError
from magcal.fit.common import gyro_orientation
from magcal.fit.ellipsoid import QuadricFitError, magnetometer_only_fit

PAIR_LAGS_S = (1.0, 3.0, 8.0)
MAX_PAIRS_PER_LAG = 3000
QUIET_ACCEL = 0.5  # m/s^2
CAUCHY_SCALE = 2.5  # robust scale in units of the residuals' robust spread
PRIOR_BIAS = 0.05  # rad/s: a weak ridge that settles any bias direction the motion leaves unseen
ITERATIONS = 4
MIN_READINGS = 50


@dataclass
class BiasEstimate:
    bias: np.ndarray  # (3,) rad/s
    source: str  # "still", "consistency", "given" or "zero"
    detail: str  # one phrase for the user
    gravity: float | None = None  # m/s^2 measured on the still samples (the attitude filter uses it), when still
    still: np.ndarray | None = None  # (N,) bool: the still samples, when found

    def summary(self) -> dict:
        return {"gyro_bias_dps": [round(float(np.degrees(b)), 4) for b in self.bias], "gyro_bias_source": self.source,
                "gyro_bias_detail": self.detail}


def parse_gyro_bias(text: str | None):
    """The `--gyro-bias` option: None or 'auto' (estimate), 'zero', or 'X,Y,Z' in rad/s."""
    if text is None or text.strip().lower() == "auto":
        return None
    if text.strip().lower() == "zero":
        return np.zeros(3)
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise UsageError(f"--gyro-bias {text!r} is not X,Y,Z in rad/s (three numbers), 'zero' or 'auto'.")
    return values


def estimate_gyro_bias(rec, given=None) -> BiasEstimate:
    """The bias to remove from this recording's gyro: `given` (rad/s) if set, else from a still, else from the
    gyro/magnetometer consistency, else zero (saying so)."""
    if given is not None:
        given = np.asarray(given, dtype=float)
        return BiasEstimate(given, "zero" if not given.any() else "given", "as given")
    try:
        found = estimate_still_bias(rec.t, rec.gyro, rec.accel)
        return BiasEstimate(found.bias, "still", f"from {found.n_still} still samples", found.gravity, found.still)
    except NoStillPeriodError:
        pass
    rows = np.flatnonzero(rec.has_mag)
    if rows.size < MIN_READINGS:
        return BiasEstimate(np.zeros(3), "zero", "no still period and too few magnetometer readings; bias taken as 0")
    corrected = _magnetometer_only_field(rec.mag[rows])
    if corrected is None:
        return BiasEstimate(np.zeros(3), "zero", "no still period and no magnetometer-only fit; bias taken as 0")
    bias = bias_from_fields(rec.t, rec.gyro, rows, corrected, rec.accel)
    return BiasEstimate(bias, "consistency", "from the gyro's agreement with the magnetometer and gravity")


def _magnetometer_only_field(mag):
    """The corrected field of an ellipsoid fit, or of the horizontal ellipse on a flat turn (None if neither)."""
    try:
        hard, soft = magnetometer_only_fit(mag, np.ones(len(mag)), refined=False)
    except (QuadricFitError, ValueError, np.linalg.LinAlgError):
        return None
    return (mag - hard) @ soft.T


def _pairs(t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (into rows) about each of PAIR_LAGS_S apart, at most MAX_PAIRS_PER_LAG per lag."""
    first, second = [], []
    tr = t[rows]
    for lag in PAIR_LAGS_S:
        j = np.searchsorted(tr, tr + lag)
        ok = np.flatnonzero(j < len(tr))
        ok = ok[np.unique(np.linspace(0, len(ok) - 1, min(len(ok), MAX_PAIRS_PER_LAG)).round().astype(int))] \
            if len(ok) else ok
        first.append(ok)
        second.append(j[ok])
    return np.concatenate(first), np.concatenate(second)


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def bias_from_fields(t, gyro, mag_rows, mag_field, accel) -> np.ndarray:
    """beta (rad/s) by the Gauss-Newton steps of the module docstring, from the corrected field at `mag_rows` and
    the accelerometer's gravity at the quiet rows."""
    f = np.linalg.norm(accel, axis=1)
    quiet = np.flatnonzero(np.abs(f - np.median(f)) < QUIET_ACCEL)
    sets = [(mag_rows, mag_field / np.linalg.norm(mag_field, axis=1, keepdims=True))]
    if len(quiet) >= MIN_READINGS:
        sets.append((quiet, -accel[quiet] / f[quiet, None]))
    dt = np.diff(t, prepend=t[0])
    beta = np.zeros(3)
    for _ in range(ITERATIONS):
        q = gyro_orientation(t, gyro - beta)
        a = np.cumsum(q * dt[:, None, None], axis=0)
        rows_j, rhs = [], []
        for rows, unit in sets:
            k, j = _pairs(t, rows)
            qk, qj = q[rows[k]], q[rows[j]]
            d_r = np.einsum("nji,njl->nil", qk, qj)  # Q_k^T Q_j
            p = np.einsum("nji,nj->ni", d_r, unit[k])  # dR^T b_k
            jk = np.einsum("nji,njl->nil", qk, a[rows[k]])  # Q_k^T A_k
            jj = np.einsum("nji,njl->nil", qj, a[rows[j]])  # Q_j^T A_j
            design = -_skew(p) @ jj + np.einsum("nji,njl->nil", d_r, _skew(unit[k])) @ jk
            rows_j.append(design)
            rhs.append(unit[j] - p)
        design = np.concatenate(rows_j).reshape(-1, 3)
        resid = np.concatenate(rhs).reshape(-1)
        per_pair = np.linalg.norm(resid.reshape(-1, 3), axis=1)
        scale = max(1.4826 * np.median(per_pair), 1e-3)
        w = np.repeat(1.0 / (1.0 + (per_pair / (CAUCHY_SCALE * scale)) ** 2), 3)
        noise_var = scale**2
        normal = design.T @ (design * w[:, None]) / noise_var + np.eye(3) / PRIOR_BIAS**2
        delta = np.linalg.solve(normal, design.T @ (w * resid) / noise_var - beta / PRIOR_BIAS**2)
        beta = beta + delta
        if np.linalg.norm(delta) < 1e-5:
            break
    return beta
