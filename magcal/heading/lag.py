"""The magnetometer's lag behind the gyro: measured on the recording and undone by turning readings with the gyro."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from magcal.heading.frames import rotate_about


def estimate_mag_delay(t, m_b, has_mag, R_g, w, max_delay_s=0.1, min_rate=0.5) -> float:
    """The magnetometer's lag behind the gyro, s: the delay that makes the field steadiest in the gyro frame.

    A lagging field turned into the gyro frame wobbles with the rotation; undoing the right lag removes that.
    Roughness is the field's deviation from its own 0.5 s moving average, over rows turning faster than
    `min_rate` rad/s. The lag is undone by turning each reading with the gyro (`undo_lag`), which is smooth in
    the delay (interpolating the noisy readings instead would favour half-sample shifts, which average noise).
    Returns 0 when the recording hardly turns (then the lag does not matter) or the minimum is at the edge.
    """
    rate = np.linalg.norm(w, axis=1)
    moving = has_mag & (rate > min_rate)
    if moving.sum() < 200:
        return 0.0
    dt = float(np.median(np.diff(t)))
    k = max(3, int(round(0.5 / dt)))
    kernel = np.ones(k) / k

    def roughness(delay):
        m = hold_last(np.einsum("nij,nj->ni", R_g, undo_lag(m_b, w, delay)), has_mag)
        smooth = np.column_stack([np.convolve(m[:, i], kernel, "same") for i in range(3)])
        return float(np.mean(np.sum((m - smooth)[moving] ** 2, axis=1)))

    delays = np.linspace(-max_delay_s, max_delay_s, 21)
    values = [roughness(d) for d in delays]
    i = int(np.argmin(values))
    if i in (0, len(delays) - 1):
        return 0.0  # no minimum inside the range: do not trust it

    best = minimize_scalar(roughness, bounds=(delays[i - 1], delays[i + 1]), method="bounded",
                           options={"xatol": 1e-4})
    return float(best.x)


def hold_last(m, has_mag):
    """Hold the last reading over rows without one (for the moving average only)."""
    idx = np.maximum.accumulate(np.where(has_mag, np.arange(len(m)), 0))
    out = m[idx]
    out[: int(np.argmax(has_mag))] = m[int(np.argmax(has_mag))]
    return out


def undo_lag(m_b, w, delay_s):
    """Readings that lag by delay_s, turned by the gyro to where the field was at their row's time.

    A reading taken at t describes the body at t - delay; since then the body turned by w * delay, so the field
    in today's body frame is the reading turned by -w * delay.
    """
    if not delay_s:
        return m_b
    angle = np.linalg.norm(w, axis=1)
    axis = w / np.where(angle > 0, angle, 1.0)[:, None]
    return rotate_about(m_b, axis, -angle * delay_s)

