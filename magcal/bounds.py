"""Physical bounds of a calibration that a real board can have: the host applies the board's own rules.

`fit`, `export`, `flash` and `restore` (and every write into a board) refuse a calibration outside them, exit 1,
unless `--force`, which turns the refusal into a warning. The numbers live in one place, beside the record they
bound (`firmware_protocol.record`, SPEC.md §9 "Checks"), so that host and board agree on every calibration:

- hard iron: each component within ±HARD_IRON_MAX_UT (600 µT; SPEC.md says why it is above ArduPilot's 180);
- soft iron: diagonal within SOFT_IRON_DIAGONAL, every off-diagonal term below SOFT_IRON_OFF_DIAGONAL_MAX in
  magnitude (ArduPilot's CompassCalibrator fit_acceptable()), det > 0 and a Frobenius condition number at most
  SOFT_IRON_CONDITION_MAX;
- field strength within FIELD_RANGE_UT (ArduPilot's FIELD_RADIUS_MIN/MAX, 150/950 mGauss; the Earth's field at the
  surface is 22-67 µT): room for a mildly disturbed room, not for a field in the wrong unit. A planar (2-D)
  calibration's field is the horizontal component, which goes to zero near the magnetic poles, so only the upper
  limit applies to it. An unknown field (NaN) passes;
- deviation: each coefficient A..E within ±DEVIATION_MAX_DEG (45°, the board's own rule, SPEC.md §9: a compass
  needing more than that is not calibrated, it is broken or mounted on steel), and the curve must keep the corrected
  heading turning with the board: h - deviation(h) increases with h (its slope 1 - deviation'(h) stays above
  MIN_HEADING_SLOPE), because a curve that folds back maps two directions onto one heading.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_protocol.record import (DEVIATION_MAX_DEG, FIELD_RANGE_UT, HARD_IRON_MAX_UT, SOFT_IRON_CONDITION_MAX,
                                      SOFT_IRON_DIAGONAL, SOFT_IRON_OFF_DIAGONAL_MAX, soft_iron_acceptable,
                                      soft_iron_condition)
from magcal.errors import CalibrationRefused

MIN_HEADING_SLOPE = 0.2  # the corrected heading turns at least a fifth as fast as the board (else nearly folded)
_H = np.radians(np.arange(0.0, 360.0, 0.5))

def bound_problems(cal) -> list[str]:
    """One phrase per quantity of `cal` (a magcal.calibration.Calibration) outside the bounds; [] when inside."""
    problems = []
    for axis, value in zip("xyz", cal.hard_iron):
        if abs(value) > HARD_IRON_MAX_UT:
            problems.append(f"hard iron {axis} {value:.4g} µT is beyond ±{HARD_IRON_MAX_UT:g} µT")
    soft = np.asarray(cal.soft_iron, dtype=float)
    low, high = SOFT_IRON_DIAGONAL
    for i in range(3):
        if not low < soft[i, i] < high:
            problems.append(f"soft-iron diagonal [{i},{i}] {soft[i, i]:.4g} is outside {low:g}-{high:g}")
    for i in range(3):
        for j in range(3):
            if i != j and not abs(soft[i, j]) < SOFT_IRON_OFF_DIAGONAL_MAX:
                problems.append(f"soft-iron off-diagonal [{i},{j}] {soft[i, j]:.4g} has magnitude "
                                f"{SOFT_IRON_OFF_DIAGONAL_MAX:g} or more")
    if not soft_iron_acceptable(soft.ravel()):
        condition = soft_iron_condition(soft.ravel())
        problems.append("the soft iron is singular or mirrors the field" if np.linalg.det(soft) <= 0 else
                        f"soft-iron condition number {condition:.3g} (Frobenius) is above {SOFT_IRON_CONDITION_MAX:g}")
    field = float(cal.field_uT)
    planar = cal.heading_mode == "2d"
    low_field = 0.0 if planar else FIELD_RANGE_UT[0]
    if not math.isnan(field) and not low_field < field <= FIELD_RANGE_UT[1]:
        span = f"0-{FIELD_RANGE_UT[1]:g} µT (horizontal field)" if planar else \
            f"{FIELD_RANGE_UT[0]:g}-{FIELD_RANGE_UT[1]:g} µT"
        problems.append(f"field {field:.4g} µT is outside {span}")
    problems += _deviation_problems(np.asarray(cal.deviation, dtype=float))
    return problems


def _deviation_problems(coef) -> list[str]:
    problems = [f"deviation {name} {value:.4g}° is beyond ±{DEVIATION_MAX_DEG:g}°"
                for name, value in zip("ABCDE", coef) if not abs(value) <= DEVIATION_MAX_DEG]
    _, b, c, d, e = np.radians(coef)
    slope = 1.0 - (b * np.cos(_H) - c * np.sin(_H) + 2 * d * np.cos(2 * _H) - 2 * e * np.sin(2 * _H))
    if not slope.min() >= MIN_HEADING_SLOPE:
        problems.append(f"the deviation curve folds back (the corrected heading turns at {slope.min():.2g} times the "
                        f"board's rate somewhere, below {MIN_HEADING_SLOPE:g})")
    return problems


def check_bounds(cal, *, force: bool, source: str = "the calibration") -> list[str]:
    """Refuse `cal` (CalibrationRefused, exit 1) when it is outside the bounds; with `force`, return warnings."""
    problems = bound_problems(cal)
    if not problems:
        return []
    if not force:
        raise CalibrationRefused(f"{source} is outside the physical bounds of a magnetometer calibration "
                                 f"({'; '.join(problems)}); no board should take it, so nothing was written "
                                 "(pass --force to use it anyway).")
    return [f"{source} is outside the physical bounds ({'; '.join(problems)}); used anyway because of --force."]
