"""Two sensor streams on their own clocks -> recording rows: one row per IMU sample, each magnetometer reading on
the first IMU row at or after its time (docs/design.md: mx,my,mz stay empty on rows without a new reading).

Real logs repeat and reorder: the same message arrives over two links, a driver stamps two samples alike, a clock
steps back. Every stream is therefore sorted, a repeated time keeps its first sample, and what was dropped is
counted in the metadata, so a log with such times is read rather than refused (and never divides by a zero step).
"""

from __future__ import annotations

import numpy as np

EXTRA_COLUMNS = ("ref_yaw", "ref_roll", "ref_pitch", "batt_current", "throttle")
# An extra stream's value is held onto later rows for at most this many of its own periods: a held value is
# what the log last said, but one older than a few periods means the stream stopped.
HOLD_PERIODS = 3


def clean_stream(ticks, values, name: str, metadata: dict):
    """(ticks, values) sorted by time, with rows of non-finite values and repeated times dropped (the first of a
    repeat is kept); how many of each go in `metadata` under `name`."""
    ticks = np.asarray(ticks, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values.reshape(-1, 1)
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        metadata[f"{name}_non_finite_dropped"] = str(int((~finite).sum()))
        ticks, values = ticks[finite], values[finite]
    backward = int((np.diff(ticks) < 0).sum())
    if backward:
        metadata[f"{name}_backward_times"] = str(backward)
    order = np.argsort(ticks, kind="stable")
    ticks, values = ticks[order], values[order]
    fresh = np.append(True, np.diff(ticks) != 0) if len(ticks) else np.zeros(0, bool)
    if not fresh.all():
        metadata[f"{name}_repeated_times_dropped"] = str(int((~fresh).sum()))
    return ticks[fresh], values[fresh]


def merge_streams(imu_ticks, accel, gyro, mag_ticks, mag, tick_s: float, metadata: dict, source: str,
                  extra: dict | None = None) -> dict:
    """Rows at the IMU's times (`*_ticks` are integers in units of `tick_s`, on one clock), time zero at the first
    IMU sample, as the keyword arguments of magcal.recording.Recording (which builds and checks the recording, so
    this package need not import the module that reads logs through it). A reading later than the last IMU
    sample, or earlier than the first by more than one IMU period, has no row and is counted in the metadata; of
    two readings landing on one row the later is kept. Magnetometer rows that are not finite (a driver's NaN for
    "no reading") are dropped, never fitted.

    `extra`: column name -> (ticks, values) of other streams (the autopilot's attitude, battery current, throttle),
    each held onto the IMU rows from its last value (NaN before its first and when it has gone quiet); every name
    of EXTRA_COLUMNS is a column, NaN throughout when the log has no such stream. The caller refuses a log without
    IMU samples before calling this."""
    meta = dict(metadata)
    imu_ticks, imu = clean_stream(imu_ticks, np.column_stack([accel, gyro]), "imu", meta)
    mag_ticks, mag = clean_stream(mag_ticks, mag, "mag", meta)
    accel, gyro = imu[:, 0:3], imu[:, 3:6]

    period = int(np.median(np.diff(imu_ticks))) if len(imu_ticks) > 1 else 0
    rows = np.searchsorted(imu_ticks, mag_ticks, side="left")
    keep = (rows < len(imu_ticks)) & (mag_ticks >= imu_ticks[0] - period)
    rows, mag = rows[keep], mag[keep]
    last = np.append(rows[1:] != rows[:-1], True) if len(rows) else np.zeros(0, bool)  # rows are sorted
    placed = np.full((len(imu_ticks), 3), np.nan)
    placed[rows[last]] = mag[last]
    landed = int(last.sum())

    meta["time_zero_s"] = f"{imu_ticks[0] * tick_s:.6f}"
    meta["imu_rate_hz"] = f"{_rate(imu_ticks, tick_s):.4g}"
    meta["mag_rate_hz"] = f"{_rate(mag_ticks, tick_s):.4g}"
    if landed < len(mag_ticks):
        meta["mag_readings_without_row"] = str(len(mag_ticks) - landed)
    t = (imu_ticks - imu_ticks[0]) * tick_s
    columns = {name: np.full(len(imu_ticks), np.nan) for name in EXTRA_COLUMNS}
    for name, (ticks, values) in (extra or {}).items():
        ticks, values = clean_stream(ticks, values, name, meta)
        columns[name] = hold(imu_ticks, ticks, values[:, 0])
    return {"t": t, "accel": accel, "gyro": gyro, "mag": placed, "extra": columns, "metadata": meta,
            "source": source}


def hold(row_ticks, ticks, values) -> np.ndarray:
    """The last value at or before each row's time (sorted `ticks`), NaN before the first and once the stream has
    been silent for more than HOLD_PERIODS of its median period."""
    out = np.full(len(row_ticks), np.nan)
    if len(ticks) == 0:
        return out
    index = np.searchsorted(ticks, row_ticks, side="right") - 1
    valid = index >= 0
    gap = (np.median(np.diff(ticks)) if len(ticks) > 1 else 0) * HOLD_PERIODS
    age = row_ticks - ticks[np.maximum(index, 0)]
    valid &= (age <= gap) if gap > 0 else (age == 0)
    out[valid] = values[index[valid]]
    return out


def _rate(ticks, tick_s) -> float:
    step = float(np.median(np.diff(ticks))) if len(ticks) > 1 else 0.0
    return 1.0 / (step * tick_s) if step > 0 else 0.0
