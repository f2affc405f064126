"""Board profiles: how a board's chip axes and count scales map onto the body frame (FRD) and SI units.

Every driver maps axes explicitly (docs/design.md). An axis map is written like "x,-y,-z": body x = chip x, body y =
-chip y, body z = -chip z. It is a signed permutation, so it is orthogonal and its inverse is its transpose.
"""

from __future__ import annotations

import dataclasses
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
    """A MotionCal-compatible sketch: its `Raw:` count scales and its chip-to-body axis maps.

    Both known sketches print the chips' own axes. The breakouts' chips use x forward, y left, z up when the board
    lies flat (an accelerometer at rest reads +1 g on z), so the default map to FRD is x,-y,-z. A magnetometer
    whose axes differ from the IMU's has its own map (`mag_axes`); a board mounted another way gives its maps with
    the `axes` option: one map for every sensor ("x,-y,-z") or one per sensor ("imu:x,-y,-z;mag:-x,-y,-z").
    """

    name: str
    description: str
    g_ms2: float                 # the sketch's counts are 8192 per "g" of this many m/s²
    axes: str = "x,-y,-z"
    accel_counts_per_g: float = 8192.0
    gyro_counts_per_dps: float = 16.0
    mag_counts_per_uT: float = 10.0
    mag_axes: str | None = None  # None: the magnetometer shares the IMU's axes

    @property
    def matrix(self) -> np.ndarray:
        """Accelerometer and gyroscope: body = matrix @ chip."""
        return axis_matrix(self.axes)

    @property
    def mag_matrix(self) -> np.ndarray:
        return axis_matrix(self.mag_axes or self.axes)

    @property
    def scales(self) -> np.ndarray:
        """SI units per count for the 9 Raw: values (m/s², rad/s, µT)."""
        accel = self.g_ms2 / self.accel_counts_per_g
        gyro = math.radians(1.0) / self.gyro_counts_per_dps
        mag = 1.0 / self.mag_counts_per_uT
        return np.repeat([accel, gyro, mag], 3)

    def with_axes(self, axes: str | None) -> "MotionCalProfile":
        """This profile with the `axes` option applied: one map for all sensors, or "imu:MAP;mag:MAP" (either)."""
        if not axes:
            return self
        maps = split_sensor_maps(axes)
        imu = maps.get("imu", self.axes if "all" not in maps else maps["all"])
        mag = maps.get("mag", maps.get("all", self.mag_axes if "imu" not in maps else None))
        for spec in (imu, mag):
            if spec:
                axis_matrix(spec)  # validate now, with a clear error
        return dataclasses.replace(self, axes=imu, mag_axes=mag)


def split_sensor_maps(text: str) -> dict:
    """"x,-y,-z" -> {"all": ...}; "imu:x,-y,-z;mag:-x,-y,-z" -> {"imu": ..., "mag": ...}."""
    text = str(text).strip()
    if ":" not in text:
        return {"all": text}
    maps = {}
    for part in text.split(";"):
        key, sep, value = part.strip().partition(":")
        key = key.strip().lower()
        if not sep or key not in ("imu", "mag") or key in maps:
            raise AddressError(f"Per-sensor axis maps are written imu:MAP;mag:MAP (like imu:x,-y,-z;mag:-x,-y,-z), "
                               f"not {text!r}.")
        maps[key] = value.strip()
    return maps


MOTIONCAL_PROFILES = {
    # Adafruit_AHRS "calibration" sketch: prints int(accel_m_s2 * 8192 / 9.8), so its g is 9.8 m/s².
    "adafruit": MotionCalProfile("adafruit", "Adafruit_AHRS calibration sketch (Adafruit_Sensor_Calibration)", 9.8),
    # The same sketch built with LSM9DS.h: the LSM9DS1's magnetometer x points against its accelerometer's x
    # (ST LSM9DS1 datasheet pin-1 figure; PX4 DriverFramework's LSM9DS1 driver flips mag x), and the sketch prints
    # each sensor in its own axes.
    "adafruit-lsm9ds1": MotionCalProfile("adafruit-lsm9ds1", "Adafruit_AHRS calibration sketch on an LSM9DS1", 9.8,
                                         mag_axes="-x,-y,-z"),
    # PJRC NXPMotionSense CalibrateSensors: raw FXOS8700 / FXAS21002 counts, 8192 per standard g.
    "nxp": MotionCalProfile("nxp", "PJRC NXPMotionSense CalibrateSensors sketch (Prop Shield)", 9.80665),
}


def motioncal_profile(name: str | None = None, axes: str | None = None) -> MotionCalProfile:
    key = (name or "adafruit").lower()
    if key not in MOTIONCAL_PROFILES:
        raise AddressError(f"Unknown MotionCal board profile {name!r}; known: {', '.join(MOTIONCAL_PROFILES)}.")
    return MOTIONCAL_PROFILES[key].with_axes(axes)
