"""The heading filter's settings (noise levels, gates and their reasons) and the track it returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class HeadingSettings:
    """Noise levels and gates of the heading filter, and why.

    drift_noise 0.003 rad/sqrt(s): how fast the gyro frame may wander (residual bias, angle random walk, scale
        error during turns). Together with the measurement noise it sets the smoothing time scale:
        sqrt(R dt) / drift ≈ a few seconds for the accelerometer, long enough to average out hand accelerations.
    accel_noise 0.6 m/s^2 per sample: hand acceleration (tremor, sway) as seen on the specific force.
    accel_tolerance 0.5 m/s^2, accel_gate 3.0 m/s^2: the accelerometer variance grows with (||f| - g| / tol)^2
        and beyond the gate the sample is not used.
    rate_tolerance 0.75 rad/s: the accelerometer variance also grows with (|w| / tol)^2 (centripetal
        acceleration, gyro/accel time skew in fast turns; hand-held turns reach several rad/s).
    mag_noise 0.8 µT per sample; mag_rate_tolerance 1.0 rad/s: what is left of the magnetometer's lag after
        `mag_delay_s`, and its timing jitter, matter only in fast turns, so the variance grows with (|w| / tol)^2.
    field_tolerance 0.06 (6 % of the field) and dip_tolerance_deg 4: how far the recording's own steady field may
        be from the calibration's saved one and still be the same field (the Earth's field changes far less than
        that within a town; a calibration carried to another room or city usually differs by more).
    disturbance_margin_s 1.0: a disturbance lasts (a magnet, a steel tool, a desk passed by), so its error is
        taken to be the same error for ±1 s: its variance counts once per 2 s of readings, not once per reading.
    max_disturbance_deg 30: a reading whose field deviation alone could turn the heading by more than 30° is not
        used at all (the small-angle error model behind the weights no longer holds there).
    orientation_error_deg 15: the calibration's residual error depends on the board's orientation; it is
        modelled as changing over about 15° of turning (the residual of a hard/soft-iron fit varies with the
        first and second harmonics of the direction, so it decorrelates within a fraction of a radian).
    mag_delay_s None: how much the magnetometer lags the gyro. None measures it on the recording: the delay
        that makes the field, turned into the gyro frame, steadiest during rotation (BROAD: ~+10 ms).
    level_tilt_deg 12: how far from level a "2d" calibration's samples are still used.
    refine_gyro True, refine_passes 10, refine_segment_s 10, max_bias_change 0.01 rad/s, max_scale_error 5 %,
        gyro_scale_sigma 2 %: after a first pass, the residual gyro bias and scale error are estimated from how
        gravity and north drift in the gyro frame (`gyro_correction`) and the filter runs again. The model is
        linear only for small drift, so the first pass uses 10 s segments, later ones the whole recording, and
        each pass changes the bias by at most 0.01 rad/s (a damped Gauss-Newton iteration; ten passes reach
        0.1 rad/s, beyond any MEMS gyro's turn-on bias after its own calibration). The 2 % prior is on the whole
        scale error, not on each pass's step.
    error_correlation_s 1.0: how long the errors the gyro refinement sees last (hand accelerations, the
        calibration's orientation-dependent error, the magnetometer's residual lag): a reading counts as
        dt / 1 s of an independent one there, so a second of readings is one piece of evidence.
    steady_s 2, steady_sigma 4, steady_turn_deg 30, new_field_s 5: learning the local field (`reference_field`):
        a field counts as steady when it stays within 4 robust sigma over 2 s while the board turns 30° or more,
        and a new one is taken up after 5 s of that (vqf's magNewFirstTime; vqf waits 20 s after a disturbance).
    find_body_offset True, offset_block_s 1, offset_max_run_s 60, offset_prior_uT 10, offset_false_alarm 0.001:
        a body-fixed offset the calibration does not know (a magnet attached, a stale hard iron) is found from
        the rotation and taken out (`body_offsets`): runs of whole 1 s blocks, at most 60 s (the gyro frame's
        drift over that is negligible); an offset is taken where the readings are more than 1000 times likelier
        with it than without (Bayes factor, offsets a priori within 10 µT a axis: a magnet a few cm away, or a
        phone's hard iron moving), and a new run must pay its way at the same false-alarm rate.
    """

    drift_noise: float = 0.001  # rad/sqrt(s)
    accel_noise: float = 0.6  # m/s^2 per sample
    accel_tolerance: float = 0.5  # m/s^2
    accel_gate: float = 3.0  # m/s^2
    rate_tolerance: float = 0.75  # rad/s
    mag_noise: float = 0.8  # µT per sample
    mag_rate_tolerance: float = 1.0  # rad/s
    field_tolerance: float = 0.06  # fraction of the field
    dip_tolerance_deg: float = 4.0
    disturbance_margin_s: float = 1.0
    max_disturbance_deg: float = 30.0
    orientation_error_deg: float = 15.0
    level_tilt_deg: float = 12.0
    mag_delay_s: float | None = None  # s; None: estimated from the recording
    refine_gyro: bool = True
    refine_passes: int = 10
    refine_segment_s: float = 10.0
    max_bias_change: float = 0.01  # rad/s per pass
    max_scale_error: float = 0.05  # per pass
    gyro_scale_sigma: float = 0.02
    error_correlation_s: float = 1.0  # s
    steady_s: float = 2.0
    steady_sigma: float = 4.0
    steady_turn_deg: float = 30.0
    new_field_s: float = 5.0
    find_body_offset: bool = True
    offset_block_s: float = 1.0  # s
    offset_max_run_s: float = 60.0  # s
    offset_prior_uT: float = 10.0  # µT
    offset_false_alarm: float = 0.001
    gate_magnetometer: bool = True  # False: every reading at the plain noise level (for comparison)

    @classmethod
    def ungated(cls, **overrides) -> "HeadingSettings":
        """The same filter trusting every magnetometer sample alike: no learned field, no disturbance weights."""
        values = dict(gate_magnetometer=False)
        values.update(overrides)
        return cls(**values)


@dataclass
class HeadingTrack:
    """The filter's attitude at every row of the recording. Angles in degrees; heading in [0, 360)."""

    t: np.ndarray  # (N,) s
    heading: np.ndarray  # (N,) deg, clockwise from magnetic north
    roll: np.ndarray  # (N,) deg, ZYX
    pitch: np.ndarray  # (N,) deg, ZYX
    quaternion: np.ndarray  # (N, 4) w, x, y, z: body FRD -> NED
    has_mag: np.ndarray  # (N,) bool: rows with a magnetometer reading
    mag_used: np.ndarray  # (N,) bool: magnetometer rows the filter used (with their weight)
    coasted: np.ndarray  # (N,) bool: magnetometer rows not used, or disturbed (so weighted down): gyro carried
    gyro_bias: np.ndarray  # (3,) rad/s removed from the gyro
    field_uT: float  # the local field strength the filter used (median over the used rows; NaN if none)
    dip_deg: float  # the local dip the filter used (likewise)
    mag_delay_s: float  # s, the magnetometer lag behind the gyro that was taken out
    body_offsets: list = field(default_factory=list)  # OffsetRun: body-fixed offsets found and taken out
    notes: list = field(default_factory=list)

    @property
    def mag_rejected_fraction(self) -> float:
        n = int(self.has_mag.sum())
        return 0.0 if n == 0 else 1.0 - float(self.mag_used.sum()) / n

    @property
    def coasted_fraction(self) -> float:
        """Share of the magnetometer rows through which the gyro carried the heading (disturbed readings)."""
        n = int(self.has_mag.sum())
        return 0.0 if n == 0 else float(self.coasted[self.has_mag].sum()) / n

    @property
    def longest_coast_s(self) -> float:
        """The longest stretch of time without a usable magnetometer reading (s)."""
        good = self.has_mag & ~self.coasted
        if not good.any():
            return float(self.t[-1] - self.t[0])
        tg = self.t[good]
        return float(max(np.max(np.diff(tg), initial=0.0), tg[0] - self.t[0], self.t[-1] - tg[-1]))

