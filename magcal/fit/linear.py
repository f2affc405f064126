"""The paper's linear fit (eq. 5-6): the measured azimuth against the gyro's rotation angle, alpha = a*phi + b.

Angles live on a circle, so the intercept is a circular mean of alpha - a*phi, never an ordinary mean of wrapped
numbers. With a = 1 (the default; a slope other than 1 would mean the gyro's scale is wrong) the session heading is
phi + b. To carry the result to another session without the gyro track, it is also written as a compass deviation
curve: the raw 2-D azimuth minus (phi + b), as a function of the raw azimuth (no hard or soft iron).
"""

from __future__ import annotations

import numpy as np

from magcal.angles import wrap_180, wrap_360
from magcal.fit.common import (FitData, FitResult, calibration_heading, fit_deviation, gyro_offset_deg,
                               heading_2d, heading_rms_vs_gyro, make_calibration)
from magcal.fit.quality import Gates
from magcal.threads import single_threaded_blas


def fit_line(alpha_deg: np.ndarray, phi_deg: np.ndarray, weight: np.ndarray, fit_slope: bool) -> tuple[float, float]:
    """(a, b) of alpha = a*phi + b on the circle: b by circular mean; with a free slope, alpha is first unwrapped
    next to the a = 1 line so the least-squares fit sees no 360° jumps."""
    b = gyro_offset_deg(alpha_deg, np.radians(phi_deg), weight)
    if not fit_slope:
        return 1.0, b
    unwrapped = phi_deg + b + wrap_180(alpha_deg - phi_deg - b)
    design = np.column_stack([phi_deg, np.ones_like(phi_deg)]) * np.sqrt(weight)[:, None]
    a, b = np.linalg.lstsq(design, unwrapped * np.sqrt(weight), rcond=None)[0]
    return float(a), float(wrap_360(b))


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False, fit_slope: bool = False) -> FitResult:
    gates = Gates("linear", force)
    quality = gates.level_turn(data)
    alpha = heading_2d(data.mag)
    phi = np.degrees(data.yaw)
    a, b = fit_line(alpha, phi, data.weight, fit_slope)
    problems = [] if 0.8 <= a <= 1.2 else [f"slope {a:.3f} far from 1 (the gyro's scale or the turn is wrong)"]
    quality["bound_problems"] = gates.bounds(problems)
    session = wrap_360(a * phi + b)
    quality.update(slope=a, intercept_deg=b, fit_rms_deg=float(np.sqrt(np.mean(wrap_180(alpha - session) ** 2))))
    deviation = fit_deviation(alpha, session, data.weight)
    field = float(np.mean(np.linalg.norm(data.mag[:, :2], axis=1)))
    cal = make_calibration(np.zeros(3), np.eye(3), deviation, "2d", field, np.nan, "linear", {})
    quality["est_heading_rms_deg"] = heading_rms_vs_gyro(calibration_heading(cal, data), data.yaw, data.weight)
    cal.quality = dict(quality)
    return FitResult(cal, data.t, session, "linear", quality=quality, warnings=gates.warnings, gyro_heading=session)
