"""A heading track on a log: the log's own clock, the declination from its GPS position, and the agreement of
the headings with the autopilot's yaw (`magcal heading` on a log; docs/log_fit.md)."""

from __future__ import annotations

import dataclasses

import numpy as np

from magcal.earth_field import from_location
from magcal.errors import UsageError
from magcal.logs.reference_yaw import MIN_LEVEL_ROWS, agreement, headings_agreement, reference_of


def log_clock(rec) -> float | None:
    """A log's clock at the recording's t = 0 (metadata time_zero_s), None for a recording without one."""
    try:
        value = float(rec.metadata["time_zero_s"])
    except (KeyError, ValueError):
        return None
    return value if np.isfinite(value) else None


def gps_field(rec):
    """The World Magnetic Model's field at a log's GPS position (metadata gps_lat, gps_lon, gps_alt_m), or None."""
    if "gps_lat" not in rec.metadata or "gps_lon" not in rec.metadata:
        return None
    try:
        alt_km = float(rec.metadata.get("gps_alt_m", 0.0) or 0.0) / 1000.0
        field = from_location(f"{rec.metadata['gps_lat']},{rec.metadata['gps_lon']},{alt_km:g}")
    except (UsageError, ValueError):  # a position the log got wrong is no reason to fail the command
        return None
    return dataclasses.replace(field, source=f"{field.source}, the log's GPS position")


def heading_file_note(clock, declination, field) -> str | None:
    """The comment line above a log's heading columns: which clock, and which declination made true_heading."""
    parts = []
    if clock is not None:
        parts.append(f"t: the log's own clock, s (recording t + {clock:g})")
    parts.append("heading: magnetic, degrees")
    if declination is not None:
        parts.append(f"true_heading: heading + declination {declination:.3f} ({field.source})")
    return "; ".join(parts) if (clock is not None or declination is not None) else None


def heading_agreement(rec, original, cal, h, declination, motor_input) -> list[dict]:
    """Agreement with the autopilot's yaw: the filter's heading (this command's output), this calibration's
    tilt-compensated heading per reading (`rec`: with its motor compensation, if any), and the log's flown
    calibration's (on the `original` readings), on the same level rows."""
    ref = reference_of(rec)
    if ref is None or ref.n_level < MIN_LEVEL_ROWS:
        return []
    mag = rec.mag[rec.has_mag]
    motor = " with its motor fit" if motor_input else ""
    rows = [("output", "this calibration, filtered (the output)",
             headings_agreement(h[ref.rows[ref.level]], ref, declination)),
            ("calibration", f"this calibration ({cal.method}){motor}, per reading",
             agreement(cal, mag, ref, declination))]
    if rec.current is not None and rec.current.method != "identity":
        rows.append(("current", f"the log's {rec.current.method} calibration, per reading",
                     agreement(rec.current, original.mag[original.has_mag], ref, declination)))
    return [{"candidate": kind, "label": label, "method": cal.method if kind != "current" else rec.current.method,
             **a.summary()} for kind, label, a in rows if a is not None]
