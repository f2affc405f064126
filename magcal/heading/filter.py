"""`track_heading`: the heading filter's steps in order (see the package docstring for the model)."""

from __future__ import annotations

import math

import numpy as np

from magcal.calibration import Calibration
from magcal.ekf import NoStillPeriodError, estimate_still_bias
from magcal.errors import InputDataError
from magcal.heading.frames import quaternions_from_matrices, unit
from magcal.heading.fusion import Fusion, FusionPass
from magcal.heading.gyro_refinement import gyro_correction
from magcal.heading.settings import HeadingSettings, HeadingTrack
from magcal.recording import Recording


def headings_for(rec: Recording, calibration: Calibration, settings: HeadingSettings | None = None):
    """(t, heading_deg) at every magnetometer row of the recording, from `track_heading`."""
    track = track_heading(rec, calibration, settings)
    rows = track.has_mag
    return track.t[rows], track.heading[rows]


def track_heading(rec: Recording, calibration: Calibration, settings: HeadingSettings | None = None,
                  gyro_bias=None) -> HeadingTrack:
    """Run the heading filter over a whole recording (see the package docstring)."""
    s = settings or HeadingSettings()
    _check_recording(rec)
    bias, gravity, notes = _starting_bias(rec, gyro_bias)
    fusion = Fusion(rec, calibration, s, gravity)
    w = rec.gyro - bias
    fused = fusion.run(w)
    if s.refine_gyro:
        w, bias, fused = _refine_gyro(fusion, w, bias, fused)
    return _track(rec, fused, bias, notes)


def _check_recording(rec: Recording) -> None:
    """Refuse what gives no heading: fewer than two rows, or no magnetometer reading."""
    n = len(rec.t)
    if n < 2:
        raise InputDataError(f"{rec.source} has {n} row(s); the heading filter needs at least two.")
    if not rec.has_mag.any():
        raise InputDataError(f"{rec.source} has no magnetometer readings, so it gives no heading.")


def _starting_bias(rec: Recording, gyro_bias) -> tuple[np.ndarray, float, list]:
    """The gyro bias to start from and the gravity magnitude: from the still periods, else zero and the median."""
    median_gravity = float(np.median(np.linalg.norm(rec.accel, axis=1)))
    if gyro_bias is not None:
        return np.asarray(gyro_bias, dtype=float), median_gravity, []
    try:
        still = estimate_still_bias(rec.t, rec.gyro, rec.accel)
    except NoStillPeriodError:
        note = "no still period: the gyro bias starts at zero and is estimated from the motion"
        return np.zeros(3), median_gravity, [note]
    return still.bias, still.gravity, []


def _refine_gyro(fusion: Fusion, w, bias, fused: FusionPass):
    """Further passes: the gyro bias and scale errors that best explain how gravity and north drift in the gyro
    frame (`gyro_correction`), then the filter again; repeated because each pass linearises."""
    s, t = fusion.s, fusion.t
    scale_so_far = np.zeros(3)
    for i in range(s.refine_passes):
        # short segments first (the linearisation holds only for small drift), then the whole recording, which
        # ties the drift across long disturbances to the field on either side
        segment_s = s.refine_segment_s if i == 0 else math.inf
        delta_bias, delta_scale = gyro_correction(t, w, fused, segment_s, s.gyro_scale_sigma, scale_so_far,
                                                  s.error_correlation_s)
        # a damped Gauss-Newton step: the linearisation is only trusted for a limited change per pass
        delta_bias = delta_bias * min(1.0, s.max_bias_change / max(float(np.max(np.abs(delta_bias))), 1e-12))
        delta_scale = delta_scale * min(1.0, s.max_scale_error / max(float(np.max(np.abs(delta_scale))), 1e-12))
        w = w - delta_bias - w * delta_scale
        bias = bias + delta_bias
        scale_so_far = scale_so_far + delta_scale
        fused = fusion.run(w)
        if np.all(np.abs(delta_bias) < 1e-4) and np.all(np.abs(delta_scale) < 1e-3):
            break
    return w, bias, fused


def _track(rec: Recording, fused: FusionPass, bias, notes) -> HeadingTrack:
    """Step 4: north-east-down in the gyro frame (TRIAD from down and north), the body attitude in NED from it."""
    down_g, north_raw = fused.down_g, fused.north_raw
    north_g = unit(north_raw - np.einsum("ni,ni->n", north_raw, down_g)[:, None] * down_g)
    east_g = np.cross(down_g, north_g)
    nav_from_gyro = np.stack([north_g, east_g, down_g], axis=1)  # rows: N, E, D axes in gyro coordinates
    R_nb = nav_from_gyro @ fused.R_g  # v_ned = R_nb @ v_body
    heading = np.degrees(np.arctan2(R_nb[:, 1, 0], R_nb[:, 0, 0])) % 360.0
    pitch = np.degrees(-np.arcsin(np.clip(R_nb[:, 2, 0], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(R_nb[:, 2, 1], R_nb[:, 2, 2]))
    used = fused.usable & ~fused.coasted_all
    return HeadingTrack(
        t=rec.t.copy(), heading=np.where(heading >= 360.0, 0.0, heading), roll=roll, pitch=pitch,
        quaternion=quaternions_from_matrices(R_nb), has_mag=rec.has_mag, mag_used=used, coasted=fused.weak,
        gyro_bias=bias, field_uT=float(np.median(fused.field_ref[used])) if used.any() else math.nan,
        dip_deg=float(np.median(fused.dip_ref[used])) if used.any() else math.nan, mag_delay_s=float(fused.delay),
        body_offsets=list(fused.offset_runs), notes=list(dict.fromkeys(notes + fused.notes)),
    )
