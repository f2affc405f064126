"""Steps 1-3 of the heading filter for one gyro signal: the gyro frame, up and north in it (see the package
docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from magcal.calibration import Calibration
from magcal.heading.body_field import apply_deviation, planar_field
from magcal.heading.body_offset import body_offsets
from magcal.heading.frames import integrate_gyro, rotation_matrices, unit
from magcal.heading.lag import estimate_mag_delay, undo_lag
from magcal.heading.reference_field import reference_field
from magcal.heading.settings import HeadingSettings
from magcal.heading.smoother import smooth_random_walk, smooth_with_orientation_error
from magcal.recording import Recording


@dataclass
class FusionPass:
    """What one pass found: the gyro frame, up and north in it, and the weights the gyro refinement reuses."""

    R_g: np.ndarray  # (N, 3, 3) body -> gyro frame
    down_g: np.ndarray  # (N, 3) smoothed down in the gyro frame
    f_unit: np.ndarray  # (N, 3) accelerometer directions in the gyro frame
    var_f: np.ndarray  # (N,) their variance (inf: not used)
    m_unit: np.ndarray  # (N, 3) magnetometer directions in the gyro frame
    var_u: np.ndarray  # (N,) their variance (inf: not used)
    usable: np.ndarray  # (N,) bool: magnetometer rows the smoother used
    north_raw: np.ndarray  # (N, 3) smoothed field direction in the gyro frame
    delay: float  # s, the magnetometer lag taken out
    field_ref: np.ndarray  # (N,) µT, the local field strength
    dip_ref: np.ndarray  # (N,) deg, the local dip
    coasted_all: bool  # no reading looked like the local field, so all were used as read
    weak: np.ndarray  # (N,) bool: magnetometer rows unused or outside the same-field tolerances
    offset_runs: list  # body_offset.OffsetRun: where a body-fixed offset was found and taken out
    notes: list = field(default_factory=list)


@dataclass
class _Field:
    """The calibrated magnetometer in the gyro frame, and how far each reading is from the local field."""

    m_g: np.ndarray
    magnitude: np.ndarray
    dip: np.ndarray
    usable: np.ndarray
    delay: float
    offset_runs: list  # body_offset.OffsetRun: where a body-fixed offset was found and taken out


class Fusion:
    """One recording and calibration; `run(w)` is one pass of steps 1-3 for a bias-corrected gyro signal."""

    def __init__(self, rec: Recording, calibration: Calibration, settings: HeadingSettings, gravity: float):
        self.rec, self.cal, self.s, self.gravity = rec, calibration, settings, gravity
        self.t, self.n, self.has_mag = rec.t, len(rec.t), rec.has_mag
        self.dt = np.diff(self.t)
        self.dt_med = float(np.median(self.dt))
        self.steps = np.concatenate([[self.dt_med], self.dt])  # time before each row (the first: a median step)
        self.accel_dev = np.abs(np.linalg.norm(rec.accel, axis=1) - gravity)
        self.planar = calibration.heading_mode == "2d"
        self.learns_field = settings.gate_magnetometer and not self.planar
        self.delay = settings.mag_delay_s  # None until the first pass measures it

    def run(self, w: np.ndarray) -> FusionPass:
        """Steps 1-3: integrate the gyro, then smooth up and north in the gyro frame."""
        R_g = rotation_matrices(integrate_gyro(w, self.dt))  # v_gyro = R_g @ v_body
        rate = np.linalg.norm(w, axis=1)
        f_g, var_a, up_g = self._up(R_g, rate)
        down_g = -up_g
        mag = self._field_in_gyro_frame(R_g, down_g, w)
        var_m, field_ref, dip_ref, c_var, notes = self._field_weights(mag, rate, w)
        notes += [_offset_note(run) for run in mag.offset_runs]
        usable, coasted_all = mag.usable, not mag.usable.any()
        if coasted_all:
            usable, var_m = self._every_reading_as_read(var_m, rate)
            notes.append("every magnetometer reading looked disturbed; the heading uses them all as read")
        var_m[~usable] = np.inf
        # Only the horizontal direction of the field matters, so the smoother runs on the unit vector.
        scale = np.where(usable, mag.magnitude, 1.0)
        m_unit = mag.m_g / scale[:, None]
        var_u = var_m / scale**2
        north_raw = self._north(m_unit, var_u, rate, c_var)
        return FusionPass(R_g=R_g, down_g=down_g, f_unit=unit(f_g), var_f=var_a / self.gravity**2, m_unit=m_unit,
                          var_u=var_u, usable=usable, north_raw=north_raw, delay=mag.delay, field_ref=field_ref,
                          dip_ref=dip_ref, coasted_all=coasted_all,
                          weak=self._weak(mag, usable, field_ref, dip_ref, coasted_all),
                          offset_runs=mag.offset_runs, notes=notes)

    def _up(self, R_g, rate):
        """Step 2: up in the gyro frame, the accelerometer smoothed with weights from |f| - g and the turn rate."""
        s = self.s
        f_g = np.einsum("nij,nj->ni", R_g, self.rec.accel)
        dev = self.accel_dev
        var_a = s.accel_noise**2 * (1.0 + (dev / s.accel_tolerance) ** 2 + (rate / s.rate_tolerance) ** 2)
        var_a[dev > s.accel_gate] = np.inf
        q_a = self.gravity**2 * s.drift_noise**2 * self.steps  # how far the gyro frame wanders per step
        return f_g, var_a, unit(smooth_random_walk(f_g, var_a, q_a))

    def _field_in_gyro_frame(self, R_g, down_g, w) -> _Field:
        """Step 3's input: the calibrated field (deviation applied, lag undone) turned into the gyro frame."""
        rec, cal, has_mag = self.rec, self.cal, self.has_mag
        down_b = np.einsum("nji,nj->ni", R_g, down_g)  # R_g^T @ down_g: down in the body frame
        if self.planar:
            m_b, usable = planar_field(rec.mag, has_mag, cal, down_b, self.s.level_tilt_deg)
        else:
            m_b = np.full((self.n, 3), np.nan)
            m_b[has_mag] = cal.correct(rec.mag[has_mag])
            m_b = apply_deviation(m_b, cal, down_b)
            usable = has_mag.copy()
        if self.delay is None:  # measured once: the lag is the sensor's, the gyro refinement hardly changes it
            self.delay = estimate_mag_delay(self.t, m_b, has_mag, R_g, w)
        delay = self.delay
        m_b = undo_lag(m_b, w, delay)
        s, runs = self.s, []
        if s.find_body_offset and self.learns_field:  # every pass: the offsets depend on the gyro frame
            offsets, runs = body_offsets(self.t, m_b, usable, R_g, s.offset_block_s, s.offset_max_run_s,
                                         s.error_correlation_s, s.offset_false_alarm, s.offset_prior_uT,
                                         s.field_tolerance, self.cal.field_uT)
            m_b = m_b - offsets
        m_g = np.einsum("nij,nj->ni", R_g, m_b)
        magnitude = np.linalg.norm(m_g, axis=1)
        dip = np.degrees(np.arcsin(np.clip(np.einsum("ni,ni->n", m_g, down_g) / magnitude, -1.0, 1.0)))
        return _Field(m_g=m_g, magnitude=magnitude, dip=dip, usable=usable, delay=delay, offset_runs=runs)

    def _field_weights(self, mag: _Field, rate, w):
        """Each reading's variance: noise and lag, plus the disturbance its distance from the local field implies.

        The disturbance model: the reading is the local field plus a disturbance d. Its parts along the field
        (strength) and in the vertical plane (dip) are seen; the part that turns the heading is not, and is taken
        to be as large as each seen part (an isotropic disturbance): variance |seen|^2 / 2. A disturbance lasts
        ±disturbance_margin_s, so its error counts once per that many readings. Readings whose disturbance could
        turn the heading by more than max_disturbance_deg are dropped (`mag.usable` is narrowed in place).
        Returns (var_m, field_ref, dip_ref, c_var, notes); c_var is the calibration's residual error variance.
        """
        s, cal, usable = self.s, self.cal, mag.usable
        var_m = np.full(self.n, np.inf)
        var_m[usable] = s.mag_noise**2 * (1.0 + (rate[usable] / s.mag_rate_tolerance) ** 2)
        field_ref, dip_ref = np.full(self.n, cal.field_uT), np.full(self.n, cal.dip_deg)
        if not self.learns_field:
            return var_m, field_ref, dip_ref, 0.0, []
        quiet = (self.accel_dev < s.accel_tolerance) & (rate < s.rate_tolerance)  # where the vertical is known well
        field_ref, dip_ref, source = reference_field(self.t, mag.m_g, mag.magnitude, mag.dip, usable, w, quiet, cal, s)
        seen2 = (mag.magnitude - field_ref) ** 2 + (field_ref * np.radians(mag.dip - dip_ref)) ** 2
        has_mag = self.has_mag
        dt_mag = float(np.median(np.diff(self.t[has_mag]))) if has_mag.sum() > 1 else self.dt_med
        per_error = max(1.0, 2.0 * s.disturbance_margin_s / dt_mag)  # readings per disturbance
        var_m[usable] += 0.5 * seen2[usable] * per_error
        horizontal = field_ref * np.cos(np.radians(dip_ref))
        usable &= ~(np.sqrt(0.5 * seen2) > horizontal * math.sin(math.radians(s.max_disturbance_deg)))
        # the calibration's residual error, a process over the angle turned (see smooth_with_orientation_error);
        # its size from the strength deviations, which no tilt error affects (median of chi-square(1) = 0.4549),
        # of the readings that are the local field (the disturbance term above accounts for the others)
        same = usable & ~self._outside(mag, field_ref, dip_ref)
        rel = ((mag.magnitude - field_ref) / mag.magnitude)[same]
        c_var = float(np.median(rel**2)) / 0.4549 if rel.size else 0.0
        return var_m, field_ref, dip_ref, c_var, [source]

    def _every_reading_as_read(self, var_m, rate):
        """Nothing looks like the local field: rather than no heading, every reading at its plain noise level."""
        s, usable = self.s, self.has_mag.copy()
        if self.planar:
            plain = var_m
        else:
            plain = np.full(self.n, np.inf)
            plain[usable] = s.mag_noise**2 * (1.0 + (rate[usable] / s.mag_rate_tolerance) ** 2)
        var_m = np.where(usable, plain, np.inf)
        var_m[~np.isfinite(var_m) & usable] = s.mag_noise**2
        return usable, var_m

    def _north(self, m_unit, var_u, rate, c_var):
        """Step 3: the field direction in the gyro frame, smoothed (with the orientation-dependent error state)."""
        q_m = self.s.drift_noise**2 * self.steps
        if c_var <= 0:
            return smooth_random_walk(m_unit, var_u, q_m)
        turn = np.concatenate([[0.0], 0.5 * (rate[1:] + rate[:-1]) * self.dt])
        a_c = np.exp(-turn / math.radians(self.s.orientation_error_deg))
        return smooth_with_orientation_error(m_unit, var_u, q_m, a_c, c_var * (1.0 - a_c**2), c_var)

    def _weak(self, mag: _Field, usable, field_ref, dip_ref, coasted_all):
        """Readings the gyro carried: unused, or outside the same-field tolerances (so weighted far down)."""
        has_mag = self.has_mag
        weak = has_mag & ~usable
        if self.learns_field and not coasted_all:
            weak |= has_mag & self._outside(mag, field_ref, dip_ref)
        return weak | (has_mag & coasted_all)

    def _outside(self, mag: _Field, field_ref, dip_ref):
        """Readings outside the same-field tolerances in strength or dip: not the local field."""
        s = self.s
        return ((np.abs(mag.magnitude - field_ref) > s.field_tolerance * field_ref)
                | (np.abs(mag.dip - dip_ref) > s.dip_tolerance_deg))


def _offset_note(run) -> str:
    x, y, z = run.offset_uT
    strength = math.sqrt(x * x + y * y + z * z)
    return (f"from {run.start_s:.1f} s to {run.end_s:.1f} s the readings carry a body-fixed offset of "
            f"{strength:.1f} µT ({x:.1f}, {y:.1f}, {z:.1f}) that the calibration does not have (a magnet or a "
            "changed hard iron near the sensor); it was taken out")
