"""The one front door for fit input: a recording, or a live capture as a Recording, made ready for the fits.

    inp = fit_input(rec)            # FitInput: the level part's FitData, its attitude track, the tilted circle
    data = prepare(rec)             # just the FitData

`fit`, `compare`, `evaluate` and the guided session all come through here, so each recording gets one gyro-bias
estimate (`magcal.fit.gyro_bias`: a still period if there is one, with the gravity measured on it, else the gyro's
agreement with the magnetometer), one attitude track run with it, and the same rows.

A recording written by `magcal calibrate` says in its `fit_part` column which rows the session's fit used (1: the
level part, 2: the tilted circle, 0: neither) and in `attempt` whose; the rows of the last fitted attempt are
taken, split the same way, so `magcal fit` on a session recording reproduces the session's fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.ekf import AttitudeTrack, FilterSettings, track_attitude
from magcal.fit.common import FitData, FitInputError, gyro_orientation
from magcal.fit.gyro_bias import BiasEstimate, estimate_gyro_bias
from magcal.plausibility import check_recording
from magcal.recording import Recording

LEVEL, TILTED = 1, 2  # the `fit_part` codes of a session recording


@dataclass
class FitInput:
    """What the fits take from one recording."""

    data: FitData  # the level part's magnetometer rows with their attitude
    recording: Recording  # the level part's rows
    track: AttitudeTrack  # the attitude over them
    tilted: Recording | None = None  # the tilted circle that gives a level turn its vertical, when recorded


def session_parts(rec: Recording) -> tuple[Recording, Recording | None]:
    """A session recording's level part and tilted circle (see the module docstring); any other recording whole."""
    part = rec.extra.get("fit_part")
    if part is None or "attempt" not in rec.extra:
        return rec, None
    part = np.nan_to_num(part).astype(int)
    used = part > 0
    if not used.any():
        return rec, None
    attempt = rec.extra["attempt"]
    last = attempt == np.max(attempt[used])
    level, tilted = used & last & (part == LEVEL), used & last & (part == TILTED)
    return rec.select(level), (rec.select(tilted) if tilted.any() else None)


def fit_input(rec: Recording, attitude=None, gyro_bias=None, level_end: int | None = None) -> FitInput:
    """The fit input of `rec`: its level part (rows before `level_end`, or a session recording's, above) and the
    tilted circle after it; the attitude filter run once with one gyro-bias estimate, unless `attitude` (an
    AttitudeTrack of the same rows) is given; `gyro_bias` (rad/s) overrides the estimate."""
    check_recording(rec)  # a recording no real board could make is refused before any fit (magcal.plausibility)
    tilted = None
    if level_end:
        rows = np.arange(len(rec))
        rec, tilted = rec.select(rows < level_end), rec.select(rows >= level_end)
    else:
        rec, tilted = session_parts(rec)
    rows = np.flatnonzero(rec.has_mag)
    if rows.size == 0:
        raise FitInputError(f"{rec.source} has no magnetometer readings; record with the magnetometer switched on.")
    if attitude is not None:
        bias = BiasEstimate(np.asarray(attitude.gyro_bias, dtype=float), "attitude", "from the attitude track")
    else:
        bias = estimate_gyro_bias(rec, gyro_bias)
        settings = FilterSettings(gravity=bias.gravity) if bias.gravity is not None else None
        attitude = track_attitude(rec.t, rec.accel, rec.gyro, gyro_bias=bias.bias, settings=settings)
        if attitude.still is None and bias.still is not None:
            attitude.still = bias.still
    if len(attitude.yaw) != len(rec):
        raise FitInputError(
            f"the attitude track has {len(attitude.yaw)} samples but the recording has {len(rec)} rows; "
            "track the attitude of this same recording."
        )
    data = FitData.build(rec.t[rows], rec.mag[rows], attitude.roll[rows], attitude.pitch[rows], attitude.yaw[rows])
    data.gyro_bias = bias
    data.accel = rec.accel[rows]
    data.orientation = gyro_orientation(rec.t, rec.gyro - attitude.gyro_bias)[rows]
    return FitInput(data, rec, attitude, tilted)


def prepare(rec, attitude=None, gyro_bias=None) -> FitData:
    """The magnetometer rows of `rec` with the attitude filter's angles (`fit_input`'s level part)."""
    return fit_input(rec, attitude, gyro_bias).data
