"""The paper's sinusoidal fit (eq. 7) in the frames of docs/design.md:

    mx = x_off + kx cos(phi + a1),    my = y_off - ky sin(phi + a2)

with phi the gyro's rotation angle. The model is fitted by least squares (scipy's least_squares, started from the
exact solution of its linear form on all readings, which it then polishes on the turn's reading budget,
`magcal.fit.budget.yaw_budget`). The
heading offset is the circular mean of a1 and a2; what is left of each phase, with kx and ky, is a 2x2 matrix K that
maps (cos psi, sin psi) to the centred field, so H diag(1, -1) K^-1 maps the centred (mx, my) back to (H cos psi,
-H sin psi): a hard iron (x_off, y_off, 0) and a general 2x2 soft-iron block. The session heading is that
correction applied to the session's own readings.
"""

from __future__ import annotations

import numpy as np
from magcal.angles import wrap_180, wrap_360
from magcal.fit.budget import yaw_budget
from magcal.fit.common import (FitData, FitResult, calibration_heading, field_spread, heading_rms_vs_gyro,
                               make_calibration)
from magcal.fit.lsq import levenberg_marquardt
from magcal.fit.quality import Gates
from magcal.threads import single_threaded_blas

MAX_AMPLITUDE_RATIO = 3.0
MAX_PHASE_SPLIT_DEG = 45.0


def model(params: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x_off, y_off, kx, ky, a1, a2 = params
    return x_off + kx * np.cos(phi + a1), y_off - ky * np.sin(phi + a2)


def linear_start(mx, my, phi, sw) -> np.ndarray:
    """Eq. 7 is linear in (offset, k cos a, k sin a): solve that first."""
    design = np.column_stack([np.ones_like(phi), np.cos(phi), np.sin(phi)]) * sw[:, None]
    x_off, p, q = np.linalg.lstsq(design, mx * sw, rcond=None)[0]  # p = kx cos a1, q = -kx sin a1
    y_off, r, s = np.linalg.lstsq(design, my * sw, rcond=None)[0]  # r = -ky sin a2, s = -ky cos a2
    return np.array([x_off, y_off, np.hypot(p, q), np.hypot(r, s), np.arctan2(-q, p), np.arctan2(-r, -s)])


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False) -> FitResult:
    gates = Gates("sinusoidal", force)
    quality = gates.level_turn(data)
    mx, my, phi, sw = data.mag[:, 0], data.mag[:, 1], data.yaw, np.sqrt(data.weight)

    start = linear_start(mx, my, phi, sw)
    pick = yaw_budget(phi)  # the polish only refines the exact linear solution: the turn's budget is enough
    phi_p, mx_p, my_p, sw_p = phi[pick], mx[pick], my[pick], sw[pick]

    def residual(params):
        px, py = model(params, phi_p)
        return np.concatenate([(px - mx_p) * sw_p, (py - my_p) * sw_p])

    def jacobian(params):
        _, _, kx, ky, a1, a2 = params
        jac = np.zeros((2 * len(phi_p), 6))
        n = len(phi_p)
        jac[:n, 0] = 1.0
        jac[:n, 2] = np.cos(phi_p + a1)
        jac[:n, 4] = -kx * np.sin(phi_p + a1)
        jac[n:, 1] = 1.0
        jac[n:, 3] = -np.sin(phi_p + a2)
        jac[n:, 5] = -ky * np.cos(phi_p + a2)
        return jac * np.concatenate([sw_p, sw_p])[:, None]

    solution = levenberg_marquardt(residual, jacobian, start)
    x_off, y_off, kx, ky, a1, a2 = solution.x
    if kx < 0:
        kx, a1 = -kx, a1 + np.pi
    if ky < 0:
        ky, a2 = -ky, a2 + np.pi
    offset = np.arctan2(np.sin(a1) + np.sin(a2), np.cos(a1) + np.cos(a2))  # circular mean of the two phases
    d1, d2 = wrap_180(np.degrees([a1 - offset, a2 - offset]))
    d1, d2 = np.radians(d1), np.radians(d2)
    k = np.array([[kx * np.cos(d1), -kx * np.sin(d1)], [-ky * np.sin(d2), -ky * np.cos(d2)]])
    field = float(np.sqrt(kx * ky))
    problems = []
    if max(kx, ky) > MAX_AMPLITUDE_RATIO * max(min(kx, ky), 1e-9):
        problems.append(f"amplitudes kx {kx:.1f} and ky {ky:.1f} µT differ more than {MAX_AMPLITUDE_RATIO}x")
    if abs(np.degrees(d1 - d2)) > MAX_PHASE_SPLIT_DEG:
        problems.append(f"phases differ by {abs(np.degrees(d1 - d2)):.0f}° (over {MAX_PHASE_SPLIT_DEG:.0f}°)")
    if not 2.0 <= field <= 200.0:
        problems.append(f"horizontal field {field:.1f} µT outside 2-200 µT")
    quality["bound_problems"] = gates.bounds(problems)
    if np.cos(d1 - d2) <= 0.05 or field <= 0:
        gates.impossible("its mx and my phases are a quarter turn or more apart, so the field would be mirrored")
    w2 = field * np.diag([1.0, -1.0]) @ np.linalg.inv(k)
    soft = np.eye(3)
    soft[:2, :2] = w2
    corrected_xy = (data.mag[:, :2] - [x_off, y_off]) @ w2.T
    quality["field_spread"] = gates.field_steady(field_spread(corrected_xy))
    px, py = model(solution.x, phi)
    quality["fit_rms_uT"] = float(np.sqrt(np.mean(np.concatenate([px - mx, py - my]) ** 2)))
    cal = make_calibration([x_off, y_off, 0.0], soft, np.zeros(5), "2d", field, np.nan, "sinusoidal", {})
    heading = calibration_heading(cal, data)
    quality["est_heading_rms_deg"] = heading_rms_vs_gyro(heading, data.yaw, data.weight)
    quality["heading_offset_deg"] = float(wrap_360(np.degrees(offset)))
    cal.quality = dict(quality)
    gyro_heading = wrap_360(np.degrees(phi + offset))
    return FitResult(cal, data.t, heading, "sinusoidal", quality=quality, warnings=gates.warnings,
                     gyro_heading=gyro_heading)
