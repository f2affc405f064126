"""Attitude EKF: roll and pitch from the accelerometer, yaw (the rotation angle) from the gyroscope.

This is eq. (1)-(4) of the paper in the frames of docs/design.md (body FRD, navigation NED). The state is the ZYX
Euler angles x = [roll phi, pitch theta, yaw psi]. The bias-corrected gyro drives the prediction through the
Euler-angle rates

    f1 = wx + wy sin(phi) tan(theta) + wz cos(phi) tan(theta)      (roll rate)
    f2 = wy cos(phi) - wz sin(phi)                                  (pitch rate)
    f3 = (wy sin(phi) + wz cos(phi)) / cos(theta)                   (yaw rate)

and their Jacobian; the accelerometer's specific force f gives the measured roll and pitch,
theta = asin(f_x / g) (computed as atan2(f_x, hypot(f_y, f_z))) and phi = atan2(-f_y, -f_z).
Yaw is unobservable without a magnetometer: it is the rotation angle relative to the first sample, kept
continuous (a full turn ends near 2 pi, two turns near 4 pi), and it is corrected only through its correlation
with roll and pitch.

Beyond the paper:
- the gyro bias is estimated from still periods (`estimate_still_bias`) and removed before the filter;
- the roll innovation and roll state are wrapped to (-pi, pi]; yaw is returned unwrapped;
- the accelerometer update is de-weighted when |f| differs from gravity (hand acceleration), when the board
  turns fast (centripetal acceleration, gyro/accel timing skew) and when its tilt disagrees with the gyro's
  (Huber weighting of the innovation: sideways hand acceleration), and skipped when |f| is far from gravity;
- noise levels are densities, so the filter behaves the same at any sample rate.

Speed: the filter is written as unrolled scalar float math in a single loop (`_run`). The covariance is kept as
the five entries that matter: the symmetric roll/pitch block (P11, P12, P22) and the yaw cross terms (P13, P23).
The yaw variance P33 never feeds back into any estimate (yaw is not measured and f1, f2 and the measurement do
not depend on yaw), so it is not propagated. Both the batch and the incremental API run the same loop, so they
give identical results.

Limitation: like every ZYX Euler filter it is singular at pitch = +-90 degrees (cos(theta) is clamped away from 0
there); a board held roughly level for a calibration turn stays far from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from magcal.errors import CalibrationRefused, InputDataError

STANDARD_GRAVITY = 9.80665  # m/s^2


class AttitudeInputError(InputDataError):
    """The arrays given to the attitude filter have the wrong shape, non-finite values or non-increasing time."""


class NoStillPeriodError(CalibrationRefused):
    """No still period was found, so the gyro bias cannot be estimated."""


@dataclass(frozen=True)
class FilterSettings:
    """Noise levels and accelerometer gating of the attitude EKF.

    Defaults, and why:
    - gyro_noise 0.01 rad/s/sqrt(Hz) (0.57 deg/s/sqrt(Hz)). Consumer MEMS gyros (MPU-9250, BMI160, LSM6DS)
      have a white noise density of 0.004-0.015 deg/s/sqrt(Hz); the process noise is set far higher to cover
      what the model leaves out, above all the residual x/y bias after a hand-held still estimate (a few
      0.1 deg/s: the hand sways while "still"), then scale-factor error and sample-time jitter. With
      accel_noise below, the roll/pitch time constant (accel_noise / g) / gyro_noise is about 0.5 s: a residual
      bias b leaves a tilt error of only b * 0.5 s, and hand sway above ~1 Hz is still smoothed. (At 1.7 s,
      gyro_noise 0.003, the simulator's hand-held recordings had 1.0-1.7 deg tilt RMS from the residual bias.)
    - accel_noise 0.05 m/s^2/sqrt(Hz). The sensor's own noise is only ~0.003 m/s^2/sqrt(Hz) (300 ug/sqrt(Hz));
      what really disturbs the tilt measurement is hand acceleration (tremor and sway of 0.1-1 m/s^2 at a few
      Hz), so the measurement noise is sized for that: at 100 Hz it is 0.5 m/s^2 per sample, ~3 deg of tilt.
    - accel_tolerance 0.5 m/s^2 and accel_gate 2.0 m/s^2. Acceleration along gravity shows up as |f| != g; the
      measurement variance grows by (||f|-g| / accel_tolerance)^2 and beyond the gate (0.2 g) the sample is not
      used at all. Acceleration across gravity barely changes |f| and is handled by the smoothing above.
    - innovation_gate 2.0 sigma. Acceleration across gravity tilts the measured f instead; it shows as an
      innovation the gyro does not explain. Beyond 2 sigma (of the 2-D innovation) the variance is scaled by
      d / 2 (Huber weighting), so the pull of a disagreeing sample grows only linearly with its size and the
      filter still recovers from a real tilt error. On the simulator with 1 cm hand sway this cut the tilt RMS
      by 10-25 % against no gating.
    - rate_tolerance 1.0 rad/s (57 deg/s). The measurement variance also grows by (|w| / rate_tolerance)^2:
      fast turns add centripetal acceleration (the sensor is rarely on the rotation axis) and any time skew
      between gyro and accelerometer samples. A slow calibration turn (10-40 deg/s) is hardly affected.
    - gravity: the magnitude |f| of a still board. None (default) lets the batch API measure it on the still
      samples, which also absorbs a small accelerometer scale error; otherwise STANDARD_GRAVITY is used.
    """

    gyro_noise: float = 0.01  # rad/s/sqrt(Hz)
    accel_noise: float = 0.05  # m/s^2/sqrt(Hz)
    accel_tolerance: float = 0.5  # m/s^2
    accel_gate: float = 2.0  # m/s^2
    rate_tolerance: float = 1.0  # rad/s
    innovation_gate: float = 2.0  # sigma
    gravity: float | None = None  # m/s^2; None: measured on the still samples (batch), else STANDARD_GRAVITY
    initial_tilt_std: float = math.radians(2.0)  # rad, roll/pitch uncertainty of the first accel sample

    def __post_init__(self):
        for name in ("gyro_noise", "accel_noise", "accel_tolerance", "accel_gate", "rate_tolerance",
                     "innovation_gate", "gravity", "initial_tilt_std"):
            value = getattr(self, name)
            if name == "gravity" and value is None:
                continue
            if not (isinstance(value, (int, float)) and value > 0 and not math.isnan(value)):
                raise AttitudeInputError(f"FilterSettings.{name} must be a positive number, got {value!r}.")

    @property
    def effective_gravity(self) -> float:
        return STANDARD_GRAVITY if self.gravity is None else float(self.gravity)

    @classmethod
    def ungated(cls, **overrides) -> "FilterSettings":
        """The same filter with every accelerometer gate and de-weighting switched off (for comparison)."""
        values = dict(accel_tolerance=math.inf, accel_gate=math.inf, rate_tolerance=math.inf, innovation_gate=math.inf)
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True)
class StillBias:
    """The result of `estimate_still_bias`."""

    bias: np.ndarray  # (3,) rad/s: mean gyro over the still samples, x/y net of the tilt change seen by accel
    still: np.ndarray  # (N,) bool, samples whose surrounding window is still
    gravity: float  # m/s^2, mean |accel| over the still samples

    @property
    def n_still(self) -> int:
        return int(np.count_nonzero(self.still))


@dataclass
class AttitudeTrack:
    """Roll, pitch and yaw of a recording, radians. Yaw is continuous and 0 at the first sample."""

    t: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    gyro_bias: np.ndarray  # (3,) rad/s, the bias removed from the gyro
    gravity: float  # m/s^2, the gravity magnitude the filter compared |f| against
    still: np.ndarray | None = None  # (N,) bool, the still mask when the bias came from estimate_still_bias
    accel_rejected: int = 0  # samples whose accelerometer update was skipped by the gate
    settings: FilterSettings = field(default_factory=FilterSettings)

    def __len__(self):
        return len(self.t)


# ---------------------------------------------------------------------------------------------------------------
# Input checking


def _as_vectors(name: str, values, n: int | None = None) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise AttitudeInputError(f"{name} must have shape (N, 3), got {a.shape}.")
    if n is not None and a.shape[0] != n:
        raise AttitudeInputError(f"{name} has {a.shape[0]} rows but t has {n}.")
    if not np.all(np.isfinite(a)):
        row = int(np.argmin(np.isfinite(a).all(axis=1)))
        raise AttitudeInputError(f"{name} contains NaN or infinite values (row {row}).")
    return a


def _as_times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise AttitudeInputError(f"t must be a non-empty 1-D array of times, got shape {t.shape}.")
    if not np.all(np.isfinite(t)):
        raise AttitudeInputError("t contains NaN or infinite values.")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        k = int(np.argmin(np.diff(t) > 0)) + 1
        raise AttitudeInputError(f"t must increase strictly, but t[{k}] = {t[k]} follows t[{k - 1}] = {t[k - 1]}.")
    return t


def _as_vector3(name: str, value) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise AttitudeInputError(f"{name} must be three finite numbers, got {value!r}.")
    return v


# ---------------------------------------------------------------------------------------------------------------
# Still periods and gyro bias


def _window_stats(x: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of each column over the centred window [i-half, i+half] (shrunk at the ends)."""
    n = len(x)
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, 0)])
    c2 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, 0)])
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    m = (hi - lo)[:, None]
    mean = (c1[hi] - c1[lo]) / m
    var = (c2[hi] - c2[lo]) / m - mean * mean
    return mean, np.sqrt(np.maximum(var, 0.0))


def _erode(mask: np.ndarray, n: int) -> np.ndarray:
    """Shrink every True run by n samples at each end that borders a False sample (the array ends don't count)."""
    if n <= 0 or mask.all() or not mask.any():
        return mask
    # distance to the nearest False sample, forwards and backwards, via the index of the last False seen
    idx = np.arange(len(mask))
    last_false = np.maximum.accumulate(np.where(~mask, idx, -len(mask) - n - 1))
    next_false = np.minimum.accumulate(np.where(~mask, idx, 2 * len(mask) + n + 1)[::-1])[::-1]
    return mask & (idx - last_false > n) & (next_false - idx > n)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of every run of True samples."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


@dataclass(frozen=True)
class StillLimits:
    """When a board counts as still, for the batch detector here and the session's streaming one
    (magcal.session.stillness), so that a spell the session accepts is one the fits use too. Why these values:
    `estimate_still_bias`."""

    window_s: float = 1.0              # the test looks at this much data
    rate_max: float = 0.1              # rad/s, mean rate on every axis over the window
    gyro_std_max: float = 0.25         # rad/s per axis
    accel_std_max: float = 0.5         # m/s^2 per axis
    accel_norm_tolerance: float = 1.0  # m/s^2 around standard gravity


def estimate_still_bias(t, gyro, accel, *, limits: StillLimits = StillLimits(), margin=1.0,
                        consensus=0.002) -> StillBias:
    """Find the still samples of a recording and estimate the gyro bias from them.

    A sample is still when, over a `limits.window_s`-second window centred on it, the mean rate on every axis is
    below `rate_max` rad/s, every gyro axis varies by less than `gyro_std_max` rad/s and every accel axis by less
    than `accel_std_max` m/s^2, and |accel| is within `accel_norm_tolerance` m/s^2 of standard gravity. Then:
    - each still run loses `margin` seconds at an end that borders motion: the gentle start and end of a turn
      (rate still under rate_max) would otherwise leak turn rate into the bias;
    - samples whose window mean is an outlier from the median over all still samples (more than 4 robust
      standard deviations and more than `consensus` rad/s away) are dropped: the bias is one constant.

    The bias is the mean gyro over the still samples, except that on the x and y axes the tilt change seen by
    the accelerometer over each still run is taken out: a hand-held board sways by a degree or so while
    "still", and over a 3 s still that sway alone would move the x/y mean by ~0.5 deg/s. Yaw sway has no such
    reference, so the z bias keeps an error of roughly (yaw sway) / (still time).

    Defaults, and why: hand sway (about a degree at under 1 Hz) makes a "still" gyro read up to ~6 deg/s on
    x and y; averaged over a 1 s window that falls to ~2 deg/s, well under rate_max (5.7 deg/s: above the
    zero-rate offset of consumer MEMS gyros, below a deliberate 15-30 deg/s turn). The std limits are loose on
    purpose: they only refuse shaking and fast handling, which the mean-rate test might miss (a simulated hand
    "holding still" shows a gyro spread up to 0.16 rad/s over 1 s; 0.25 keeps every such still period).

    Raises NoStillPeriodError when nothing is still.
    """
    t = _as_times(t)
    gyro = _as_vectors("gyro", gyro, len(t))
    accel = _as_vectors("accel", accel, len(t))
    window = limits.window_s
    if not (window > 0 and margin >= 0):
        raise AttitudeInputError(f"window must be positive and margin non-negative, got {window!r} and {margin!r}.")
    dt = float(np.median(np.diff(t))) if len(t) > 1 else window
    half = max(1, int(round(window / dt / 2)))
    gyro_mean, gyro_std = _window_stats(gyro, half)
    _, accel_std = _window_stats(accel, half)
    still = (
        np.all(np.abs(gyro_mean) < limits.rate_max, axis=1)
        & np.all(gyro_std < limits.gyro_std_max, axis=1)
        & np.all(accel_std < limits.accel_std_max, axis=1)
        & (np.abs(np.linalg.norm(accel, axis=1) - STANDARD_GRAVITY) < limits.accel_norm_tolerance)
    )
    if len(t) < 2 * half + 1:
        still[:] = False  # too short to judge stillness at all
    still = _erode(still, int(round(margin / dt)))
    if still.any():
        centre = np.median(gyro_mean[still], axis=0)
        spread = 1.4826 * np.median(np.abs(gyro_mean[still] - centre), axis=0)
        still &= np.all(np.abs(gyro_mean - centre) < np.maximum(4.0 * spread, consensus), axis=1)
    if not still.any():
        raise NoStillPeriodError(
            "No still period found to estimate the gyro bias: hold the board still for a few seconds at the "
            "start of the recording, or give the gyro bias explicitly (gyro_bias=(0, 0, 0) to skip it)."
        )
    bias = _bias_over_runs(t, gyro, accel, still, max(1, int(round(0.25 / dt))))
    gravity = float(np.linalg.norm(accel[still], axis=1).mean())
    return StillBias(bias=bias, still=still, gravity=gravity)


def _bias_over_runs(t, gyro, accel, still, n_end) -> np.ndarray:
    """Integrated gyro minus the accelerometer's tilt change (x, y only), over all still runs, per second."""
    integral = np.zeros(3)
    duration = 0.0
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for first, last in _runs(still):
        if last - first < 2 * n_end:  # too short to measure a tilt change: plain mean over its samples
            integral += gyro[first:last + 1].sum(axis=0) * step
            duration += (last - first + 1) * step
            continue
        seg_t, seg_g = t[first:last + 1], gyro[first:last + 1]
        integral += np.sum(0.5 * (seg_g[1:] + seg_g[:-1]) * np.diff(seg_t)[:, None], axis=0)
        duration += seg_t[-1] - seg_t[0]
        r0, p0 = _tilt_from_accel(*accel[first:first + n_end].mean(axis=0))
        r1, p1 = _tilt_from_accel(*accel[last + 1 - n_end:last + 1].mean(axis=0))
        # For a board near level and not turning, body x/y rates are the roll/pitch rates.
        integral[0] -= math.remainder(r1 - r0, 2 * math.pi)
        integral[1] -= p1 - p0
    if duration <= 0:
        return gyro[still].mean(axis=0)
    return integral / duration


# ---------------------------------------------------------------------------------------------------------------
# The filter


def _tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """Roll and pitch (rad) of eq. (1) in FRD/NED from the specific force."""
    return math.atan2(-ay, -az), math.atan2(ax, math.hypot(ay, az))


def _run(state: list, s: FilterSettings, bias, dts, gx, gy, gz, ax, ay, az, out_r, out_p, out_y) -> int:
    """Run the EKF over the samples in place on `state`; append roll, pitch, yaw to the output lists.

    state = [roll, pitch, yaw, P11, P12, P13, P22, P23] (1 = roll, 2 = pitch, 3 = yaw). Returns the number of
    samples whose accelerometer update the gate skipped. Everything inside the loop is scalar float math on
    locals: this is the hot path (see the module docstring).
    """
    sin, cos, atan2, sqrt = math.sin, math.cos, math.atan2, math.sqrt
    pi, two_pi = math.pi, 2.0 * math.pi
    bx, by, bz = float(bias[0]), float(bias[1]), float(bias[2])
    q = s.gyro_noise * s.gyro_noise  # rad^2/s per unit time
    g = s.effective_gravity
    r_density = (s.accel_noise / g) ** 2  # rad^2*s: tilt measurement variance times dt
    inv_atol2 = 1.0 / (s.accel_tolerance * s.accel_tolerance)
    inv_rtol2 = 1.0 / (s.rate_tolerance * s.rate_tolerance)
    gate = s.accel_gate
    huber2 = s.innovation_gate * s.innovation_gate
    min_cos = 1e-6

    r, p, y, P11, P12, P13, P22, P23 = state
    rejected = 0
    append_r, append_p, append_y = out_r.append, out_p.append, out_y.append
    for dt, wx, wy, wz, fx, fy, fz in zip(dts, gx, gy, gz, ax, ay, az):
        wx -= bx
        wy -= by
        wz -= bz

        # --- predict: x += dt * f(w, x); P = F P F^T + Q with F = I + dt * df/dx
        sr = sin(r)
        cr = cos(r)
        sp = sin(p)
        cp = cos(p)
        if -min_cos < cp < min_cos:
            cp = min_cos if cp >= 0.0 else -min_cos
        secp = 1.0 / cp
        tp = sp * secp
        u = wy * sr + wz * cr  # appears in f1 and f3
        v = wy * cr - wz * sr  # = f2
        # Jacobian entries of F (the yaw column of F is [0, 0, 1]; F22 = 1)
        a = 1.0 + dt * v * tp  # F11
        b = dt * u * secp * secp  # F12
        c = -dt * u  # F21
        d = dt * v * secp  # F31
        e = dt * u * tp * secp  # F32
        r += dt * (wx + u * tp)
        p += dt * v
        y += dt * u * secp
        M11 = a * P11 + b * P12
        M12 = a * P12 + b * P22
        M13 = a * P13 + b * P23
        M21 = c * P11 + P12
        M22 = c * P12 + P22
        M23 = c * P13 + P23
        qdt = q * dt
        P11 = M11 * a + M12 * b + qdt
        P12 = M11 * c + M12
        P22 = M21 * c + M22 + qdt
        P13 = M11 * d + M12 * e + M13
        P23 = M21 * d + M22 * e + M23

        # --- update with the accelerometer's roll and pitch, de-weighted or skipped under acceleration
        norm = sqrt(fx * fx + fy * fy + fz * fz)
        dev = norm - g
        if dev < 0.0:
            dev = -dev
        if dev > gate:
            rejected += 1
        else:
            R = r_density / dt * (1.0 + dev * dev * inv_atol2 + (wx * wx + wy * wy + wz * wz) * inv_rtol2)
            n1 = atan2(-fy, -fz) - r
            if n1 > pi:
                n1 -= two_pi
            elif n1 <= -pi:
                n1 += two_pi
            n2 = atan2(fx, sqrt(fy * fy + fz * fz)) - p
            S11 = P11 + R
            S22 = P22 + R
            inv_det = 1.0 / (S11 * S22 - P12 * P12)
            # Huber weighting: an innovation beyond `huber` sigmas (the accelerometer disagrees with the gyro,
            # i.e. the hand accelerates sideways) gets its variance scaled so its pull grows only linearly.
            d2 = (S22 * n1 * n1 - 2.0 * P12 * n1 * n2 + S11 * n2 * n2) * inv_det
            if d2 > huber2:
                R *= sqrt(d2 / huber2)
                S11 = P11 + R
                S22 = P22 + R
                inv_det = 1.0 / (S11 * S22 - P12 * P12)
            i11 = S22 * inv_det
            i12 = -P12 * inv_det
            i22 = S11 * inv_det
            K11 = P11 * i11 + P12 * i12
            K12 = P11 * i12 + P12 * i22
            K21 = P12 * i11 + P22 * i12
            K22 = P12 * i12 + P22 * i22
            K31 = P13 * i11 + P23 * i12
            K32 = P13 * i12 + P23 * i22
            r += K11 * n1 + K12 * n2
            p += K21 * n1 + K22 * n2
            y += K31 * n1 + K32 * n2
            # P = (I - K H) P, H = [I2 0]; P33 is not kept (see the module docstring)
            P11, P12, P22, P13, P23 = (
                P11 - (K11 * P11 + K12 * P12),
                P12 - (K11 * P12 + K12 * P22),
                P22 - (K21 * P12 + K22 * P22),
                P13 - (K11 * P13 + K12 * P23),
                P23 - (K21 * P13 + K22 * P23),
            )
            if r > pi:
                r -= two_pi
            elif r <= -pi:
                r += two_pi

        append_r(r)
        append_p(p)
        append_y(y)

    state[:] = [r, p, y, P11, P12, P13, P22, P23]
    return rejected


class AttitudeEKF:
    """The attitude EKF for live use: feed it one sample at a time.

    ekf = AttitudeEKF(gyro_bias=bias, initial_accel=first_accel)
    roll, pitch, yaw = ekf.update(dt, gyro_xyz, accel_xyz)

    Without `initial_accel` the first `update` only initialises roll and pitch from its accel sample (its dt
    and gyro are not used) and returns yaw 0. Yaw is the rotation angle since initialisation, continuous.
    """

    def __init__(self, gyro_bias=(0.0, 0.0, 0.0), initial_accel=None, settings: FilterSettings | None = None):
        self.settings = settings if settings is not None else FilterSettings()
        if not isinstance(self.settings, FilterSettings):
            raise AttitudeInputError(f"settings must be a FilterSettings, got {type(self.settings).__name__}.")
        self.gyro_bias = _as_vector3("gyro_bias", gyro_bias)
        self._bias = tuple(float(b) for b in self.gyro_bias)
        self._state: list | None = None
        self.accel_rejected = 0
        if initial_accel is not None:
            self.reset(initial_accel)

    def reset(self, accel) -> None:
        """Start again: roll and pitch from this accel sample, yaw 0, covariance at its initial value."""
        fx, fy, fz = _as_vector3("initial_accel", accel)
        if math.sqrt(fx * fx + fy * fy + fz * fz) < 1e-3 * self.settings.effective_gravity:
            raise AttitudeInputError("initial_accel is zero, so it gives no direction of gravity.")
        roll, pitch = _tilt_from_accel(fx, fy, fz)
        var = self.settings.initial_tilt_std ** 2
        self._state = [roll, pitch, 0.0, var, 0.0, 0.0, var, 0.0]

    @property
    def initialised(self) -> bool:
        return self._state is not None

    @property
    def attitude(self) -> tuple[float, float, float]:
        """The current (roll, pitch, yaw) in radians."""
        if self._state is None:
            raise AttitudeInputError("The filter has no attitude yet: give initial_accel or call update first.")
        return self._state[0], self._state[1], self._state[2]

    @property
    def tilt_std(self) -> tuple[float, float]:
        """The filter's own 1-sigma uncertainty of roll and pitch, radians."""
        if self._state is None:
            raise AttitudeInputError("The filter has no attitude yet: give initial_accel or call update first.")
        return math.sqrt(self._state[3]), math.sqrt(self._state[6])

    def update(self, dt: float, gyro_xyz, accel_xyz) -> tuple[float, float, float]:
        """Advance by dt seconds with this gyro (rad/s) and accel (m/s^2) sample; return (roll, pitch, yaw)."""
        if self._state is None:
            self.reset(accel_xyz)
            return self.attitude
        dt = float(dt)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise AttitudeInputError(f"dt must be a positive number of seconds, got {dt!r}.")
        wx, wy, wz = _as_vector3("gyro_xyz", gyro_xyz)
        fx, fy, fz = _as_vector3("accel_xyz", accel_xyz)
        out_r, out_p, out_y = [], [], []
        self.accel_rejected += _run(self._state, self.settings, self._bias, (dt,), (wx,), (wy,), (wz,),
                                    (fx,), (fy,), (fz,), out_r, out_p, out_y)
        return out_r[0], out_p[0], out_y[0]


def track_attitude(t, accel, gyro, gyro_bias=None, settings: FilterSettings | None = None) -> AttitudeTrack:
    """Run the attitude EKF over a whole recording: arrays (N,), (N, 3), (N, 3) -> AttitudeTrack.

    gyro_bias None (the default) estimates the bias from the recording's still samples (`estimate_still_bias`)
    and measures gravity on them too; give a bias (rad/s) to use it instead, (0, 0, 0) to skip bias handling.
    The filter starts from the first accel sample with yaw 0; sample k is integrated over t[k] - t[k-1].
    """
    t = _as_times(t)
    accel = _as_vectors("accel", accel, len(t))
    gyro = _as_vectors("gyro", gyro, len(t))
    settings = settings if settings is not None else FilterSettings()
    still = None
    if gyro_bias is None:
        found = estimate_still_bias(t, gyro, accel)
        bias, still = found.bias, found.still
        if settings.gravity is None:
            settings = replace(settings, gravity=found.gravity)
    else:
        bias = _as_vector3("gyro_bias", gyro_bias)

    ekf = AttitudeEKF(gyro_bias=bias, initial_accel=accel[0], settings=settings)
    out_r, out_p, out_y = [ekf.attitude[0]], [ekf.attitude[1]], [ekf.attitude[2]]
    rejected = _run(ekf._state, settings, ekf._bias, np.diff(t).tolist(),
                    *gyro[1:].T.tolist(), *accel[1:].T.tolist(), out_r, out_p, out_y)
    return AttitudeTrack(t=t, roll=np.array(out_r), pitch=np.array(out_p), yaw=np.array(out_y),
                         gyro_bias=np.array(bias, dtype=float), gravity=settings.effective_gravity, still=still,
                         accel_rejected=rejected, settings=settings)

