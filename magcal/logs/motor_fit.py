"""Motor interference: the compass-motor coefficients of a flight log, from its battery current or throttle.

ArduPilot's model (AP_Compass_Backend::correct_field, and pymavlink's tools/magfit_WMM.py, MAVExplorer's MagFit,
which fits it the same way): the field the autopilot uses is the calibrated field plus MOT · c, per axis, in
milligauss, where c is the battery current in amperes (COMPASS_MOTCT = 2, MOT in mG/A) or the throttle 0..1
(COMPASS_MOTCT = 1, mG at full throttle). The motors' own field, which rises with current, is what MOT cancels.

The fit follows MagFit's: each reading's compensated field, S (raw - h) + 0.1 MOT c + o (µT), is turned level
with the autopilot's roll and pitch (the log's ATT or vehicle_attitude), and must show the Earth's field there:
a constant horizontal strength B_h and vertical component B_z. MagFit takes the heading of the expected field
from the reading itself, so the fit does not depend on the yaw, and neither does this one: its residuals are
|horizontal| - B_h and vertical - B_z. B_h and B_z are free (no location or model of the Earth's field is needed),
and so is o, a body-fixed offset the calibration left, so a calibration's small hard-iron error is not read as
motor interference: MOT is what changes with the current. Gauss-Newton least squares. One pass drops
readings more than OUTLIER_SIGMAS robust standard deviations off (a magnet passing, a crash), and it runs again.

Its uncertainty is a delete-one-block jackknife over JACKKNIFE_BLOCKS stretches of time (linearised: each
block's solution one Gauss-Newton step from the full one, so an hour of readings costs one fit) (the readings' errors
last seconds, so reading-by-reading least-squares errors would be far too small). MOT is "determined" when it
differs from the flown value (zero when the vehicle flew without one of this type) by more than chance: its
Mahalanobis distance under the jackknife covariance beyond the 99.9 % point of Hotelling's T² for three axes and
JACKKNIFE_BLOCKS blocks (the covariance is itself estimated from those blocks, so the chi-square point would
call chance "determined" far too often; measured on synthetic flights without interference).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.mavlink.compass import param_name
from magcal.logs.reference_yaw import MAX_GAP_S

MILLIGAUSS_UT = 0.1
CURRENT, THROTTLE = "current", "throttle"
MOTCT = {THROTTLE: 1, CURRENT: 2}  # ArduPilot's COMPASS_MOTCT values
COLUMNS = {CURRENT: "batt_current", THROTTLE: "throttle"}
UNITS = {CURRENT: "mG/A", THROTTLE: "mG at full throttle"}
MIN_READINGS = 100
JACKKNIFE_BLOCKS = 20
OUTLIER_SIGMAS = 4.0
SIGNIFICANCE_P = 0.999
MIN_SPAN = {CURRENT: 1.0, THROTTLE: 0.05}  # the input must vary by at least this (A, or a fraction of throttle)


@dataclass
class MotorFit:
    """The fitted coefficients, or why there are none (`undetermined` says so in one phrase)."""

    kind: str | None  # CURRENT or THROTTLE; None when the log has neither
    mot_mG: np.ndarray | None = None  # per axis, in UNITS[kind]
    se_mG: np.ndarray | None = None
    flown_mG: np.ndarray | None = None  # the compensation the vehicle flew with, of this kind (zero if none)
    distance: float = float("nan")  # Mahalanobis distance of (fit - flown)
    readings: int = 0
    span: float = 0.0  # the input's range (A or throttle fraction) over the readings used
    undetermined: str | None = None  # why it is not determined; None when it is

    @property
    def determined(self) -> bool:
        return self.undetermined is None

    def summary(self) -> dict:
        out = {"input": self.kind, "determined": self.determined, "readings": self.readings,
               "motct": MOTCT.get(self.kind) if self.kind else None, "unit": UNITS.get(self.kind)}
        if self.mot_mG is not None:
            out.update(mot_mG=[round(float(v), 3) for v in self.mot_mG],
                       se_mG=[round(float(v), 3) for v in self.se_mG],
                       flown_mG=[round(float(v), 3) for v in self.flown_mG],
                       distance=round(float(self.distance), 2), input_span=round(float(self.span), 3))
        if self.undetermined:
            out["undetermined"] = self.undetermined
        return out

    def applied_summary(self) -> dict:
        """The summary with `applied_mG`: the compensation the readings get, the fit's when determined, else the
        flown one (which the reader undid in the raw readings)."""
        out = self.summary()
        if self.kind is not None:
            chosen = self.mot_mG if self.determined else self.flown_mG
            out["applied_mG"] = None if chosen is None else [float(v) for v in chosen]
        return out

    def flown_summary(self) -> dict:
        return {**self.summary(), "applied_mG": None if self.flown_mG is None else [float(v) for v in self.flown_mG]}

    def params(self, compass: int) -> dict[str, float]:
        """COMPASS_MOTCT and COMPASS_MOT[n]_X..Z for an ArduPilot parameter file (only when determined)."""
        if not self.determined:
            return {}
        values = {"COMPASS_MOTCT": float(MOTCT[self.kind])}
        values.update({param_name("MOT", compass, a): float(v) for a, v in zip("XYZ", self.mot_mG)})
        return values


def flown_motor(current_cal, kind: str) -> np.ndarray:
    """The COMPASS_MOT values the vehicle flew with for this kind of input (zero when its MOTCT is another)."""
    device = getattr(current_cal, "device", None) or {}
    params = device.get("params") or {}
    compass = int(device.get("compass", 1))
    if device.get("autopilot") != "ardupilot" or int(params.get("COMPASS_MOTCT", 0)) != MOTCT[kind]:
        return np.zeros(3)
    return np.array([float(params.get(param_name("MOT", compass, a), 0.0)) for a in "XYZ"])


def _at_mag_rows(rec, values: np.ndarray) -> np.ndarray:
    """A column sampled on some rows, interpolated to the magnetometer rows (NaN beyond MAX_GAP_S of a sample)."""
    have = np.isfinite(values)
    t_mag = rec.t[rec.has_mag]
    out = np.full(len(t_mag), np.nan)
    if have.sum() < 2:
        return out
    t = rec.t[have]
    after = np.clip(np.searchsorted(t, t_mag), 1, len(t) - 1)
    gap = np.minimum(np.abs(t_mag - t[after - 1]), np.abs(t[after] - t_mag))
    near = gap <= MAX_GAP_S
    out[near] = np.interp(t_mag[near], t, values[have])
    return out


def _input_of(rec) -> tuple[str | None, np.ndarray | None]:
    """Current when the log has it (and it varies), else throttle."""
    for kind in (CURRENT, THROTTLE):
        column = rec.extra.get(COLUMNS[kind])
        if column is None:
            continue
        values = np.asarray(column, dtype=float)
        if np.isfinite(values).sum() >= 2 and np.nanmax(values) - np.nanmin(values) >= MIN_SPAN[kind]:
            return kind, _at_mag_rows(rec, values)
    for kind in (CURRENT, THROTTLE):
        if COLUMNS[kind] in rec.extra:
            return kind, _at_mag_rows(rec, np.asarray(rec.extra[COLUMNS[kind]], dtype=float))
    return None, None


def levelling(roll_deg, pitch_deg) -> np.ndarray:
    """(N, 3, 3) rotations that take a body-frame vector to the level frame (ZYX roll and pitch, no yaw)."""
    r, p = np.radians(np.asarray(roll_deg, dtype=float)), np.radians(np.asarray(pitch_deg, dtype=float))
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    zero = np.zeros_like(r)
    return np.stack([np.stack([cp, sr * sp, cr * sp], axis=-1),
                     np.stack([zero, cr, -sr], axis=-1),
                     np.stack([-sp, sr * cp, cr * cp], axis=-1)], axis=-2)


def _residuals_and_jacobian(params, level, field, c):
    """Residuals (2N: |horizontal| - B_h, then vertical - B_z) and their Jacobian (2N, 8) in the parameters
    (MOT, o, B_h, B_z); written out because the model is this small and a numerical one costs 8 evaluations."""
    mot, offset, b_h, b_z = params[0:3], params[3:6], params[6], params[7]
    levelled = np.einsum("nij,nj->ni", level, field + MILLIGAUSS_UT * c[:, None] * mot + offset)
    horizontal = np.maximum(np.hypot(levelled[:, 0], levelled[:, 1]), 1e-9)
    unit = levelled[:, :2] / horizontal[:, None]
    d_h = np.einsum("nk,nkj->nj", unit, level[:, :2, :])  # d|horizontal| / d(field offset), (N, 3)
    d_z = level[:, 2, :]
    n = len(c)
    jac = np.zeros((2 * n, 8))
    jac[:n, 0:3], jac[:n, 3:6], jac[:n, 6] = d_h * (MILLIGAUSS_UT * c[:, None]), d_h, -1.0
    jac[n:, 0:3], jac[n:, 3:6], jac[n:, 7] = d_z * (MILLIGAUSS_UT * c[:, None]), d_z, -1.0
    return np.concatenate([horizontal - b_h, levelled[:, 2] - b_z]), jac


def _solve(level, field, c, iterations=50):
    """(MOT in mG per unit input, per-reading residual norms in µT, the solution, the Jacobian, the residuals),
    by Gauss-Newton iterations from no compensation (the model is nearly linear: a few steps converge)."""
    levelled = np.einsum("nij,nj->ni", level, field)
    params = np.r_[np.zeros(6), np.median(np.hypot(levelled[:, 0], levelled[:, 1])), np.median(levelled[:, 2])]
    for _ in range(iterations):
        r, jac = _residuals_and_jacobian(params, level, field, c)
        step = np.linalg.lstsq(jac, -r, rcond=None)[0]
        params = params + step
        if np.max(np.abs(step)) < 1e-9 * max(1.0, float(np.max(np.abs(params)))):
            break
    r, jac = _residuals_and_jacobian(params, level, field, c)
    n = len(c)
    return params[0:3], np.hypot(r[:n], r[n:]), params, jac, r


def _jackknife(jac, r, blocks, k):
    """Leave-one-block-out solutions, each one Gauss-Newton step from the full one (the linearised jackknife):
    theta_b = theta + (A - A_b)^-1 J_b^T r_b, with A = J^T J, for the MOT part."""
    a = jac.T @ jac
    rows = np.concatenate([blocks, blocks])  # residuals come as (horizontal, vertical) halves
    out = []
    for b in range(k):
        jb, rb = jac[rows == b], r[rows == b]
        out.append(np.linalg.solve(a - jb.T @ jb, jb.T @ rb)[0:3])
    return np.array(out)


def compensation_uT(rec, motor: dict | None) -> np.ndarray | None:
    """(M, 3) µT that ArduPilot's COMPASS_MOT adds to the corrected field at each magnetometer row, from a motor
    summary's `applied_mG` (what a calibration file's device["motor"] holds: the fitted values when determined,
    else the flown ones); None when there is nothing to apply or the recording lacks the input. Rows without the
    input get none."""
    if not motor or motor.get("input") not in COLUMNS or not np.any(motor.get("applied_mG") or ()):
        return None
    column = rec.extra.get(COLUMNS[motor["input"]])
    if column is None:
        return None
    level = np.nan_to_num(_at_mag_rows(rec, np.asarray(column, dtype=float)))
    return MILLIGAUSS_UT * level[:, None] * np.asarray(motor["applied_mG"], dtype=float)


def compensated(rec, cal, motor: dict | None = None):
    """(`rec` with a motor compensation folded into its raw readings, the input's name), so that cal.correct of a
    reading gives the field ArduPilot uses: corrected + MOT · input. The compensation is `motor` (a summary), by
    default the calibration file's device["motor"]; (rec, None) when there is none to apply. Folded in through
    `cal`'s soft iron, it is exact for `cal` and, for another calibration fitted on the result, off only by that
    one's soft iron relative to this one's (a few percent of the motor term)."""
    motor = motor if motor is not None else (cal.device or {}).get("motor")
    extra = compensation_uT(rec, motor)
    if extra is None:
        return rec, None
    out = rec.select(slice(None))
    out.mag = rec.mag.copy()
    out.mag[rec.has_mag] += extra @ np.linalg.inv(cal.soft_iron).T  # correct(raw') = correct(raw) + extra
    return out, COLUMNS[motor["input"]]


def hotelling_threshold(blocks: int, axes: int = 3) -> float:
    """The Mahalanobis distance that chance exceeds with probability 1 - SIGNIFICANCE_P, for a covariance
    estimated from `blocks` jackknife blocks: sqrt(p (k - 1) / (k - p) F(p, k - p))."""
    from scipy.stats import f as f_dist  # here: scipy.stats costs `fit` a second of start-up, and only logs need it

    return float(np.sqrt(axes * (blocks - 1) / (blocks - axes) * f_dist.ppf(SIGNIFICANCE_P, axes, blocks - axes)))


def fit_motor(rec, cal, ref, flown_cal=None) -> MotorFit:
    """The motor coefficients of `rec` with the calibration `cal` applied; `ref` (reference_yaw.Reference) gives
    the autopilot's attitude at the magnetometer rows; `flown_cal` says what the vehicle flew with."""
    kind, level = _input_of(rec)
    if kind is None:
        return MotorFit(None, undetermined="the log has no battery current or throttle")
    flown = flown_motor(flown_cal, kind) if flown_cal is not None else np.zeros(3)
    if ref is None:
        return MotorFit(kind, flown_mG=flown, undetermined="the log has no autopilot attitude to fit it against")
    level = level[ref.rows]
    use = np.isfinite(level)
    if use.sum() < MIN_READINGS:
        return MotorFit(kind, flown_mG=flown, readings=int(use.sum()),
                        undetermined=f"only {int(use.sum())} readings have both {COLUMNS[kind]} and the attitude "
                                     f"({MIN_READINGS} needed)")
    field = cal.correct(rec.mag[rec.has_mag][ref.rows[use]])
    rot = levelling(ref.roll[use], ref.pitch[use])
    c = level[use]
    span = float(np.ptp(c))
    if span < MIN_SPAN[kind]:
        return MotorFit(kind, flown_mG=flown, readings=int(use.sum()), span=span,
                        undetermined=f"the {kind} hardly changes ({span:.3g} over the flight)")
    resid = _solve(rot, field, c)[1]
    sigma = 1.4826 * np.median(resid)
    keep = resid <= OUTLIER_SIGMAS * max(sigma, 1e-9)
    rot, field, c = rot[keep], field[keep], c[keep]
    mot, _, _, jac, r = _solve(rot, field, c)
    n = len(c)
    k = JACKKNIFE_BLOCKS
    blocks = np.minimum((np.arange(n) * k) // n, k - 1)
    try:
        leave_out = mot + _jackknife(jac, r, blocks, k)
    except np.linalg.LinAlgError:  # a block holds all of the input's variation: nothing to tell MOT by
        return MotorFit(kind, flown_mG=flown, readings=n, span=span,
                        undetermined="the current's changes all fall in one stretch of the flight")
    centred = leave_out - leave_out.mean(axis=0)
    cov = (k - 1) / k * centred.T @ centred
    diff = mot - flown
    try:
        distance = float(np.sqrt(diff @ np.linalg.solve(cov, diff)))
    except np.linalg.LinAlgError:
        distance = 0.0
    result = MotorFit(kind, mot, np.sqrt(np.diag(cov)), flown, distance, n, float(np.ptp(c)))
    threshold = hotelling_threshold(JACKKNIFE_BLOCKS)
    if not distance > threshold:
        what = "the flown compensation" if np.any(flown) else "zero (no compensation)"
        result.undetermined = (f"it does not differ from {what} beyond chance ({distance:.1f} standard errors, "
                               f"{threshold:.1f} needed)")
    return result
