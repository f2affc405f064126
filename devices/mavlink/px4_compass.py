"""PX4's magnetometer calibration: parameter names, how the field is corrected, and back.

Facts from PX4-Autopilot's src/lib/sensor_calibration (Magnetometer.hpp/.cpp, Utilities.cpp) and its parameter
docs (src/modules/sensors/sensor_params_mag*.c):
- Magnetometer::Correct turns the driver's field (sensor_mag, gauss, sensor frame) into the body frame as
  corrected = R · (S · ((raw + power · COMP) − OFF)), with OFF = CAL_MAGn_{X,Y,Z}OFF (gauss), S the symmetric
  matrix with CAL_MAGn_{X,Y,Z}SCALE on its diagonal and CAL_MAGn_{X,Y,Z}ODIAG as its (0,1), (0,2), (1,2) terms,
  and R the rotation: CAL_MAGn_ROT for an external compass, the board rotation (SENS_BOARD_ROT) for an internal one
  (whose CAL_MAGn_ROT reads -1).
- COMP is CAL_MAGn_{X,Y,Z}COMP, scaled by `power`, which CAL_MAG_COMP_TYP chooses: 0 none, 1 throttle (0..1, COMP
  in gauss), 2 and 3 the current of battery 0 and 1 in kA (COMP in gauss per kA).
- Calibration slots n = 0..3 hold CAL_MAGn_ID (the device id the slot belongs to) and CAL_MAGn_PRIO (0 disables,
  50 internal and 75 external by default). Older PX4 (before the ODIAG terms, e.g. 1.5-1.8) applied the same
  form with a diagonal S.
"""

from __future__ import annotations

from typing import Any

import numpy as np

GAUSS_PER_UT = 0.01
COMPENSATION_TYPES = {0: "none", 1: "throttle", 2: "current of battery 0", 3: "current of battery 1"}


def param_name(slot: int, name: str, axis: str = "") -> str:
    """CAL_MAG0_XOFF, CAL_MAG1_ZSCALE, CAL_MAG0_ID, CAL_MAG2_ROT, ... (slots count from 0, as PX4 does)."""
    return f"CAL_MAG{slot}_{axis}{name}"


def calibration_params(slot: int = 0) -> list[str]:
    """The twelve parameters of one slot's correction: OFF, SCALE, ODIAG and COMP for x, y and z."""
    return [param_name(slot, name, axis) for name in ("OFF", "SCALE", "ODIAG", "COMP") for axis in "XYZ"]


def correction_of(params: dict[str, Any], slot: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(OFF in gauss, S, COMP) that PX4 applies with these parameter values (its defaults where one is absent)."""
    def vector(name: str, default: float) -> np.ndarray:
        return np.array([float(params.get(param_name(slot, name, a), default)) for a in "XYZ"])

    scale, odiag = vector("SCALE", 1.0), vector("ODIAG", 0.0)
    s = np.diag(scale)
    for (i, j), value in zip(((0, 1), (0, 2), (1, 2)), odiag):
        s[i, j] = s[j, i] = value
    return vector("OFF", 0.0), s, vector("COMP", 0.0)


def apply(raw: Any, offset: Any, scale: Any, rotation: Any = None, power: Any = 0.0,
          comp: Any = (0, 0, 0)) -> np.ndarray:
    """The corrected body-frame field (gauss) for rows of raw sensor-frame readings (gauss); `power` per row or one."""
    raw = np.asarray(raw, float) + np.asarray(power, float).reshape(-1, 1) * np.asarray(comp, float)
    body = (np.asarray(scale, float) @ (raw - np.asarray(offset, float)).T).T
    return body if rotation is None else (np.asarray(rotation, float) @ body.T).T


def undo(field: Any, offset: Any, scale: Any, rotation: Any = None, power: Any = 0.0,
         comp: Any = (0, 0, 0)) -> np.ndarray:
    """The raw sensor-frame readings behind rows of corrected fields (the inverse of `apply`)."""
    field = np.asarray(field, float)
    sensor = field if rotation is None else (np.asarray(rotation, float).T @ field.T).T
    raw = np.linalg.solve(np.asarray(scale, float), sensor.T).T + np.asarray(offset, float)
    return raw - np.asarray(power, float).reshape(-1, 1) * np.asarray(comp, float)


def as_hard_soft(params: dict[str, Any], slot: int = 0, rotation: Any = None,
                 power: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The calibration in magcal's body-frame form, corrected = soft @ (raw_body − hard) (µT), where raw_body is
    the driver's reading turned into the body frame by R: hard = R · (OFF − power · COMP), soft = R · S · Rᵀ
    (`power`: the compensation's input, e.g. the battery current in kA, during the turn; 0 without one)."""
    offset, scale, comp = correction_of(params, slot)
    r = np.eye(3) if rotation is None else np.asarray(rotation, float)
    return r @ (offset - power * comp) / GAUSS_PER_UT, r @ scale @ r.T


def params_for(hard_uT: Any, soft: Any, slot: int = 0, rotation: Any = None, power: float = 0.0,
               comp: Any = (0.0, 0.0, 0.0)) -> dict[str, float]:
    """The OFF/SCALE/ODIAG values that make PX4 apply magcal's (hard, soft) at `power` with the slot's COMP
    (OFF = Rᵀ · hard + power · COMP); `soft` must be symmetric."""
    r = np.eye(3) if rotation is None else np.asarray(rotation, float)
    offset = r.T @ np.asarray(hard_uT, float) * GAUSS_PER_UT + power * np.asarray(comp, float)
    s = r.T @ np.asarray(soft, float).reshape(3, 3) @ r
    values = {param_name(slot, "OFF", a): float(v) for a, v in zip("XYZ", offset)}
    values.update({param_name(slot, "SCALE", a): float(s[i, i]) for i, a in enumerate("XYZ")})
    values.update({param_name(slot, "ODIAG", a): float(s[i, j])
                   for a, (i, j) in zip("XYZ", ((0, 1), (0, 2), (1, 2)))})
    return values
