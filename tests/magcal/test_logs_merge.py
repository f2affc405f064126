"""Streams to rows (magcal/logs/merge.py): repeated and backward times, NaN readings, the extra columns."""

from __future__ import annotations

import numpy as np
import pytest

from magcal.errors import RecordingError
from magcal.logs.checks import check_imu_rate
from magcal.logs.merge import EXTRA_COLUMNS, clean_stream, hold, merge_streams
from magcal.recording import Recording


def _imu(n):
    return np.tile([0.0, 0.0, -9.8], (n, 1)), np.zeros((n, 3))


def test_repeated_and_backward_times_are_sorted_kept_once_and_counted():
    ticks = np.array([0, 10, 10, 20, 15, 30, 30, 40])
    accel, gyro = _imu(len(ticks))
    accel[:, 0] = np.arange(len(ticks))  # to see which sample of a repeat is kept
    mag_ticks = np.array([5, 5, 25])
    fields = merge_streams(ticks, accel, gyro, mag_ticks, np.ones((3, 3)), 1e-3, {}, "x")
    rec = Recording(**fields)  # strictly increasing times, or Recording's checks would refuse it
    np.testing.assert_allclose(rec.t, [0, 0.010, 0.015, 0.020, 0.030, 0.040])
    np.testing.assert_allclose(rec.accel[:, 0], [0, 1, 4, 3, 5, 7])  # the first of each repeat
    meta = rec.metadata
    assert meta["imu_repeated_times_dropped"] == "2" and meta["imu_backward_times"] == "1"
    assert meta["mag_repeated_times_dropped"] == "1"
    assert rec.has_mag.sum() == 2
    assert float(meta["imu_rate_hz"]) == pytest.approx(100)


def test_a_log_whose_times_all_repeat_is_refused_not_divided_by_zero():
    accel, gyro = _imu(5)
    fields = merge_streams(np.zeros(5, int), accel, gyro, np.zeros(5, int), np.ones((5, 3)), 1e-6, {}, "x")
    assert len(fields["t"]) == 1 and fields["metadata"]["imu_rate_hz"] == "0"
    with pytest.raises(RecordingError, match="has only 1 IMU sample"):
        check_imu_rate("x.log", fields)


def test_non_finite_readings_are_dropped_and_counted():
    meta = {}
    ticks, values = clean_stream([1, 2, 3, 4], [[1, 2, 3], [np.nan] * 3, [1, np.inf, 3], [4, 5, 6]], "mag", meta)
    np.testing.assert_array_equal(ticks, [1, 4])
    assert meta["mag_non_finite_dropped"] == "2"


def test_extra_streams_are_held_onto_the_rows_until_they_go_quiet():
    ticks = np.arange(0, 100, 10)
    accel, gyro = _imu(len(ticks))
    yaw = (np.array([0, 10, 20, 90]), np.array([1.0, 2.0, 3.0, 4.0]))  # every 10, then a gap
    fields = merge_streams(ticks, accel, gyro, [], np.zeros((0, 3)), 1e-3, {}, "x", extra={"ref_yaw": yaw})
    assert set(fields["extra"]) == set(EXTRA_COLUMNS)
    # held for up to 3 of its periods (30), then NaN until it speaks again
    np.testing.assert_array_equal(fields["extra"]["ref_yaw"], [1, 2, 3, 3, 3, 3, np.nan, np.nan, np.nan, 4])
    assert np.isnan(fields["extra"]["throttle"]).all()
    np.testing.assert_array_equal(hold(np.array([5]), np.array([10]), np.array([1.0])), [np.nan])
