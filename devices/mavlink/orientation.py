"""Which way the compass is mounted, from one turn: the field's rotation compared with the gyro's, the check
ArduPilot's COMPASS_AUTO_ROT makes (CompassCalibrator::calculate_orientation tries each rotation of the enum up to
ROTATION_MAX_AUTO_ROTATION and keeps the one the rest of the vehicle agrees with best).

A field fixed in the world turns in the body frame as dm/dt = −ω × m. If the compass is really mounted as R but
its readings were turned into the body frame with R_used, the readings turn about Q·ω instead, Q = R_used · Rᵀ, so
for each candidate R the residual of ṁ = −(Q·ω) × (m − c) (c: the hard iron, fitted, which a derivative does not
see but the cross product does) says how well R explains the turn.

What one level turn can tell: ω is the body's vertical, so rotations that differ only by a yaw give the same Q·ω
and explain the turn equally (a compass turned 90° in yaw only shifts the heading by 90°, which no turn without a
reference direction shows). A compass upside down, on its side or pitched is found; a yawed one is not, and the
result says which candidates remain. A tilted circle, or another compass, would separate them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.mavlink.rotations import ARDUPILOT_ROTATIONS, PX4_ROTATIONS, euler_matrix

LAG_S = 0.4  # the span of each rate: short against a turn (10° at 25°/s), long against the noise
TIE = 1.5   # candidates whose residual is within this factor of the best cannot be told apart by the turn
AUTO_ROTATION_MAX = 40   # ArduPilot's and PX4's shared values 0..40 (ROTATION_MAX_AUTO_ROTATION)


@dataclass
class Orientation:
    """The candidates that explain the turn (enum values, best first), the residual of each and of the one in use."""

    candidates: list[int]
    residuals: dict[int, float]
    current: int

    @property
    def agrees(self) -> bool:
        return self.current in self.candidates

    def sentence(self, parameter: str) -> str:
        if self.agrees:
            return f"The compass turns as {parameter} = {self.current} says."
        names = ", ".join(str(v) for v in self.candidates)
        return (f"The compass turns as if mounted differently from {parameter} = {self.current}: set {parameter} to "
                f"{self.candidates[0]}" + (f" (or one of {names}, which one level turn cannot tell apart: they "
                                           "differ by a yaw)" if len(self.candidates) > 1 else "") + ".")


def detect(t, gyro, mag, current: int = 0, table=ARDUPILOT_ROTATIONS) -> Orientation:
    """Rows of time (s), gyro (rad/s, body) and raw mag (µT, turned into the body frame with rotation `current` of
    `table`) over a turn; rows without a magnetometer reading (NaN) are skipped."""
    t, gyro, mag = np.asarray(t, float), np.asarray(gyro, float), np.asarray(mag, float)
    rows = np.all(np.isfinite(mag), axis=1)
    t, gyro, mag = t[rows], gyro[rows], mag[rows]
    if len(t) < 20:
        raise ValueError("too few magnetometer readings to tell the compass's orientation")
    # differences over LAG_S rather than one reading: a reading's noise over 20 ms swamps the turn's rate
    lag = max(1, int(np.searchsorted(t - t[0], LAG_S)))
    if len(t) <= lag + 10:
        raise ValueError("the turn is too short to tell the compass's orientation")
    mdot = (mag[lag:] - mag[:-lag]) / (t[lag:] - t[:-lag])[:, None]
    mid = 0.5 * (mag[lag:] + mag[:-lag])
    cumulative = np.vstack([np.zeros(3), np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(t)[:, None], axis=0)])
    w = (cumulative[lag:] - cumulative[:-lag]) / (t[lag:] - t[:-lag])[:, None]   # the mean rate over each span
    used = euler_matrix(*table[current])
    residuals = {}
    for value in range(min(len(table), AUTO_ROTATION_MAX + 1)):
        q = used @ euler_matrix(*table[value]).T
        qw = w @ q.T
        # ṁ + (Qω) × m = (Qω) × c: linear in c
        lhs = mdot + np.cross(qw, mid)
        a = np.stack([np.cross(qw, e) for e in np.eye(3)], axis=2)   # rows x 3 x 3: column k is (Qω) × e_k
        c, *_ = np.linalg.lstsq(a.reshape(-1, 3), lhs.reshape(-1), rcond=None)
        residuals[value] = float(np.sqrt(np.mean((lhs - a @ c) ** 2)))
    best = min(residuals.values())
    candidates = sorted((v for v, r in residuals.items() if r <= TIE * best), key=lambda v: (residuals[v], v))
    return Orientation(candidates, residuals, int(current))


__all__ = ["Orientation", "detect", "ARDUPILOT_ROTATIONS", "PX4_ROTATIONS"]
