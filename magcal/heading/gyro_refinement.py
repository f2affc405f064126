"""The residual gyro bias and scale error, from how gravity and north drift in the gyro frame."""

from __future__ import annotations

import math

import numpy as np

from magcal.heading.frames import unit


def gyro_correction(t, w, fused, segment_s: float, scale_sigma: float, scale_so_far: np.ndarray,
                    correlation_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Residual gyro bias (rad/s) and scale error (fraction) from the drift of gravity and north in the gyro frame.

    With the true rate w - db - w*ds, the gyro frame turns against space by phi(t) = B(t) db + S(t) ds, where
    B(t) = int R_g dt and S(t) = int R_g diag(w) dt. A fixed direction v then reads v0 - [v0]x phi(t) in the gyro
    frame. That is linear only while phi is small, so the recording is cut into segments of `segment_s` seconds,
    each with its own v0 (eliminated by centring the segment's equations); the bias and scale errors are shared.
    Every accelerometer (up) and trusted magnetometer (north) unit vector is one such equation; weighted least
    squares solves them, with a zero-mean Gaussian prior of `scale_sigma` on each scale error (the scale factor
    tolerance of MEMS gyros, ~1-3 %) so that a recording that does not turn about an axis leaves its scale alone.
    The prior is on the whole scale error, `scale_so_far` (what earlier passes took out) plus this pass's.

    The readings' errors are not independent: hand accelerations, the calibration's orientation-dependent error
    and the magnetometer's residual lag all last about `correlation_s`, so each reading carries only
    dt / correlation_s of an independent one's information. Without that the data would outweigh the prior a
    hundredfold at 100 Hz, and a few systematic errors would be read as a gyro scale error of 5-20 %.
    """
    R_g = fused.R_g
    dt = np.concatenate([[0.0], np.diff(t)])
    B = np.cumsum(R_g * dt[:, None, None], axis=0)
    S = np.cumsum(R_g * (w * dt[:, None])[:, None, :], axis=0)
    segment = np.zeros(len(t), dtype=int) if math.isinf(segment_s) else np.floor((t - t[0]) / segment_s).astype(int)
    normal = np.zeros((6, 6))
    rhs = np.zeros(6)
    used = 0
    step = float(np.median(np.diff(t)))
    independent = min(1.0, step / correlation_s)  # information of one reading, against an independent one
    for z, var, rows in ((fused.f_unit, fused.var_f, np.isfinite(fused.var_f)),
                         (fused.m_unit, fused.var_u, fused.usable)):
        for k in np.unique(segment[rows]):
            sel = rows & (segment == k)
            if sel.sum() < 10:
                continue
            wt = independent / var[sel]
            v0 = unit(np.sum(z[sel] * wt[:, None], axis=0, keepdims=True))[0]
            vx = np.array([[0, -v0[2], v0[1]], [v0[2], 0, -v0[0]], [-v0[1], v0[0], 0]])
            a = np.concatenate([-vx @ B[sel], -vx @ S[sel]], axis=2)  # (n, 3, 6)
            y = z[sel]
            # centre (weighted) to eliminate the segment's own v0
            a = a - np.sum(a * wt[:, None, None], axis=0) / wt.sum()
            y = y - np.sum(y * wt[:, None], axis=0) / wt.sum()
            a2 = a.reshape(-1, 6)
            w3 = np.repeat(wt, 3)
            normal += a2.T @ (a2 * w3[:, None])
            rhs += a2.T @ (y.reshape(-1) * w3)
            used += int(sel.sum())
    if used < 20:
        return np.zeros(3), np.zeros(3)
    normal[3:, 3:] += np.eye(3) / scale_sigma**2
    rhs[3:] -= scale_so_far / scale_sigma**2
    solution = np.linalg.lstsq(normal, rhs, rcond=None)[0]
    return solution[:3], solution[3:]

