"""Physical bounds of a calibration that a real board can have; the one place their numbers live on the host.

`fit`, `export`, `flash` and `restore` (and every write into a board) refuse a calibration outside them, exit 1,
unless `--force`, which turns the refusal into a warning. The limits follow ArduPilot's compass calibration
(libraries/AP_Compass/CompassCalibrator.cpp, fit_acceptable(), and AP_Compass.cpp's COMPASS_OFFS_MAX):

- hard iron: each component within ±180 µT, ArduPilot's default COMPASS_OFFS_MAX of 1800 mGauss
  (AP_COMPASS_OFFSETS_MAX_DEFAULT). A larger offset means a magnet beside the sensor or a unit mix-up.
- soft iron diagonal strictly between 0.2 and 5.0, and every off-diagonal term of magnitude below 1.0
  ("the absolute of a sine/cosine cannot be greater than 1"), as fit_acceptable() checks.
- soft-iron condition number at most 25 = 5.0 / 0.2: the widest axis ratio the diagonal limits allow on their
  own, applied to the matrix's singular values so that a rotated ellipsoid gets no more than an axis-aligned one.
- field strength 15-95 µT, ArduPilot's FIELD_RADIUS_MIN/MAX of 150/950 mGauss: the Earth's field at the surface
  is 22-67 µT (World Magnetic Model), so this leaves room for a mildly disturbed room but not for a field in the
  wrong unit (gauss or mGauss read as µT). A planar (2-D) calibration's field is the horizontal component, which
  goes to zero near the magnetic poles, so only the upper limit applies to it. An unknown field (NaN) passes.
"""

from __future__ import annotations

import math

import numpy as np

from magcal.errors import CalibrationRefused

HARD_IRON_MAX_UT = 180.0
SOFT_IRON_DIAGONAL = (0.2, 5.0)        # exclusive at both ends
SOFT_IRON_OFF_DIAGONAL_MAX = 1.0       # exclusive
SOFT_IRON_CONDITION_MAX = SOFT_IRON_DIAGONAL[1] / SOFT_IRON_DIAGONAL[0]
FIELD_RANGE_UT = (15.0, 95.0)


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
    condition = float(np.linalg.cond(soft))
    if not condition <= SOFT_IRON_CONDITION_MAX:
        problems.append(f"soft-iron condition number {condition:.3g} is above {SOFT_IRON_CONDITION_MAX:g}")
    field = float(cal.field_uT)
    planar = cal.heading_mode == "2d"
    low_field = 0.0 if planar else FIELD_RANGE_UT[0]
    if not math.isnan(field) and not low_field < field <= FIELD_RANGE_UT[1]:
        span = f"0-{FIELD_RANGE_UT[1]:g} µT (horizontal field)" if planar else \
            f"{FIELD_RANGE_UT[0]:g}-{FIELD_RANGE_UT[1]:g} µT"
        problems.append(f"field {field:.4g} µT is outside {span}")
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
