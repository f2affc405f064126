"""Checks every log reader makes on what it read, before anything is fitted.

A normalising driver: some magnetometer drivers publish the field scaled to a fixed length (exactly 1, or exactly
100 µT, as some ROS drivers do for "direction only" use). Such readings have lost the one thing a calibration
fits, the distortion of the sphere's radius with direction, so a fit of them is meaningless however well it
converges. A real magnetometer's magnitude varies with direction by its uncorrected hard and soft iron (percent
level before calibration) and by its noise (at least one LSB: 1e-3 of the Earth's field for the common MEMS
chips, and more than 1e-6 for the best fluxgates); float32 normalisation leaves about 1e-7. So a relative spread
below MIN_RELATIVE_SPREAD over many readings can only come from a driver that normalises.
"""

from __future__ import annotations

import numpy as np

from magcal.errors import CalibrationRefused, RecordingError

MIN_RELATIVE_SPREAD = 1e-5
MIN_READINGS = 20  # fewer readings than this cannot tell a normalising driver from a still one


def check_field_magnitude(path, mag_uT, metadata: dict, allow: bool, topic: str = "the magnetometer") -> None:
    """Refuse readings of one constant magnitude (a normalising driver), or with `allow` (the command's --force)
    keep them and say so in `metadata["warning"]`; NaN rows are ignored."""
    mag = np.asarray(mag_uT, float)
    mag = mag[np.isfinite(mag).all(axis=1)]
    if len(mag) < MIN_READINGS:
        return
    norm = np.linalg.norm(mag, axis=1)
    median = float(np.median(norm))
    if median <= 0:
        spread = 0.0
    else:
        spread = float(np.percentile(norm, 99) - np.percentile(norm, 1)) / median
    if spread >= MIN_RELATIVE_SPREAD:
        return
    problem = (f"{topic} has one constant magnitude ({median:.6g} µT on all {len(mag)} readings, spread "
               f"{spread:.1e}): its driver normalises the field, which erases what a calibration fits")
    if not allow:
        raise CalibrationRefused(f"{path}: {problem}; record the driver's raw (unnormalised) field, or pass "
                                 "--force to fit it anyway.")
    metadata["warning"] = f"{problem}; fitted only because of --force"


# The attitude filter integrates the gyro between samples, knowing the rate only at each sample instant: where the
# rate changes between two samples (a turn starting, stopping, a gust), up to half the rotation of that interval
# is misplaced. A calibration aims at headings good to a degree or two, so the rotation per IMU sample at the
# rates the log itself turns at must stay within MAX_STEP_DEG (a misplacement of at most half that).
MAX_STEP_DEG = 5.0
TURN_PERCENTILE = 95  # "the rates the log turns at": what 95 % of its samples stay within


def check_imu_rate(path, fields: dict) -> None:
    """Refuse a log whose IMU is sampled too slowly for its own turn rates to be integrated (see MAX_STEP_DEG)."""
    t = np.asarray(fields["t"])
    if len(t) < 3:
        raise RecordingError(path, None, f"has only {len(t)} IMU sample(s); a calibration needs a turn recorded")
    problem = imu_rate_problem(t, fields["gyro"])
    if problem:
        raise CalibrationRefused(f"{path}: {problem}.")


def imu_rate_problem(t, gyro) -> str | None:
    """Why an IMU at these times is too slow for its own turn rates, or None when it is fast enough."""
    t, gyro = np.asarray(t), np.asarray(gyro)
    if len(t) < 2:
        return None
    rate_hz = 1.0 / float(np.median(np.diff(t)))
    turn = float(np.degrees(np.percentile(np.linalg.norm(gyro, axis=1), TURN_PERCENTILE)))
    step = turn / rate_hz
    if step <= MAX_STEP_DEG:
        return None
    return (f"has its IMU at {rate_hz:.3g} Hz, too slow to fit: it turns at up to {turn:.0f} °/s "
            f"({TURN_PERCENTILE}th percentile), which is {step:.0f}° per sample, and the gyro must be integrated "
            f"across each turn to within {MAX_STEP_DEG:g}° a sample: that needs {turn / MAX_STEP_DEG:.0f} Hz or more "
            "(for a telemetry log, raise the sensor stream rate, e.g. ArduPilot's SRn_RAW_SENS, or fit the "
            "vehicle's onboard log)")
