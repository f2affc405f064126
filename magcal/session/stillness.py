"""Is the board being held still? A streaming test over the last second of samples, and the figures of a still spell.

The thresholds are `magcal.ekf.StillLimits`, those of the batch detector the fits use, so a spell the
session accepts as still is one the fit will use for the gyro bias too: a hand-held board sways by a degree or
so (the gyro reads a few deg/s on x and y), which passes; a deliberate turn (10 deg/s and more) does not.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from magcal.ekf import STANDARD_GRAVITY, StillLimits

__all__ = ["StillDetector", "StillFigures", "StillLimits"]


@dataclass
class StillFigures:
    """What a still spell measured: gyro bias, gravity and the noise of each sensor (standard deviations)."""

    t_start: float
    t_end: float
    gyro_bias: np.ndarray     # (3,) rad/s, mean gyro
    accel_mean: np.ndarray    # (3,) m/s^2
    gravity: float            # m/s^2, mean |accel|
    gyro_noise: np.ndarray    # (3,) rad/s
    accel_noise: np.ndarray   # (3,) m/s^2
    mag_noise: np.ndarray     # (3,) µT (NaN without magnetometer readings)

    def summary(self) -> dict:
        return {
            "duration_s": round(self.t_end - self.t_start, 3),
            "gyro_bias_dps": [round(math.degrees(b), 4) for b in self.gyro_bias],
            "gravity_ms2": round(self.gravity, 4),
            "gyro_noise_dps": [round(math.degrees(v), 4) for v in self.gyro_noise],
            "accel_noise_ms2": [round(float(v), 5) for v in self.accel_noise],
            "mag_noise_uT": [None if math.isnan(v) else round(float(v), 4) for v in self.mag_noise],
        }


class StillDetector:
    """Feed samples; `still_for` is how long (board time) the board has been still up to the latest sample."""

    def __init__(self, limits: StillLimits = StillLimits(), keep_s: float = 30.0):
        self.limits = limits
        self.keep_s = keep_s
        self._rows: deque = deque()  # (t, gx, gy, gz, ax, ay, az, mx, my, mz)
        self.still_since: float | None = None
        self.t = -math.inf

    def add(self, samples) -> None:
        """Add a batch (a few tenths of a second at most), then test the latest window once."""
        for s in samples:
            mag = s.mag if s.mag is not None else (math.nan, math.nan, math.nan)
            self._rows.append((s.t, *s.gyro, *s.accel, *mag))
            self.t = s.t
        while self._rows and self._rows[0][0] < self.t - self.keep_s:
            self._rows.popleft()
        if not samples:
            return
        window = self._latest(self.limits.window_s)
        span = window[-1, 0] - window[0, 0]
        if span < 0.8 * self.limits.window_s or not self._window_is_still(window):
            self.still_since = None
        elif self.still_since is None:
            self.still_since = float(window[0, 0])

    @property
    def still_for(self) -> float:
        return 0.0 if self.still_since is None else self.t - self.still_since

    def reset(self) -> None:
        self._rows.clear()
        self.still_since = None
        self.t = -math.inf

    def _latest(self, seconds: float) -> np.ndarray:
        start = self.t - seconds
        rows = list(itertools.takewhile(lambda r: r[0] >= start, reversed(self._rows)))
        return np.array(rows[::-1], dtype=float)

    def _window_is_still(self, w: np.ndarray) -> bool:
        lim = self.limits
        gyro, accel = w[:, 1:4], w[:, 4:7]
        norm = np.linalg.norm(accel, axis=1).mean()
        return bool(np.all(np.abs(gyro.mean(axis=0)) < lim.rate_max)
                    and np.all(gyro.std(axis=0) < lim.gyro_std_max)
                    and np.all(accel.std(axis=0) < lim.accel_std_max)
                    and abs(norm - STANDARD_GRAVITY) < lim.accel_norm_tolerance)

    def figures(self, settle_s: float = 0.0) -> StillFigures:
        """The figures of the current still spell without its first `settle_s` (the end of a motion dies away
        slowly: the last, slow part of a turn passes the window test before the board has stopped)."""
        if self.still_since is None:
            raise RuntimeError("the board is not still")
        start = self.still_since + settle_s
        w = np.array([r for r in self._rows if r[0] >= start], dtype=float)
        mag = w[:, 7:10]
        mag = mag[~np.isnan(mag[:, 0])]
        accel = w[:, 4:7]
        return StillFigures(
            t_start=float(w[0, 0]), t_end=float(w[-1, 0]),
            gyro_bias=w[:, 1:4].mean(axis=0), accel_mean=accel.mean(axis=0),
            gravity=float(np.linalg.norm(accel, axis=1).mean()),
            gyro_noise=w[:, 1:4].std(axis=0), accel_noise=accel.std(axis=0),
            mag_noise=mag.std(axis=0) if len(mag) > 1 else np.full(3, math.nan),
        )
