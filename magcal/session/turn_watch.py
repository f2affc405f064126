"""One circle of the guided turn as it happens: the coverage ring, how much of it was swept, and how many
readings were taken too fast or too tilted, from the live attitude (`follower.AttitudeFollower`)."""

from __future__ import annotations

import numpy as np

from magcal.session.coverage import CoverageRing


class TurnWatch:
    """Counts one circle's magnetometer readings; a new watch for each circle (the level turn, the tilted one)."""

    def __init__(self, t0: float, yaw_start_deg: float, max_rate_dps: float, max_tilt_deg: float):
        self.t0 = t0
        self.yaw_start = self.yaw_min = self.yaw_max = yaw_start_deg
        self.max_rate_dps = max_rate_dps
        self.max_tilt_deg = max_tilt_deg
        self.ring = CoverageRing()
        self.n_mag = self.n_fast = self.n_tilted = 0
        self.fastest_dps = 0.0
        self.tilts: list[float] = []
        self.mag: list[tuple[float, float, float]] = []   # (yaw, mx, my) per reading: which way the field turns
        self.warned = {"too_fast": False, "too_tilted": False}

    @property
    def swept_deg(self) -> float:
        return self.yaw_max - self.yaw_min

    def follow(self, yaw_deg: float) -> None:
        self.yaw_min = min(self.yaw_min, yaw_deg)
        self.yaw_max = max(self.yaw_max, yaw_deg)

    def reading(self, yaw_deg: float, rate_dps: float, tilt_deg: float, mag) -> None:
        self.ring.add(yaw_deg)
        self.n_mag += 1
        self.n_fast += rate_dps > self.max_rate_dps
        self.n_tilted += tilt_deg > self.max_tilt_deg
        self.fastest_dps = max(self.fastest_dps, rate_dps)
        self.tilts.append(tilt_deg)
        self.mag.append((yaw_deg, mag[0], mag[1]))

    @property
    def fast_fraction(self) -> float:
        return self.n_fast / max(self.n_mag, 1)

    @property
    def tilted_fraction(self) -> float:
        return self.n_tilted / max(self.n_mag, 1)

    def tilt_percentile(self, q: float) -> float | None:
        return round(float(np.percentile(self.tilts, q)), 2) if self.tilts else None
