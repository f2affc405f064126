"""Closure of the turn: the gyro's drift over a calibration turn, measured by the magnetometer at the two stills.

A calibration turn starts and ends with the board held still, facing about the same way, at the same spot: one
turn apart. The gyro's yaw between the two stills should then be one turn plus the small difference the
magnetometer sees between them. At the same heading and place the room's iron distorts both readings the same
way, so that small difference is trustworthy even where the absolute heading is not. Whatever the gyro adds on
top is drift: mostly the bias left by a hand that swayed in yaw while "still" (magcal/ekf.py says why the filter
cannot see that), which grows with time. `drift_rate` returns it as a rate, to be taken out of the yaw.
"""

from __future__ import annotations

import numpy as np

from magcal.angles import circular_mean, wrap_180

STILL_RATE_DEG_S = 2.0  # a reading is still when the yaw moves slower than this over STILL_WINDOW_S around it
STILL_WINDOW_S = 1.0
MIN_STILL_S = 1.0  # each still must last this long
MAX_END_OFFSET_DEG = 30.0  # the stills must face within this of each other (mod 360)
MAX_DRIFT_DEG = 20.0  # a larger closure error means something other than drift (a disturbance, a bad turn)


def still_mask(t: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Readings where the yaw changes less than STILL_RATE_DEG_S over the STILL_WINDOW_S around them."""
    lo = np.searchsorted(t, t - STILL_WINDOW_S / 2)
    hi = np.minimum(np.searchsorted(t, t + STILL_WINDOW_S / 2, side="right") - 1, len(t) - 1)
    span = np.maximum(t[hi] - t[lo], 1e-9)
    still = np.degrees(np.abs(yaw_rad[hi] - yaw_rad[lo])) / span < STILL_RATE_DEG_S
    # within half a window of either end the window is cut short and the rate noisy: take the nearest full one
    full = np.flatnonzero((t - t[0] >= STILL_WINDOW_S / 2) & (t[-1] - t >= STILL_WINDOW_S / 2))
    if full.size == 0:
        return np.zeros(len(t), dtype=bool)
    still[: full[0]] = still[full[0]]
    still[full[-1] + 1:] = still[full[-1]]
    return still


def end_stills(t: np.ndarray, yaw_rad: np.ndarray):
    """(first, last): index arrays of the still runs that open and close the recording, or None."""
    still = still_mask(t, yaw_rad)
    if len(t) < 3 or not (still[0] and still[-1]):
        return None
    first_end = int(np.argmin(still))  # first moving reading
    last_start = len(t) - int(np.argmin(still[::-1]))  # one past the last moving reading
    if first_end == 0 or last_start >= len(t) or last_start <= first_end:
        return None
    first, last = np.arange(first_end), np.arange(last_start, len(t))
    if t[first[-1]] - t[first[0]] < MIN_STILL_S or t[last[-1]] - t[last[0]] < MIN_STILL_S:
        return None
    return first, last


def drift_rate(t: np.ndarray, yaw_rad: np.ndarray, heading_deg: np.ndarray) -> float | None:
    """The gyro's yaw drift (rad/s) between the opening and closing stills, from the corrected magnetometer
    heading `heading_deg` at each reading; None when the recording has no such stills or the closure is not
    plausible as drift."""
    stills = end_stills(t, yaw_rad)
    if stills is None:
        return None
    first, last = stills
    seen = wrap_180(circular_mean(heading_deg[last]) - circular_mean(heading_deg[first]))
    if abs(seen) > MAX_END_OFFSET_DEG:
        return None
    turned = float(np.degrees(np.mean(yaw_rad[last]) - np.mean(yaw_rad[first])))
    closure = float(wrap_180(turned - seen))
    if abs(closure) > MAX_DRIFT_DEG or abs(turned - seen - closure) < 180.0:  # at least one turn in between
        return None
    return float(np.radians(closure) / (np.mean(t[last]) - np.mean(t[first])))
