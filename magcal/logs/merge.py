"""Two sensor streams on their own clocks -> recording rows: one row per IMU sample, each magnetometer reading on
the first IMU row at or after its time (docs/design.md: mx,my,mz stay empty on rows without a new reading)."""

from __future__ import annotations

import numpy as np


def merge_streams(imu_ticks, accel, gyro, mag_ticks, mag, tick_s: float, metadata: dict, source: str) -> dict:
    """Rows at the IMU's times (`*_ticks` are integers in units of `tick_s`, on one clock), time zero at the first
    IMU sample, as the keyword arguments of magcal.recording.Recording (which builds and checks the recording, so
    this package need not import the module that reads logs through it). A reading later than the last IMU
    sample, or earlier than the first by more than one IMU period, has no row and is counted in the metadata; of
    two readings landing on one row the later is kept."""
    imu_ticks = np.asarray(imu_ticks, dtype=np.int64)
    mag_ticks = np.asarray(mag_ticks, dtype=np.int64)
    order = np.argsort(imu_ticks, kind="stable")
    imu_ticks, accel, gyro = imu_ticks[order], np.asarray(accel, float)[order], np.asarray(gyro, float)[order]
    mag_order = np.argsort(mag_ticks, kind="stable")
    mag_ticks, mag = mag_ticks[mag_order], np.asarray(mag, float)[mag_order]

    period = int(np.median(np.diff(imu_ticks))) if len(imu_ticks) > 1 else 0
    rows = np.searchsorted(imu_ticks, mag_ticks, side="left")
    keep = (rows < len(imu_ticks)) & (mag_ticks >= imu_ticks[0] - period)
    rows, mag = rows[keep], mag[keep]
    last = np.append(rows[1:] != rows[:-1], True) if len(rows) else np.zeros(0, bool)  # rows are sorted
    placed = np.full((len(imu_ticks), 3), np.nan)
    placed[rows[last]] = mag[last]
    landed = int(last.sum())

    meta = dict(metadata)
    meta["time_zero_s"] = f"{imu_ticks[0] * tick_s:.6f}"
    meta["imu_rate_hz"] = f"{_rate(imu_ticks, tick_s):.4g}"
    meta["mag_rate_hz"] = f"{_rate(mag_ticks, tick_s):.4g}"
    if landed < len(mag_ticks):
        meta["mag_readings_without_row"] = str(len(mag_ticks) - landed)
    t = (imu_ticks - imu_ticks[0]) * tick_s
    return {"t": t, "accel": accel, "gyro": gyro, "mag": placed, "metadata": meta, "source": source}


def _rate(ticks, tick_s) -> float:
    return 1.0 / (float(np.median(np.diff(ticks))) * tick_s) if len(ticks) > 1 else 0.0
