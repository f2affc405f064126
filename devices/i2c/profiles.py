"""Which chips make a board, where they sit, and how their axes map to the body frame (FRD).

A profile has a *mount* (IMU chip axes -> body) and the magnetometer's axes relative to the IMU chip's axes.
The latter is fixed by the package for 9-axis parts; for two separate chips it is the board's layout.
  MPU-9250: AK8963 x = accel y, y = accel x, z = -accel z (product specification, "orientation of axes").
  ICM-20948: AK09916 x = accel x, y = -accel y, z = -accel z (datasheet figure; InvenSense's DMP compass matrix).
  BNO055: all three sensors already share one frame.
  LIS3MDL next to an LSM6DS: parallel axes (Adafruit's LSM6DS + LIS3MDL boards).
  LIS2MDL next to an LSM6DS: x and z parallel, y reversed, a left-handed frame (ST st-mems-ispu
  examples/ism330is_lsm6dso16is/sensor_fusion_9x: accelerometer and gyroscope "ENU", magnetometer "ESU").
The default mount assumes the chip lies component side up with its x axis pointing forward.
"""

from __future__ import annotations

from dataclasses import dataclass

from devices.errors import AddressError

from .akm import AK8963, AK09916
from .axes import CHIP_FACE_UP, IDENTITY, AxisMapError, matmul, parse_axis_map
from .bno055 import BNO055
from .icm20948 import ICM20948
from .lis2mdl import LIS2MDL
from .lis3mdl import LIS3MDL
from .lsm6 import LSM6DS3TRC, LSM6DS33, LSM6DSOX
from .mpu9250 import MPU9250

IMU_CHIPS = {cls.KEY: cls for cls in (MPU9250, ICM20948, BNO055, LSM6DSOX, LSM6DS33, LSM6DS3TRC)}
MAG_CHIPS = {cls.KEY: cls for cls in (AK8963, AK09916, LIS3MDL, LIS2MDL)}
# IMU key -> (built-in magnetometer key, magnetometer axes in the IMU chip's axes)
BUILT_IN_MAG = {
    "mpu9250": ("ak8963", "x=y,y=x,z=-z"),
    "icm20948": ("ak09916", "x=x,y=-y,z=-z"),
    "bno055": ("bno055", "x=x,y=y,z=z"),
}
SEPARATE_MAGS = ("lis3mdl", "lis2mdl")   # looked for next to an IMU without a built-in magnetometer
# separate magnetometer key -> its axes in the IMU chip's axes (may mirror)
SEPARATE_MAG_AXES = {"lis3mdl": "x=x,y=y,z=z", "lis2mdl": "x=x,y=-y,z=z"}


@dataclass(frozen=True)
class BoardProfile:
    """Axis matrices (body = M @ chip) for the IMU chip and the magnetometer chip."""

    imu: tuple
    mag: tuple

    @classmethod
    def default(cls, imu_key, mag_key):
        mount = parse_axis_map(CHIP_FACE_UP)
        if imu_key in BUILT_IN_MAG:
            relative = parse_axis_map(BUILT_IN_MAG[imu_key][1])
        elif mag_key in SEPARATE_MAG_AXES:
            relative = parse_axis_map(SEPARATE_MAG_AXES[mag_key], proper=False)
        else:
            relative = IDENTITY
        return cls(imu=mount, mag=matmul(mount, relative))

    @classmethod
    def build(cls, imu_key, mag_key, override=None):
        """The default profile, or one overridden by the user.

        override: None; an axis map (string or 3x3) for the IMU chip (the magnetometer follows, keeping its
        fixed relation to the IMU chip); a dict {"imu": map, "mag": map} giving either or both explicitly,
        also written as one string "imu:x=-y,y=x,z=z;mag:x=x,y=y,z=z"; or a BoardProfile.
        """
        base = cls.default(imu_key, mag_key)
        if override is None:
            return base
        if isinstance(override, str) and ":" in override:
            override = _split_profile_string(override)
        if isinstance(override, BoardProfile):
            return override
        if isinstance(override, dict):
            unknown = set(override) - {"imu", "mag"}
            if unknown:
                raise AxisMapError(f"Profile keys must be 'imu' and/or 'mag', got {sorted(unknown)}.")
            imu = parse_axis_map(override["imu"]) if "imu" in override else base.imu
            if "mag" in override:
                return cls(imu=imu, mag=parse_axis_map(override["mag"], proper=False))
            return cls(imu=imu, mag=matmul(imu, _relative(base)))
        mount = parse_axis_map(override)
        return cls(imu=mount, mag=matmul(mount, _relative(base)))


def _split_profile_string(text):
    parts = {}
    for part in text.split(";"):
        key, sep, value = part.strip().partition(":")
        if not sep or key.strip().lower() not in ("imu", "mag") or key.strip().lower() in parts:
            raise AxisMapError(f"Profile {text!r} is not of the form 'imu:x=..,y=..,z=..;mag:x=..,y=..,z=..'.")
        parts[key.strip().lower()] = value
    return parts


def _relative(profile):
    """Magnetometer axes in the IMU chip's axes: imu^T @ mag."""
    imu_t = tuple(tuple(profile.imu[j][i] for j in range(3)) for i in range(3))
    return matmul(imu_t, profile.mag)


def parse_chip(chip):
    """(imu key, mag key or None) from "mpu9250", "lsm6dsox+lis3mdl", ...; raises AddressError."""
    text = chip.strip().lower().replace("-", "").replace("_", "")
    imu_key, _, mag_key = text.partition("+")
    if imu_key in MAG_CHIPS and not mag_key:
        raise AddressError(
            f"{MAG_CHIPS[imu_key].NAME} is a magnetometer only; a calibration needs an accelerometer and a "
            f"gyroscope too: name the board's IMU chip, e.g. chip=lsm6dsox+{imu_key}."
        )
    if imu_key not in IMU_CHIPS:
        raise AddressError(f"Unknown I2C chip {chip!r}; known: {', '.join(known_chip_names())}.")
    if imu_key in BUILT_IN_MAG:
        built_in = BUILT_IN_MAG[imu_key][0]
        if mag_key and mag_key != built_in:
            raise AddressError(f"{IMU_CHIPS[imu_key].NAME} has its own magnetometer; use chip={imu_key}.")
        return imu_key, built_in
    if mag_key and mag_key not in SEPARATE_MAGS:
        raise AddressError(f"Unknown magnetometer {mag_key!r} in chip {chip!r}; known: {', '.join(SEPARATE_MAGS)}.")
    return imu_key, (mag_key or None)


def known_chip_names():
    names = [key for key in IMU_CHIPS if key in BUILT_IN_MAG]
    names += [f"{imu}+{mag}" for imu in IMU_CHIPS if imu not in BUILT_IN_MAG for mag in SEPARATE_MAGS]
    return names
