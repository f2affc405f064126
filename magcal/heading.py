"""Heading of a whole recording with a saved Calibration: gyro, accelerometer and calibrated magnetometer fused.

Why not the accelerometer's tilt and the magnetometer alone: a hand that moves the board accelerates it, so the
accelerometer's tilt is off by many degrees, and with a steep field (dip ~70°) every degree of tilt error is up
to ~2.6 degrees of heading error. The gyroscope gets orientation *changes* right over seconds; the accelerometer
and magnetometer get the *absolute* orientation right on average. This module is an offline, acausal
drift-correction filter built on that split (the idea behind VQF's low-pass filtering in an almost-inertial
frame, here as a random-walk Kalman smoother):

1. Integrate the bias-corrected gyro into quaternions q_g(t): body -> "gyro frame", a frame that is fixed in
   space except for the slow drift of the gyro. Quaternions, not Euler angles: the board may point straight up
   or down (pitch ±90°), where ZYX Euler angles are singular, and nothing here needs angles until the end.
2. Rotate every accelerometer sample into the gyro frame. Gravity is a constant vector there, up to the drift;
   hand accelerations are brief and average out. A random-walk Kalman smoother (forward filter plus RTS pass)
   over the whole recording gives the up direction in the gyro frame at every sample. Samples whose |f| is far
   from gravity, or taken during fast turns (centripetal acceleration), get less weight or none.
3. Rotate every calibrated magnetometer sample (deviation curve applied) into the gyro frame and smooth it the
   same way: that is magnetic north in the gyro frame. The local field's strength and dip are learned from the
   recording (`_reference_field`: the calibration's saved values only where the recording agrees with them; a
   new steady field is taken up after a few seconds of turning). A reading that differs from it is not thrown
   away but weighted by a disturbance model: the deviation seen in strength and dip stands for an equal unseen
   one that turns the heading, lasting about a second (`disturbance_margin_s`), so a disturbed stretch of
   readings counts as a few uncertain readings and the gyro carries the heading through it; only readings whose
   deviation could turn the heading by more than 30° are dropped. The calibration's residual error, which
   depends on the orientation, is a second state of the smoother that changes as the board turns
   (`_smooth_with_orientation_error`): a still board's readings then pin the gyro's drift but are not averaged
   as if they were independent. Through a disturbance the smoother bridges from both sides.
4. Build north-east-down in the gyro frame from up and north (TRIAD), and the body attitude in NED at every
   sample from it and q_g(t). Heading, roll and pitch follow.

Two refinements run before step 4. The magnetometer's lag behind the gyro (BROAD: ~10 ms) is measured on the
recording and undone by turning each reading with the gyro (`estimate_mag_delay`). And after a first pass, the
residual gyro bias and scale error are solved from how gravity and north drift in the gyro frame
(`_gyro_correction`, a linear least-squares problem, damped and repeated), and steps 1-3 run again with the
corrected gyro: through a long disturbance the gyro carries the heading, so its errors are what is left. No
still period is needed for this; a still period only sets the starting bias.

Assumptions, in short: the gyro's residual bias and scale error are constant over the recording; the
undisturbed field is fixed in space and changes only in steps (a new place); disturbances are brief compared
with the recording or show in the field's strength or dip; hand accelerations average out over seconds.

Everything except the gyro integration and the scalar smoother recursions is vectorised numpy.

A "2d" calibration (the paper's planar methods) is only valid while the board is near level: its magnetometer
samples are used only while the tilt is small, as a horizontal direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from magcal.calibration import Calibration
from magcal.ekf import NoStillPeriodError, estimate_still_bias
from magcal.errors import UsageError
from magcal.recording import Recording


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
        gravity and north drift in the gyro frame (`_gyro_correction`) and the filter runs again. The model is
        linear only for small drift, so the first pass uses 10 s segments, later ones the whole recording, and
        each pass changes the bias by at most 0.01 rad/s (a damped Gauss-Newton iteration; ten passes reach
        0.1 rad/s, beyond any MEMS gyro's turn-on bias after its own calibration).
    steady_s 2, steady_sigma 4, steady_turn_deg 30, new_field_s 5: learning the local field (`_reference_field`):
        a field counts as steady when it stays within 4 robust sigma over 2 s while the board turns 30° or more,
        and a new one is taken up after 5 s of that (vqf's magNewFirstTime; vqf waits 20 s after a disturbance).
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
    steady_s: float = 2.0
    steady_sigma: float = 4.0
    steady_turn_deg: float = 30.0
    new_field_s: float = 5.0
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


def headings_for(rec: Recording, calibration: Calibration, settings: HeadingSettings | None = None):
    """(t, heading_deg) at every magnetometer row of the recording, from `track_heading`."""
    track = track_heading(rec, calibration, settings)
    rows = track.has_mag
    return track.t[rows], track.heading[rows]


def track_heading(rec: Recording, calibration: Calibration, settings: HeadingSettings | None = None,
                  gyro_bias=None) -> HeadingTrack:
    """Run the heading filter over a whole recording (see the module docstring)."""
    s = settings or HeadingSettings()
    t, gyro, accel = rec.t, rec.gyro, rec.accel
    n = len(t)
    if n < 2:
        raise UsageError(f"{rec.source} has {n} row(s); the heading filter needs at least two.")
    has_mag = rec.has_mag
    if not has_mag.any():
        raise UsageError(f"{rec.source} has no magnetometer readings, so it gives no heading.")
    notes = []

    # --- gyro bias and gravity from the still periods
    if gyro_bias is None:
        try:
            still = estimate_still_bias(t, gyro, accel)
            bias, gravity = still.bias, still.gravity
        except NoStillPeriodError:
            bias, gravity = np.zeros(3), float(np.median(np.linalg.norm(accel, axis=1)))
            notes.append("no still period: the gyro bias starts at zero and is estimated from the motion")
    else:
        bias = np.asarray(gyro_bias, dtype=float)
        gravity = float(np.median(np.linalg.norm(accel, axis=1)))

    def fuse(w, gate=s.gate_magnetometer):
        """Steps 1-3 for one gyro signal; returns what step 4 and the gyro refinement need."""
        pass_notes = []
        # --- 1. gyro integration: body -> gyro frame
        dt = np.diff(t)
        q_g = _integrate_gyro(w, dt)
        R_g = _rotation_matrices(q_g)  # (N, 3, 3), v_gyro = R_g @ v_body
        rate = np.linalg.norm(w, axis=1)
        dt_med = float(np.median(dt))

        # --- 2. up in the gyro frame from the accelerometer
        f_g = np.einsum("nij,nj->ni", R_g, accel)
        dev = np.abs(np.linalg.norm(accel, axis=1) - gravity)
        var_a = s.accel_noise**2 * (1.0 + (dev / s.accel_tolerance) ** 2 + (rate / s.rate_tolerance) ** 2)
        var_a[dev > s.accel_gate] = np.inf
        drift2 = s.drift_noise**2  # how fast the gyro frame wanders, rad^2/s
        q_a = gravity**2 * drift2 * np.concatenate([[dt_med], dt])  # process variance per step
        up_g = _unit(_smooth_random_walk(f_g, var_a, q_a))
        down_g = -up_g
        down_b = np.einsum("nji,nj->ni", R_g, down_g)  # R_g^T @ down_g: down in the body frame

        # --- 3. north in the gyro frame from the calibrated magnetometer, its lag behind the gyro taken out
        field_ref, dip_ref = calibration.field_uT, calibration.dip_deg
        if calibration.heading_mode == "2d":
            m_b, usable = _planar_field(rec.mag, has_mag, calibration, down_b, s)
        else:
            m_b = np.full((n, 3), np.nan)
            m_b[has_mag] = calibration.correct(rec.mag[has_mag])
            m_b = _apply_deviation(m_b, calibration, down_b)
            usable = has_mag.copy()
        delay = s.mag_delay_s if s.mag_delay_s is not None else estimate_mag_delay(t, m_b, has_mag, R_g, w)
        m_b = _undo_lag(m_b, w, delay)
        m_g = np.einsum("nij,nj->ni", R_g, m_b)
        magnitude = np.linalg.norm(m_g, axis=1)
        dip = np.degrees(np.arcsin(np.clip(np.einsum("ni,ni->n", m_g, down_g) / magnitude, -1.0, 1.0)))
        field_ref = np.full(n, calibration.field_uT)
        dip_ref = np.full(n, calibration.dip_deg)
        var_m = np.full(n, np.inf)
        var_m[usable] = s.mag_noise**2 * (1.0 + (rate[usable] / s.mag_rate_tolerance) ** 2)
        clean_var = var_m.copy()
        c_var = 0.0
        if gate and calibration.heading_mode != "2d":
            quiet = (dev < s.accel_tolerance) & (rate < s.rate_tolerance)  # where the vertical is known well
            field_ref, dip_ref, source = _reference_field(t, m_g, magnitude, dip, usable, w, quiet, calibration, s)
            pass_notes.append(source)
            # The disturbance model: the reading is the local field plus a disturbance d. Its parts along the
            # field (strength) and in the vertical plane (dip) are seen; the part that turns the heading is not,
            # and is taken to be as large as each seen part (an isotropic disturbance): variance |seen|^2 / 2.
            # A disturbance lasts ±disturbance_margin_s, so its error counts once per that many readings.
            seen2 = (magnitude - field_ref) ** 2 + (field_ref * np.radians(dip - dip_ref)) ** 2
            dt_mag = float(np.median(np.diff(t[has_mag]))) if has_mag.sum() > 1 else dt_med
            per_error = max(1.0, 2.0 * s.disturbance_margin_s / dt_mag)  # readings per disturbance
            var_m[usable] += 0.5 * seen2[usable] * per_error
            horizontal = field_ref * np.cos(np.radians(dip_ref))
            usable &= ~(np.sqrt(0.5 * seen2) > horizontal * math.sin(math.radians(s.max_disturbance_deg)))
            # the calibration's residual error, a process over the angle turned (see _smooth_with_orientation_error);
            # its size from the strength deviations, which no tilt error affects (median of chi-square(1) = 0.4549)
            rel = ((magnitude - field_ref) / magnitude)[usable]
            c_var = float(np.median(rel**2)) / 0.4549 if rel.size else 0.0
        coasted_all = not usable.any()
        if coasted_all:
            # Nothing looks like the local field: rather than no heading, use every reading as read, and say so.
            usable = has_mag.copy()
            var_m = np.where(usable, clean_var if calibration.heading_mode != "2d" else var_m, np.inf)
            var_m[~np.isfinite(var_m) & usable] = s.mag_noise**2
            pass_notes.append("every magnetometer reading looked disturbed; the heading uses them all as read")
        var_m[~usable] = np.inf
        # Only the horizontal direction of the field matters, so the smoother runs on the unit vector.
        scale = np.where(usable, magnitude, 1.0)
        m_unit = m_g / scale[:, None]
        var_u = var_m / scale**2
        q_m = drift2 * np.concatenate([[dt_med], dt])
        if c_var > 0:
            turn = np.concatenate([[0.0], 0.5 * (rate[1:] + rate[:-1]) * dt])
            a_c = np.exp(-turn / math.radians(s.orientation_error_deg))
            north_raw = _smooth_with_orientation_error(m_unit, var_u, q_m, a_c, c_var * (1.0 - a_c**2), c_var)
        else:
            north_raw = _smooth_random_walk(m_unit, var_u, q_m)
        # a reading "coasted" when it was not used or is not the local field (outside the same-field tolerances):
        # its weight is then small and the gyro carries the heading
        weak = has_mag & ~usable
        if gate and calibration.heading_mode != "2d" and not coasted_all:
            weak |= has_mag & ((np.abs(magnitude - field_ref) > s.field_tolerance * field_ref)
                               | (np.abs(dip - dip_ref) > s.dip_tolerance_deg))
        return dict(R_g=R_g, down_g=down_g, usable=usable, north_raw=north_raw, f_unit=_unit(f_g),
                    var_f=var_a / gravity**2, m_unit=m_unit, var_u=var_u, delay=delay, field_ref=field_ref,
                    dip_ref=dip_ref, coasted_all=coasted_all, weak=weak, notes=pass_notes)

    w = gyro - bias
    fused = fuse(w)
    if s.refine_gyro:
        # Further passes: the gyro bias and scale errors that best explain how gravity and north drift in the
        # gyro frame (see _gyro_correction), then the filter again; repeated because each pass linearises.
        for i in range(s.refine_passes):
            # short segments first (the linearisation holds only for small drift), then the whole recording, which
            # ties the drift across long disturbances to the field on either side
            segment_s = s.refine_segment_s if i == 0 else math.inf
            delta_bias, delta_scale = _gyro_correction(t, w, fused, segment_s, s.gyro_scale_sigma)
            # a damped Gauss-Newton step: the linearisation is only trusted for a limited change per pass
            delta_bias = delta_bias * min(1.0, s.max_bias_change / max(float(np.max(np.abs(delta_bias))), 1e-12))
            delta_scale = delta_scale * min(1.0, s.max_scale_error / max(float(np.max(np.abs(delta_scale))), 1e-12))
            w = w - delta_bias - w * delta_scale
            bias = bias + delta_bias
            fused = fuse(w)
            if np.all(np.abs(delta_bias) < 1e-4) and np.all(np.abs(delta_scale) < 1e-3):
                break
    R_g, down_g, usable, north_raw = fused["R_g"], fused["down_g"], fused["usable"], fused["north_raw"]
    used = usable & ~fused["coasted_all"]
    weak = fused["weak"] | (has_mag & fused["coasted_all"])
    delay, field_ref, dip_ref = fused["delay"], fused["field_ref"], fused["dip_ref"]

    # --- 4. NED in the gyro frame, then the body attitude in NED
    north_g = _unit(north_raw - np.einsum("ni,ni->n", north_raw, down_g)[:, None] * down_g)
    east_g = np.cross(down_g, north_g)
    nav_from_gyro = np.stack([north_g, east_g, down_g], axis=1)  # rows: N, E, D axes in gyro coordinates
    R_nb = nav_from_gyro @ R_g  # v_ned = R_nb @ v_body
    heading = np.degrees(np.arctan2(R_nb[:, 1, 0], R_nb[:, 0, 0])) % 360.0
    pitch = np.degrees(-np.arcsin(np.clip(R_nb[:, 2, 0], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(R_nb[:, 2, 1], R_nb[:, 2, 2]))
    return HeadingTrack(
        t=t.copy(), heading=np.where(heading >= 360.0, 0.0, heading), roll=roll, pitch=pitch,
        quaternion=_quaternions_from_matrices(R_nb), has_mag=has_mag, mag_used=used, coasted=weak, gyro_bias=bias,
        field_uT=float(np.median(field_ref[used])) if used.any() else math.nan,
        dip_deg=float(np.median(dip_ref[used])) if used.any() else math.nan, mag_delay_s=float(delay), notes=list(dict.fromkeys(notes + fused["notes"])),
    )


# ---------------------------------------------------------------------------------------------------------------
# The pieces


def _gyro_correction(t, w, fused, segment_s: float, scale_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Residual gyro bias (rad/s) and scale error (fraction) from the drift of gravity and north in the gyro frame.

    With the true rate w - db - w*ds, the gyro frame turns against space by phi(t) = B(t) db + S(t) ds, where
    B(t) = int R_g dt and S(t) = int R_g diag(w) dt. A fixed direction v then reads v0 - [v0]x phi(t) in the gyro
    frame. That is linear only while phi is small, so the recording is cut into segments of `segment_s` seconds,
    each with its own v0 (eliminated by centring the segment's equations); the bias and scale errors are shared.
    Every accelerometer (up) and trusted magnetometer (north) unit vector is one such equation; weighted least
    squares solves them, with a zero-mean Gaussian prior of `scale_sigma` on each scale error (the scale factor
    tolerance of MEMS gyros, ~1-3 %) so that a recording that does not turn about an axis leaves its scale alone.
    """
    R_g = fused["R_g"]
    dt = np.concatenate([[0.0], np.diff(t)])
    B = np.cumsum(R_g * dt[:, None, None], axis=0)
    S = np.cumsum(R_g * (w * dt[:, None])[:, None, :], axis=0)
    segment = np.zeros(len(t), dtype=int) if math.isinf(segment_s) else np.floor((t - t[0]) / segment_s).astype(int)
    normal = np.zeros((6, 6))
    rhs = np.zeros(6)
    used = 0
    for z, var, rows in ((fused["f_unit"], fused["var_f"], np.isfinite(fused["var_f"])),
                         (fused["m_unit"], fused["var_u"], fused["usable"])):
        for k in np.unique(segment[rows]):
            sel = rows & (segment == k)
            if sel.sum() < 10:
                continue
            wt = 1.0 / var[sel]
            v0 = _unit(np.sum(z[sel] * wt[:, None], axis=0, keepdims=True))[0]
            vx = np.array([[0, -v0[2], v0[1]], [v0[2], 0, -v0[0]], [-v0[1], v0[0], 0]])
            a = np.concatenate([-vx @ B[sel], -vx @ S[sel]], axis=2)  # (n, 3, 6)
            y = z[sel]
            # centre (weighted) to eliminate the segment's own v0
            a = a - np.sum(a * wt[:, None, None], axis=0) / wt.sum()
            y = y - np.sum(y * wt[:, None], axis=0) / wt.sum()
            a2 = a.reshape(-1, 6)
            w3 = np.repeat(wt, 3)
            normal += a2.T @ (a2 * w3[:, None])
            rhs += a2.T @ (y.reshape(-1) * w3)
            used += int(sel.sum())
    if used < 20:
        return np.zeros(3), np.zeros(3)
    normal[3:, 3:] += np.eye(3) / scale_sigma**2
    solution = np.linalg.lstsq(normal, rhs, rcond=None)[0]
    return solution[:3], solution[3:]


def _drift_cost(t, fused, weights_from, segment_s: float) -> float:
    """How far gravity and north wander in the gyro frame: the weighted spread of the accelerometer and trusted
    magnetometer unit vectors about their own mean within each segment (zero for a perfect gyro and noise-free
    sensors). The rows and weights come from `weights_from`, so two gyro corrections are compared on equal terms."""
    segment = np.floor((t - t[0]) / segment_s).astype(int)
    total = 0.0
    for z, var, rows in ((fused["f_unit"], weights_from["var_f"], np.isfinite(weights_from["var_f"])),
                         (fused["m_unit"], weights_from["var_u"], weights_from["usable"])):
        wt = np.where(rows, 1.0 / np.where(rows, var, 1.0), 0.0)
        zz = np.where(rows[:, None], z, 0.0)
        sw = np.bincount(segment, wt)
        safe = np.where(sw > 0, sw, 1.0)
        mean = np.column_stack([np.bincount(segment, wt * zz[:, c]) / safe for c in range(3)])
        total += float(np.sum(wt[:, None] * (zz - mean[segment]) ** 2))
    return total


def _integrate_gyro(w: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) [w, x, y, z] of body -> start frame, integrating the mean rate over each step exactly."""
    mid = 0.5 * (w[1:] + w[:-1])
    angle = np.linalg.norm(mid, axis=1) * dt
    half = 0.5 * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0) * dt, 0.5 * dt)
    steps = np.column_stack([np.cos(half), mid * k[:, None]]).tolist()  # increment quaternions, body frame
    out = [(1.0, 0.0, 0.0, 0.0)]
    a0, a1, a2, a3 = out[0]
    for b0, b1, b2, b3 in steps:  # q_k = q_{k-1} * dq (Hamilton product): the hot loop, scalar floats only
        a0, a1, a2, a3 = (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                          a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                          a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                          a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)
        out.append((a0, a1, a2, a3))
    q = np.array(out)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _rotation_matrices(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def _quaternions_from_matrices(R: np.ndarray) -> np.ndarray:
    """Unit quaternions [w, x, y, z] (w >= 0) of rotation matrices (N, 3, 3)."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _smooth_random_walk(z: np.ndarray, var: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Kalman smoother (forward filter + Rauch-Tung-Striebel pass) of a 3-vector that walks randomly.

    z (N, 3) measurements (rows with var = inf are not measurements), var (N,) their variance per component,
    q (N,) process variance added before each row. The three components share their gains, so the variances
    run once in a scalar loop and the vector recursions run per component. Returns the smoothed (N, 3).
    """
    n = len(z)
    valid = np.isfinite(var)
    first = int(np.argmax(valid))
    if not valid.any():
        raise ValueError("no measurement to smooth")
    gains, pred_var, filt_var = _gains(var.tolist(), q.tolist(), valid.tolist(), first)
    # back gain A_k = P_k / (P_k + q_{k+1}); the forward recursion is x_k = x_{k-1} + K_k (z_k - x_{k-1})
    a_back = [f / p for f, p in zip(filt_var[:-1], pred_var[1:])]
    out = np.empty((n, 3))
    zz = np.where(valid[:, None], z, 0.0)
    for c in range(3):
        x = float(zz[first, c])
        xs = []
        for k_gain, zc in zip(gains, zz[:, c].tolist()):
            x += k_gain * (zc - x)
            xs.append(x)
        for k in range(n - 2, -1, -1):
            xs[k] += a_back[k] * (xs[k + 1] - xs[k])
        out[:, c] = xs
    return out


def _smooth_with_orientation_error(z, var, q, a, qc, c_var) -> np.ndarray:
    """Kalman smoother of a random-walk 3-vector seen through an error that depends on the board's orientation.

    The measurement is z_k = x_k + c_k + noise (variance var_k): x walks randomly in time (process variance q_k
    per row), c is the calibration's residual error, a stationary Gauss-Markov process over the angle the board
    turned (c_k = a_k c_{k-1} + w_k, a_k = exp(-dtheta_k / theta_c), var(w_k) = qc_k = c_var (1 - a_k^2)): it stays
    put while the board is still and changes as it turns. So a still board's readings tell how x drifts (the gyro
    bias) but not where x is, and only turning averages c out. Returns the smoothed x (N, 3); the components
    share their gains, so the 2x2 covariances run once in a scalar loop.
    """
    n = len(z)
    valid = np.isfinite(var)
    if not valid.any():
        raise ValueError("no measurement to smooth")
    var_l, q_l, a_l, qc_l, ok_l = var.tolist(), q.tolist(), a.tolist(), qc.tolist(), valid.tolist()
    pnn, pnc, pcc = 1e6, 0.0, c_var  # x unknown before the first measurement; c has its stationary variance
    gains, filt, pred = [], [], []
    for r, qk, ak, qck, ok in zip(var_l, q_l, a_l, qc_l, ok_l):
        # predict: x_n stays, c decays towards 0
        pnn, pnc, pcc = pnn + qk, ak * pnc, ak * ak * pcc + qck
        pred.append((pnn, pnc, pcc))
        if ok:
            s_ = pnn + 2.0 * pnc + pcc + r
            kn, kc = (pnn + pnc) / s_, (pnc + pcc) / s_
            # P = (I - K H) P_pred with H = [1, 1]
            pnn, pnc, pcc = pnn - kn * (pnn + pnc), pnc - kn * (pnc + pcc), pcc - kc * (pnc + pcc)
        else:
            kn = kc = 0.0
        gains.append((kn, kc))
        filt.append((pnn, pnc, pcc))
    # RTS back gains C_k = P_f[k] F^T P_pred[k+1]^-1, with F = diag(1, a_{k+1})
    back = []
    for k in range(n - 1):
        fnn, fnc, fcc = filt[k]
        ann, anc, acc = pred[k + 1]
        ak = a_l[k + 1]
        det = ann * acc - anc * anc
        inn, inc, icc = acc / det, -anc / det, ann / det
        # P_f F^T = [[fnn, fnc*a], [fnc, fcc*a]]
        m00, m01, m10, m11 = fnn, fnc * ak, fnc, fcc * ak
        back.append((m00 * inn + m01 * inc, m00 * inc + m01 * icc, m10 * inn + m11 * inc, m10 * inc + m11 * icc))
    out = np.empty((n, 3))
    zz = np.where(valid[:, None], z, 0.0)
    first = int(np.argmax(valid))
    for comp in range(3):
        xn, xc = float(zz[first, comp]), 0.0
        xf, xp = [], []
        for (kn, kc), ak, zc in zip(gains, a_l, zz[:, comp].tolist()):
            xc = ak * xc
            xp.append((xn, xc))
            innovation = zc - xn - xc
            xn, xc = xn + kn * innovation, xc + kc * innovation
            xf.append((xn, xc))
        sn, sc = xf[-1]
        res = [0.0] * n
        res[-1] = sn
        for k in range(n - 2, -1, -1):
            c00, c01, c10, c11 = back[k]
            pn, pc = xp[k + 1]
            fn, fc = xf[k]
            dn, dc = sn - pn, sc - pc
            sn, sc = fn + c00 * dn + c01 * dc, fc + c10 * dn + c11 * dc
            res[k] = sn
        out[:, comp] = res
    return out


def _gains(var, q, valid, first):
    """Kalman gains and the predicted / filtered variances of the random walk (the state starts at row `first`)."""
    gains, pred, filt = [], [], []
    p = 1e12  # before the first measurement the state is unknown (the first measurement sets it)
    for k, (r, qk, ok) in enumerate(zip(var, q, valid)):
        p_pred = p + qk
        if ok:
            g = p_pred / (p_pred + r)
            p = (1.0 - g) * p_pred
        else:
            g = 0.0
            p = p_pred
        gains.append(g)
        pred.append(p_pred)
        filt.append(p)
    return gains, pred, filt


def _reference_field(t, m_g, magnitude, dip, rows, w, quiet, calibration: Calibration, s):
    """The local field's strength and dip at every row: the calibration's where the recording agrees, else learned.

    The model: an undisturbed field is fixed in space, so in the gyro frame (fixed in space up to the gyro's slow
    drift) its vector stays put while the board turns; a disturbance moves it (a magnet on the board turns with
    the board, a steel beam changes the field as the board is carried past it). A reading is *steady* when all
    readings within ±steady_s/2 lie within `tol` of their median vector while the gyro turned by at least
    `steady_turn_deg` (a field that stays put only because nothing turned says nothing; vqf likewise counts a
    candidate field's time only while the gyro turns). `tol` is `steady_sigma` robust standard deviations of the
    readings' own scatter about that median, so it scales with the magnetometer's noise and the calibration's
    residual error instead of being a fixed number of µT.

    Strength and dip are learned from readings that are steady and `quiet` (where the accelerometer gives the
    vertical well, which the dip needs). The first reference is the calibration's saved strength and dip
    (measured at rest when it was made) if the learned medians agree with them within field_tolerance and
    dip_tolerance_deg, else the learned medians (the calibration was carried to another room or city). Then,
    as vqf's new-field acceptance does, the steady readings are walked through in time: a candidate field that
    disagrees with the reference but stays together (within the same tolerances) for `new_field_s` of turning
    time becomes the reference, from the candidate's start (offline, nothing forces the filter to wait).
    Returns (field_ref, dip_ref) per row and a note saying which was used and whether the field changed.
    """
    from scipy.ndimage import maximum_filter, median_filter

    idx = np.flatnonzero(rows)
    m = m_g[idx]
    dt = float(np.median(np.diff(t[idx]))) if len(idx) > 1 else 1.0
    k = max(3, int(round(s.steady_s / dt)) | 1)
    local = median_filter(m, size=(k, 1), mode="nearest")
    spread = np.linalg.norm(m - local, axis=1)
    tol = s.steady_sigma * float(np.median(spread)) / 1.538  # median norm of a 3-D Gaussian residual = 1.538 sigma
    turned = np.concatenate([[0.0], np.cumsum(np.linalg.norm(w[1:], axis=1) * np.diff(t))])[idx]
    pos = np.arange(len(idx))
    lo, hi = np.clip(pos - k // 2, 0, len(idx) - 1), np.clip(pos + k // 2, 0, len(idx) - 1)
    steady_here = (maximum_filter(spread, size=k, mode="nearest") < tol) & (
        turned[hi] - turned[lo] >= np.radians(s.steady_turn_deg))
    steady = maximum_filter(steady_here.astype(np.uint8), size=k, mode="nearest").astype(bool)
    learn = steady & quiet[idx]

    saved_field, saved_dip = calibration.field_uT, calibration.dip_deg
    have_saved = not (math.isnan(saved_field) or math.isnan(saved_dip))
    if learn.sum() < 10:
        if have_saved:
            return (np.full(len(t), saved_field), np.full(len(t), saved_dip),
                    "field strength and dip: the calibration's (the recording never held a steady field to learn from)")
        learn = np.ones(len(idx), dtype=bool)  # nothing better: the recording's own medians
    rows_l = idx[learn]
    t_l, b_l, d_l = t[rows_l], magnitude[rows_l], dip[rows_l]

    def near(b, d, b_ref, d_ref):
        return abs(b - b_ref) <= s.field_tolerance * b_ref and abs(d - d_ref) <= s.dip_tolerance_deg

    # the first reference: the calibration's if the recording's steady field agrees with it (over the whole
    # recording or its first new_field_s), else the recording's median steady field
    first_b, first_d = float(np.median(b_l)), float(np.median(d_l))
    early = t_l <= t_l[0] + s.new_field_s
    early_b, early_d = float(np.median(b_l[early])), float(np.median(d_l[early]))
    saved_kept = have_saved and (near(first_b, first_d, saved_field, saved_dip)
                                 or near(early_b, early_d, saved_field, saved_dip))
    ref_b, ref_d = (saved_field, saved_dip) if saved_kept else (first_b, first_d)
    # vqf's new-field acceptance: a candidate that every reading stays close to (within the tolerances), while
    # disagreeing with the reference, for new_field_s of steady turning, becomes the reference from its start
    changes = [(t[0], ref_b, ref_d)]
    t_a, b_a, d_a = t[idx], magnitude[idx], dip[idx]
    credit = np.where(learn, np.minimum(np.diff(t_a, prepend=t_a[0]), 2 * dt), 0.0).tolist()
    cand_start, cand_b, cand_d, cand_time = 0, b_a[0], d_a[0], 0.0
    for i, (b, d) in enumerate(zip(b_a.tolist(), d_a.tolist())):
        if near(b, d, ref_b, ref_d):
            cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
        elif near(b, d, cand_b, cand_d):
            cand_time += credit[i]  # only steady readings while turning count, as vqf counts only while turning
            if cand_time >= s.new_field_s:
                ref_b, ref_d = float(np.median(b_a[cand_start:i + 1])), float(np.median(d_a[cand_start:i + 1]))
                changes.append((t_a[cand_start], ref_b, ref_d))
                cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
        else:  # any reading that leaves the candidate ends it
            cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
    starts = np.array([c[0] for c in changes])
    which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(changes) - 1)
    field_ref = np.array([c[1] for c in changes])[which]
    dip_ref = np.array([c[2] for c in changes])[which]
    moved = f"; a new steady field was taken up {len(changes) - 1} time(s)" if len(changes) > 1 else ""
    if saved_kept:
        note = "field strength and dip: the calibration's, which the recording agrees with" + moved
    elif have_saved:
        note = (f"field strength and dip learned from the recording ({first_b:.1f} µT, {first_d:.1f}°): the "
                f"calibration's ({saved_field:.1f} µT, {saved_dip:.1f}°) do not hold here" + moved)
    else:
        note = f"field strength and dip learned from the recording ({first_b:.1f} µT, {first_d:.1f}°)" + moved
    return field_ref, dip_ref, note


def estimate_mag_delay(t, m_b, has_mag, R_g, w, max_delay_s=0.1, min_rate=0.5) -> float:
    """The magnetometer's lag behind the gyro, s: the delay that makes the field steadiest in the gyro frame.

    A lagging field turned into the gyro frame wobbles with the rotation; undoing the right lag removes that.
    Roughness is the field's deviation from its own 0.5 s moving average, over rows turning faster than
    `min_rate` rad/s. The lag is undone by turning each reading with the gyro (`_undo_lag`), which is smooth in
    the delay (interpolating the noisy readings instead would favour half-sample shifts, which average noise).
    Returns 0 when the recording hardly turns (then the lag does not matter) or the minimum is at the edge.
    """
    rate = np.linalg.norm(w, axis=1)
    moving = has_mag & (rate > min_rate)
    if moving.sum() < 200:
        return 0.0
    dt = float(np.median(np.diff(t)))
    k = max(3, int(round(0.5 / dt)))
    kernel = np.ones(k) / k

    def roughness(delay):
        m = _fill(np.einsum("nij,nj->ni", R_g, _undo_lag(m_b, w, delay)), has_mag)
        smooth = np.column_stack([np.convolve(m[:, i], kernel, "same") for i in range(3)])
        return float(np.mean(np.sum((m - smooth)[moving] ** 2, axis=1)))

    delays = np.linspace(-max_delay_s, max_delay_s, 21)
    values = [roughness(d) for d in delays]
    i = int(np.argmin(values))
    if i in (0, len(delays) - 1):
        return 0.0  # no minimum inside the range: do not trust it
    from scipy.optimize import minimize_scalar

    best = minimize_scalar(roughness, bounds=(delays[i - 1], delays[i + 1]), method="bounded",
                           options={"xatol": 1e-4})
    return float(best.x)


def _fill(m, has_mag):
    """Hold the last reading over rows without one (for the moving average only)."""
    idx = np.maximum.accumulate(np.where(has_mag, np.arange(len(m)), 0))
    out = m[idx]
    out[: int(np.argmax(has_mag))] = m[int(np.argmax(has_mag))]
    return out


def _undo_lag(m_b, w, delay_s):
    """Readings that lag by delay_s, turned by the gyro to where the field was at their row's time.

    A reading taken at t describes the body at t - delay; since then the body turned by w * delay, so the field
    in today's body frame is the reading turned by -w * delay.
    """
    if not delay_s:
        return m_b
    angle = np.linalg.norm(w, axis=1)
    axis = w / np.where(angle > 0, angle, 1.0)[:, None]
    return _rotate_about(m_b, axis, -angle * delay_s)


def _rotate_about(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate each row of v about the unit axis row by angle (rad), right-handed."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.einsum("ni,ni->n", axis, v)[:, None] * (1 - c)


def _level_heading(m_b: np.ndarray, down_b: np.ndarray) -> np.ndarray:
    """Tilt-compensated heading (deg) of body-frame field vectors, given the down direction in the body frame."""
    east = np.cross(down_b, m_b)  # horizontal, east of the field's north
    north = np.cross(east, down_b)
    x_b = np.array([1.0, 0.0, 0.0])
    # heading of the body x axis: its components along north and east
    return np.degrees(np.arctan2(np.einsum("ni,i->n", east, x_b) / np.linalg.norm(east, axis=1),
                                 np.einsum("ni,i->n", north, x_b) / np.linalg.norm(north, axis=1)))


def _apply_deviation(m_b: np.ndarray, cal: Calibration, down_b: np.ndarray) -> np.ndarray:
    """Turn each field vector about the local vertical so its heading reads h - deviation(h)."""
    if not np.any(cal.deviation):
        return m_b
    rows = ~np.isnan(m_b[:, 0])
    out = m_b.copy()
    h = _level_heading(m_b[rows], down_b[rows])
    # A heading too large by d means the field appears d too far anticlockwise (seen from above): turn it
    # back about down by +d (right-handed about down = clockwise from above), which lowers the heading by d.
    out[rows] = _rotate_about(m_b[rows], down_b[rows], np.radians(cal.deviation_at(h)))
    return out


def _planar_field(raw, has_mag, cal: Calibration, down_b, s: HeadingSettings):
    """A "2d" calibration's field as a horizontal unit vector, usable only while the board is near level."""
    tilt = np.degrees(np.arccos(np.clip(down_b[:, 2], -1.0, 1.0)))
    usable = has_mag & (tilt <= s.level_tilt_deg)
    psi = np.radians(cal.heading(raw[has_mag]))  # the calibration's own planar heading, deviation applied
    # In the level frame the field points at -psi from the body x axis; lift it into the body frame by the tilt.
    level = np.column_stack([np.cos(psi), -np.sin(psi), np.zeros_like(psi)])
    out = np.full(raw.shape, np.nan)
    out[has_mag] = _level_to_body(level, down_b[has_mag])
    return out, usable


def _level_to_body(level: np.ndarray, down_b: np.ndarray) -> np.ndarray:
    """Vectors given in the body's level frame (heading-aligned, horizontal) expressed in the body frame."""
    x_b = np.array([1.0, 0.0, 0.0])
    fwd = x_b - down_b * down_b[:, :1]  # body x projected on the horizontal plane
    fwd = _unit(fwd)
    right = np.cross(down_b, fwd)
    return level[:, :1] * fwd + level[:, 1:2] * right + level[:, 2:3] * down_b
