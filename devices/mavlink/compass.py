"""ArduPilot's compass calibration: parameter names, how the field is corrected, and the limits it accepts.

Facts from ArduPilot's libraries/AP_Compass:
- AP_Compass_Backend::correct_field turns the sensor's field into the reported one as
  field = M · (scale · (raw + OFS)) + motor, with M the symmetric matrix [[DIA_X, ODI_X, ODI_Y],
  [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]] (all-zero diagonals count as unset, i.e. 1), scale COMPASS_SCALE
  when Compass::have_scale_factor accepts it (within COMPASS_MIN/MAX_SCALE_FACTOR; 0, the default, is "none"),
  and motor the compass-motor compensation (zero while disarmed at zero throttle). Field and offsets are milligauss.
- Parameters: COMPASS_OFS_X (compass 1), COMPASS_OFS2_X, COMPASS_OFS3_X; likewise DIA, ODI; COMPASS_SCALE,
  COMPASS_SCALE2, COMPASS_SCALE3; COMPASS_DEV_ID, COMPASS_DEV_ID2, ...
- CompassCalibrator::fit_acceptable takes 0.2 < diagonal < 5 and |off-diagonal| < 1; the arming check
  (AP_Arming::compass_checks) refuses to arm when the LENGTH of the offset vector exceeds COMPASS_OFFS_MAX
  (`offsets.length() > get_offsets_max()`), so that is the limit an offset is held to here.
- The motor compensation (COMPASS_MOT × current, MOTCT 2) is added after the matrix, in the corrected frame; a
  calibration fitted to raw readings at a current I is written so that the corrected field is centred at that
  current: M·s·OFS + motor = −soft·hard, i.e. OFS = −hard − soft⁻¹·motor (`motor_mG`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

MILLIGAUSS_PER_UT = 10.0
SCALE_RANGE = (1.0 / 1.5, 1.5)
DIAGONAL_RANGE = (0.2, 5.0)
OFFDIAGONAL_MAX = 1.0
DEFAULT_OFFS_MAX = 1800.0  # COMPASS_OFFS_MAX's default in current ArduPilot, used when a vehicle lacks it


def param_name(base: str, compass: int = 1, axis: str = "") -> str:
    """COMPASS_OFS_X, COMPASS_OFS2_X, COMPASS_SCALE3, COMPASS_DEV_ID2, ..."""
    number = "" if compass == 1 else str(compass)
    return f"COMPASS_{base}{number}" + (f"_{axis}" if axis else "")


def calibration_params(compass: int = 1) -> list[str]:
    """The ten parameters that make up one compass's calibration: OFS, DIA, ODI (x, y, z) and SCALE."""
    return [param_name(base, compass, axis) for base in ("OFS", "DIA", "ODI") for axis in "XYZ"] + \
        [param_name("SCALE", compass)]


def correction_of(params: dict, compass: int = 1) -> tuple[np.ndarray, np.ndarray, float]:
    """(OFS in mG, M, scale) that ArduPilot applies to compass `compass` with these values (defaults where unset)."""
    def get(base: str, axis: str, default: float) -> float:
        return float(params.get(param_name(base, compass, axis), default))

    ofs = np.array([get("OFS", a, 0.0) for a in "XYZ"])
    dia = [get("DIA", a, 1.0) for a in "XYZ"]
    odi = [get("ODI", a, 0.0) for a in "XYZ"]
    if not any(dia):
        dia = [1.0, 1.0, 1.0]
    matrix = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    return ofs, matrix, effective_scale(get("SCALE", "", 0.0))


def effective_scale(scale: float) -> float:
    """The factor ArduPilot multiplies by for a COMPASS_SCALE value (1 when it ignores the value)."""
    return scale if SCALE_RANGE[0] <= scale <= SCALE_RANGE[1] else 1.0


def apply(raw: Any, ofs: Any, matrix: Any, scale: float, motor: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The reported field for rows of raw readings (milligauss)."""
    return (matrix @ (scale * (np.asarray(raw, float) + ofs)).T).T + np.asarray(motor, float)


def undo(field: Any, ofs: Any, matrix: Any, scale: float, motor: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The raw readings behind rows of reported field values (the inverse of `apply`)."""
    corrected = np.linalg.solve(matrix, (np.asarray(field, float) - np.asarray(motor, float)).T).T
    return corrected / scale - np.asarray(ofs, float)


def as_hard_soft(params: dict, compass: int = 1, motor_mG: Any = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The calibration in magcal's form, corrected = soft @ (raw - hard) (µT): soft = scale · M and
    hard = -OFS - soft⁻¹ · motor (just -OFS without motor compensation)."""
    ofs, matrix, scale = correction_of(params, compass)
    soft = scale * matrix
    motor = np.linalg.solve(soft, np.asarray(motor_mG, float))
    return (-ofs - motor) / MILLIGAUSS_PER_UT, soft


def params_for(hard_uT: Any, soft: Any, scale_param: float, compass: int = 1,
               motor_mG: Any = (0.0, 0.0, 0.0)) -> dict[str, float]:
    """The OFS/DIA/ODI values that make ArduPilot apply magcal's (hard, soft) at the motor offset `motor_mG`,
    keeping COMPASS_SCALE as it is.

    `soft` must be symmetric (ArduPilot has no other form); the caller checks with `problems`."""
    soft_m = np.asarray(soft, float).reshape(3, 3)
    ofs = -np.asarray(hard_uT, float) * MILLIGAUSS_PER_UT - np.linalg.solve(soft_m, np.asarray(motor_mG, float))
    m = soft_m / effective_scale(scale_param)
    values = {param_name("OFS", compass, a): float(v) for a, v in zip("XYZ", ofs)}
    values.update({param_name("DIA", compass, a): float(m[i, i]) for i, a in enumerate("XYZ")})
    values.update({param_name("ODI", compass, a): float(m[i, j]) for a, (i, j) in zip("XYZ", ((0, 1), (0, 2), (1, 2)))})
    return values


def problems(hard_uT: Any, soft: Any, params: dict, compass: int = 1, motor_mG: Any = (0.0, 0.0, 0.0)) -> list[str]:
    """Why ArduPilot would refuse (hard, soft), as short phrases; [] when it fits its form and limits."""
    soft = np.asarray(soft, float).reshape(3, 3)
    out = []
    if not np.allclose(soft, soft.T, rtol=0, atol=1e-6 * max(1.0, float(np.abs(soft).max()))):
        out.append("its soft-iron matrix is not symmetric, and ArduPilot holds only a symmetric one "
                   "(COMPASS_DIA/ODI)")
    try:
        values = params_for(hard_uT, 0.5 * (soft + soft.T), params.get(param_name("SCALE", compass), 0.0), compass,
                            motor_mG)
    except np.linalg.LinAlgError:
        return [*out, "its soft-iron matrix is singular"]
    offs_max = float(params.get("COMPASS_OFFS_MAX", DEFAULT_OFFS_MAX))
    ofs = np.array([values[param_name("OFS", compass, a)] for a in "XYZ"])
    if not float(np.linalg.norm(ofs)) <= offs_max:  # AP_Arming: offsets.length() > offsets_max fails
        names = "/".join(param_name("OFS", compass, a) for a in "XYZ")
        out.append(f"{names} would be ({ofs[0]:.0f}, {ofs[1]:.0f}, {ofs[2]:.0f}) mG, {np.linalg.norm(ofs):.0f} mG "
                   f"long, beyond COMPASS_OFFS_MAX ({offs_max:.0f}), so the vehicle would refuse to arm")
    for name, value in values.items():
        base = name.split("_")[1].rstrip("23")
        if base == "DIA" and not DIAGONAL_RANGE[0] < value < DIAGONAL_RANGE[1]:
            out.append(f"{name} would be {value:.3f}, outside ArduPilot's {DIAGONAL_RANGE[0]:g}..{DIAGONAL_RANGE[1]:g}")
        elif base == "ODI" and not abs(value) < OFFDIAGONAL_MAX:
            out.append(f"{name} would be {value:.3f}, beyond ArduPilot's ±{OFFDIAGONAL_MAX:g}")
    return out
