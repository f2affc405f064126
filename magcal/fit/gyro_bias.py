"""The gyro bias of a recording, with or without a still period.

A still period measures the bias directly (`magcal.ekf.estimate_still_bias`), and is used when there is one. Real
recordings often have none (a phone walked with a person, a board picked up and turned at once), so without one
the bias comes from the consistency of the gyro with the magnetometer over the whole motion:

    model: h_k = psi0 + yaw_k - (b_y C_y(k) + b_z C_z(k)) + e_k

h_k is the tilt-compensated heading of a magnetometer-only calibration (which needs no gyro), yaw_k the attitude
filter's yaw integrated with zero bias, C_y, C_z the running integrals of sin(roll)/cos(pitch) and
cos(roll)/cos(pitch) (how a body-frame bias b enters the ZYX yaw rate, (w_y sin phi + w_z cos phi) / cos theta),
and e_k the heading error of that calibration plus room disturbances. e_k does not grow with time and the bias
term does, so a robust straight-line-like regression over the whole recording separates them: the long baseline
makes the bias precise even though each heading is off by degrees. The x bias does not enter the yaw and is left
at 0 (the accelerometer corrects the roll and pitch it would disturb). Readings tilted past MAX_TILT_DEG are left
out of the regression: the ZYX heading is ill-defined near pitch 90 deg, and the tilt errors of fast
hand-held motion leak into it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.ekf import NoStillPeriodError, estimate_still_bias, track_attitude

MAX_TILT_DEG = 45.0  # past this, hand-held tilt errors of a few degrees move the heading by more than the drift
PRIOR_BIAS = 0.02  # rad/s (1.1 deg/s, the size of a consumer MEMS gyro's zero-rate offset after factory trim):
#   a ridge that settles what the motion cannot tell (b_y needs the board rolled, which hand-held motion rarely is)
CAUCHY_SCALE = 2.5  # robust scale in units of the residuals' robust spread: disturbed stretches stop pulling
MIN_READINGS = 50


@dataclass
class BiasEstimate:
    bias: np.ndarray  # (3,) rad/s
    source: str  # "still", "consistency", "given" or "zero"
    detail: str  # one phrase for the user

    def summary(self) -> dict:
        return {"gyro_bias_dps": [round(float(np.degrees(b)), 4) for b in self.bias], "gyro_bias_source": self.source,
                "gyro_bias_detail": self.detail}


def parse_gyro_bias(text: str | None):
    """The `--gyro-bias` option: None or 'auto' (estimate), 'zero', or 'X,Y,Z' in rad/s."""
    from magcal.errors import UsageError

    if text is None or text.strip().lower() == "auto":
        return None
    if text.strip().lower() == "zero":
        return np.zeros(3)
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise UsageError(f"--gyro-bias {text!r} is not X,Y,Z in rad/s (three numbers), 'zero' or 'auto'.")
    return values


def estimate_gyro_bias(rec, given=None) -> BiasEstimate:
    """The bias to remove from this recording's gyro: `given` (rad/s) if set, else from a still, else from the
    gyro/magnetometer consistency, else zero (saying so)."""
    if given is not None:
        given = np.asarray(given, dtype=float)
        return BiasEstimate(given, "zero" if not given.any() else "given", "as given")
    try:
        found = estimate_still_bias(rec.t, rec.gyro, rec.accel)
        return BiasEstimate(found.bias, "still", f"from {found.n_still} still samples")
    except NoStillPeriodError:
        pass
    rows = np.flatnonzero(rec.has_mag)
    if rows.size < MIN_READINGS:
        return BiasEstimate(np.zeros(3), "zero", "no still period and too few magnetometer readings; bias taken as 0")
    track = track_attitude(rec.t, rec.accel, rec.gyro, gyro_bias=np.zeros(3))
    heading = _magnetometer_only_heading(rec.mag[rows], track.roll[rows], track.pitch[rows])
    if heading is None:
        return BiasEstimate(np.zeros(3), "zero", "no still period and no magnetometer-only fit; bias taken as 0")
    bias = bias_from_headings(rec.t, track.roll, track.pitch, track.yaw, rows, heading)
    return BiasEstimate(bias, "consistency", "from the gyro's agreement with the magnetometer over the motion")


def _magnetometer_only_heading(mag, roll, pitch):
    """Tilt-compensated heading (deg) from an ellipsoid fit, or the horizontal ellipse on a flat turn."""
    from magcal.fit.ellipsoid import MIN_SPREAD_RATIO, QuadricFitError, fit_quadric, flat_turn_fit, spread_ratio
    from magcal.fit.common import heading_tilt

    weight = np.ones(len(mag))
    try:
        if spread_ratio(mag) >= MIN_SPREAD_RATIO:
            hard, soft = fit_quadric(mag, weight)
        else:
            hard, soft = flat_turn_fit(mag, weight)
    except (QuadricFitError, ValueError, np.linalg.LinAlgError):
        return None
    return heading_tilt((mag - hard) @ soft.T, roll, pitch)


def yaw_bias_integrals(t, roll, pitch) -> tuple[np.ndarray, np.ndarray]:
    """C_y, C_z: running integrals (s) of how a unit body y / z bias enters the ZYX yaw, sample k over t[k]-t[k-1]."""
    dt = np.diff(t, prepend=t[0])
    cos_pitch = np.maximum(np.cos(pitch), 1e-3)  # the EKF's own clamp near pitch 90 deg
    return np.cumsum(np.sin(roll) / cos_pitch * dt), np.cumsum(np.cos(roll) / cos_pitch * dt)


def bias_from_headings(t, roll, pitch, yaw, rows, heading_deg) -> np.ndarray:
    """(0, b_y, b_z) rad/s from the regression in the module docstring (robust, Cauchy weights by IRLS)."""
    c_y, c_z = yaw_bias_integrals(t, roll, pitch)
    keep = (np.abs(np.degrees(pitch[rows])) < MAX_TILT_DEG) & (np.abs(np.degrees(roll[rows])) < MAX_TILT_DEG)
    if keep.sum() < MIN_READINGS:
        return np.zeros(3)
    r = rows[keep]
    e = np.unwrap(np.radians(heading_deg[keep]) - yaw[r])
    design = np.column_stack([np.ones(len(r)), -c_y[r], -c_z[r]])
    weight = np.ones(len(r))
    ridge = np.diag([0.0, 1.0, 1.0]) / PRIOR_BIAS**2
    coef = np.zeros(3)
    for _ in range(8):
        resid = e - design @ coef
        scale = max(1.4826 * np.median(np.abs(resid - np.median(resid))), np.radians(0.5))
        if _ > 0:
            weight = 1.0 / (1.0 + (resid / (CAUCHY_SCALE * scale)) ** 2)
        noise_var = scale**2
        a = design.T @ (design * weight[:, None]) / noise_var + ridge
        coef = np.linalg.solve(a, design.T @ (weight * e) / noise_var)
    return np.array([0.0, coef[1], coef[2]])
