"""A recording made ready for the fits: its magnetometer rows with the attitude filter's roll, pitch and yaw at
each, the gyro's own orientation, and the gyro bias the attitude was tracked with (`FitData`)."""

from __future__ import annotations

import numpy as np

from magcal.ekf import track_attitude
from magcal.fit.common import FitData, FitInputError, gyro_orientation
from magcal.fit.gyro_bias import BiasEstimate, estimate_gyro_bias
from magcal.plausibility import check_recording


def prepare(rec, attitude=None, gyro_bias=None) -> FitData:
    """The magnetometer rows of `rec` with the attitude filter's angles; runs the filter when `attitude` is None,
    with `gyro_bias` (rad/s) or, when that is None too, the bias estimated from the recording
    (`magcal.fit.gyro_bias`: a still period if there is one, else the gyro's agreement with the magnetometer)."""
    check_recording(rec)  # a recording no real board could make is refused before any fit (magcal.plausibility)
    rows = np.flatnonzero(rec.has_mag)
    if rows.size == 0:
        raise FitInputError(f"{rec.source} has no magnetometer readings; record with the magnetometer switched on.")
    if attitude is not None:
        bias_note = BiasEstimate(np.asarray(attitude.gyro_bias, dtype=float), "attitude", "from the attitude track")
    else:
        bias_note = estimate_gyro_bias(rec, gyro_bias)
        attitude = track_attitude(rec.t, rec.accel, rec.gyro, gyro_bias=bias_note.bias)
    if len(attitude.yaw) != len(rec):
        raise FitInputError(
            f"the attitude track has {len(attitude.yaw)} samples but the recording has {len(rec)} rows; "
            "track the attitude of this same recording."
        )
    data = FitData.build(rec.t[rows], rec.mag[rows], attitude.roll[rows], attitude.pitch[rows], attitude.yaw[rows])
    data.gyro_bias = bias_note
    data.accel = rec.accel[rows]
    data.orientation = gyro_orientation(rec.t, rec.gyro - attitude.gyro_bias)[rows]
    return data
