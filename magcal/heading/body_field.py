"""The calibrated field in the body frame: hard/soft iron, the deviation curve, and a planar calibration's level
field."""

from __future__ import annotations

import numpy as np

from magcal.calibration import Calibration
from magcal.heading.frames import level_heading, level_to_body, rotate_about


def apply_deviation(m_b: np.ndarray, cal: Calibration, down_b: np.ndarray) -> np.ndarray:
    """Turn each field vector about the local vertical so its heading reads h - deviation(h)."""
    if not np.any(cal.deviation):
        return m_b
    rows = ~np.isnan(m_b[:, 0])
    out = m_b.copy()
    h = level_heading(m_b[rows], down_b[rows])
    # A heading too large by d means the field appears d too far anticlockwise (seen from above): turn it
    # back about down by +d (right-handed about down = clockwise from above), which lowers the heading by d.
    out[rows] = rotate_about(m_b[rows], down_b[rows], np.radians(cal.deviation_at(h)))
    return out


def planar_field(raw, has_mag, cal: Calibration, down_b, level_tilt_deg: float):
    """A "2d" calibration's field as a horizontal unit vector, usable only while the board is near level."""
    tilt = np.degrees(np.arccos(np.clip(down_b[:, 2], -1.0, 1.0)))
    usable = has_mag & (tilt <= level_tilt_deg)
    psi = np.radians(cal.heading(raw[has_mag]))  # the calibration's own planar heading, deviation applied
    # In the level frame the field points at -psi from the body x axis; lift it into the body frame by the tilt.
    level = np.column_stack([np.cos(psi), -np.sin(psi), np.zeros_like(psi)])
    out = np.full(raw.shape, np.nan)
    out[has_mag] = level_to_body(level, down_b[has_mag])
    return out, usable

