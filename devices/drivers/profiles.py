"""Board profiles: how a board's chip axes and count scales map onto the body frame (FRD) and SI units.

Every driver maps axes explicitly (DESIGN.md). An axis map is written like "x,-y,-z": body x = chip x, body y =
-chip y, body z = -chip z. It is a signed permutation, so it is orthogonal and its inverse is its transpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.axes import parse_axes
from devices.errors import AddressError


def axis_matrix(spec: str) -> np.ndarray:
    """'x,-y,-z' -> the 3x3 signed permutation P with body = P @ chip (devices.axes, the one syntax)."""
    return parse_axes(spec)


@dataclass(frozen=True)
class MotionCalProfile:
    """A MotionCal-compatible sketch: its `Raw:` count scales and its chip-to-body axis map (same for all sensors).

    Both known sketches print the chips' own axes. The breakouts' chips use x forward, y left, z up when the board
    lies flat (an accelerometer at rest reads +1 g on z), so the default map to FRD is x,-y,-z; a board mounted
    another way gives its own map with the `axes` option.
    """

    name: str
    description: str
    g_ms2: float                 # the sketch's counts are 8192 per "g" of this many m/s²
    axes: str = "x,-y,-z"
    accel_counts_per_g: float = 8192.0
    gyro_counts_per_dps: float = 16.0
    mag_counts_per_uT: float = 10.0

    @property
    def matrix(self) -> np.ndarray:
        return axis_matrix(self.axes)

    @property
    def scales(self) -> np.ndarray:
        """SI units per count for the 9 Raw: values (m/s², rad/s, µT)."""
        accel = self.g_ms2 / self.accel_counts_per_g
        gyro = math.radians(1.0) / self.gyro_counts_per_dps
        mag = 1.0 / self.mag_counts_per_uT
        return np.repeat([accel, gyro, mag], 3)

    def with_axes(self, axes: str | None) -> "MotionCalProfile":
        if not axes:
            return self
        axis_matrix(axes)  # validate now, with a clear error
        return MotionCalProfile(self.name, self.description, self.g_ms2, axes, self.accel_counts_per_g,
                                self.gyro_counts_per_dps, self.mag_counts_per_uT)


MOTIONCAL_PROFILES = {
    # Adafruit_AHRS "calibration" sketch: prints int(accel_m_s2 * 8192 / 9.8), so its g is 9.8 m/s².
    "adafruit": MotionCalProfile("adafruit", "Adafruit_AHRS calibration sketch (Adafruit_Sensor_Calibration)", 9.8),
    # PJRC NXPMotionSense CalibrateSensors: raw FXOS8700 / FXAS21002 counts, 8192 per standard g.
    "nxp": MotionCalProfile("nxp", "PJRC NXPMotionSense CalibrateSensors sketch (Prop Shield)", 9.80665),
}


def motioncal_profile(name: str | None = None, axes: str | None = None) -> MotionCalProfile:
    key = (name or "adafruit").lower()
    if key not in MOTIONCAL_PROFILES:
        raise AddressError(f"Unknown MotionCal board profile {name!r}; known: {', '.join(MOTIONCAL_PROFILES)}.")
    return MOTIONCAL_PROFILES[key].with_axes(axes)
