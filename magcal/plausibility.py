"""Is this recording physically possible? Checks run on every Recording before any fit (`magcal.fit.preparation`).

A fit minimises whatever it is given: a still board, a field in gauss or a gyro in degrees per second all give
numbers, and none of them a calibration. Each check below compares the recording with a fact of physics that holds
for every board anywhere on the Earth's surface, with a generous margin, and refuses in one sentence
naming the likely cause, when the recording cannot be right: ImplausibleRecording (an InputDataError, exit 2) for
wrong units, times or axes, NoCalibrationMotion (a CalibrationRefused, exit 1) when the board did not turn or the
magnetometer did not follow it:

- enough readings to fit at all (MIN_MAG_READINGS);
- time strictly increasing (the recording reader's own check, `magcal.recording.check_times`) and in seconds;
- a magnetometer that varies (not stuck, not all zeros) and is not normalised to a constant length;
- a field strength in µT (the Earth's field is 22-67 µT at the surface; gauss, milligauss, tesla, nanotesla named);
- an accelerometer in m/s² (|a| about 9.8 where the board is still; g and milli-g named);
- real motion: the gyro turned the board and the field moved with it, in absolute terms (degrees, µT);
- the field turns with the gyro at the gyro's own rate and the right way round (rad/s, right-handed axes).

The thresholds are physical bounds widened by a factor of about two to three, not fitted to any data set; each
states its reason beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.axes import format_axes  # the one spelling of an axis map (body = map @ readings)
from magcal.ekf import StillLimits
from magcal.errors import CalibrationRefused, InputDataError
from magcal.recording import check_times

MIN_MAG_READINGS = 20  # fewer readings than a 9-parameter ellipsoid plus the held-out evidence can use

# Sample interval: IMUs sample at ~1 Hz (a slow logger) to ~10 kHz. A median interval beyond MAX_INTERVAL_S means
# the times are not seconds (ms, µs or ns give 10^3, 10^6, 10^9 times the true interval).
MAX_INTERVAL_S = 2.0

# Field strength. The Earth's field at the surface is 22-67 µT (WMM); a raw reading adds the board's hard iron (the
# bounds allow 600 µT per axis, magcal.bounds) and soft iron scales it by up to a few times. So over a motion the
# largest raw magnitude is at least a few µT and at most ~1400 µT; the limits are wider still.
MIN_RAW_FIELD_UT = 5.0
MAX_RAW_FIELD_UT = 2000.0
# The readings' radius about their centre (the field itself, hard iron removed) while the board turns: the total
# field for a 3-D motion, the horizontal field for a level turn; 95 µT is ArduPilot's FIELD_RADIUS_MAX, doubled.
MAX_RADIUS_UT = 200.0

# A magnetometer whose magnitude does not change by more than this fraction while its direction changes has been
# normalised by its driver: a real sensor's noise alone (>= 0.1 µT on ~50 µT) moves it by ~0.2 %.
CONSTANT_MAGNITUDE_SPREAD = 1e-3
EARTH_FIELD_UT = (15.0, 95.0)  # FIELD_RANGE_UT of the firmware record: a constant magnitude inside it is a real field

# Accelerometer: |a| is g = 9.78-9.83 m/s² at rest, and its median stays near g through hand-held motion and
# flight (accelerations average out). In g it reads ~1, in milli-g ~1000.
ACCEL_RANGE = (6.0, 14.0)

# Motion. A still board's magnetometer moves by its noise (a few tenths of a µT, so a 1st-99th percentile range of
# ~2 µT); a turn through 45° moves the horizontal field (>= ~10 µT at any inhabited place) by at least 7 µT.
MIN_FIELD_RANGE_UT = 5.0
MIN_TURN_DEG = 45.0
WINDOW_S = 1.0  # the gyro is integrated in windows this long
TURN_HORIZON_S = 30.0  # the longest stretch one net turn is measured over (a circle takes 15-30 s when calibrating)
# A quiet window turning slower than this is the gyro's offset, faster is a turn: the still detector's own limit
# (magcal.ekf.StillLimits.rate_max, 5.7 °/s: above consumer MEMS zero-rate offsets, below a 15-30 °/s turn).
MAX_BIAS_DPS = math.degrees(StillLimits().rate_max)
# Between MIN_FIELD_RANGE_UT and CLEAR_FIELD_RANGE_UT the field's motion may be a hand's sway (±3° of a 50 µT field
# moves it ~5 µT); a field range above CLEAR_FIELD_RANGE_UT without a gyro turn is a disturbance, not motion.
CLEAR_FIELD_RANGE_UT = 15.0

# Gyro against field: the field seen by the board turns at minus the board's rate, d m/dt = -w x (m - c) for a
# hard-iron centre c; the fitted ratio k is 1 for rad/s and right-handed axes. Soft iron (<= ~2x) and noise move it
# a little; degrees per second give 1/57.3, milliseconds 1/1000, a mirrored magnetometer -1.
GYRO_RATIO_RANGE = (0.4, 2.5)
STEP_S = 0.1  # time between the two readings of each pair in the fit
MAX_PAIRS = 20_000  # evenly spread pairs are plenty for 4 or 18 unknowns, and bound the work on a long recording
MIN_EXPLAINED = 0.1  # the rotation model must explain this share of the field's change before it is trusted
MIN_AXIS_SHARE = 0.05  # the least-turned axis's share of the turning for the 3-D fit (else: one axis, k only)
MAX_AXIS_MISFIT = 0.5  # how far A / scale may be from a signed permutation (Frobenius) to name one


class ImplausibleRecording(InputDataError):
    """A recording that no real board, held and turned on the Earth, could have produced: wrong units, times or
    axes (exit 2, like any malformed input)."""


class NoCalibrationMotion(CalibrationRefused):
    """A possible recording that holds no calibration: the board did not turn, or the magnetometer did not follow
    it (exit 1, as `calibrate` refuses a turn that was not made)."""


def check_recording(rec, motion: bool = True) -> None:
    """Refuse `rec` (a magcal.recording.Recording) when it cannot be a real calibration motion (see the module).

    motion=False keeps only the checks of units, times and axes, for commands that need no turn (`heading`: a
    board lying still has a heading too)."""
    source = rec.source
    rows = np.flatnonzero(rec.has_mag)
    if rows.size < MIN_MAG_READINGS:
        raise ImplausibleRecording(
            f"{source} has {rows.size} magnetometer reading(s); a fit needs at least {MIN_MAG_READINGS} (record "
            "the whole calibration motion, a few seconds at least).")
    check_times(rec.t, source)
    _check_interval(rec)
    mag = rec.mag[rows]
    if motion:
        _check_not_stuck(mag, source)
    _check_not_normalised(mag, source)
    _check_raw_strength(mag, source)
    _check_accelerometer(rec.accel, source)
    turned_deg = _gyro_turn_deg(rec.t, rec.gyro)
    if motion:
        _check_motion(mag, turned_deg, source)
    if turned_deg >= MIN_TURN_DEG:
        _check_radius(mag, source)
    _check_gyro_against_field(rec, rows, turned_deg)


# ---------------------------------------------------------------------------------------------------------------


def _check_interval(rec):
    dt = float(np.median(np.diff(rec.t)))
    if dt > MAX_INTERVAL_S:
        unit = "milliseconds (divide t by 1000)" if dt < 1e3 * MAX_INTERVAL_S else \
            "microseconds (divide t by 10^6)" if dt < 1e6 * MAX_INTERVAL_S else "nanoseconds (divide t by 10^9)"
        raise ImplausibleRecording(
            f"{rec.source}: the median time between rows is {dt:.4g}, which as seconds would be a rate of "
            f"{1 / dt:.3g} Hz; the t column looks like {unit}, and it must be in seconds.")


def _check_not_stuck(mag, source):
    if not np.any(mag):
        raise NoCalibrationMotion(f"{source}: every magnetometer reading is exactly zero, so the magnetometer is "
                                   "off or not connected; check its wiring and driver, then record again.")
    if not np.any(np.ptp(mag, axis=0)):
        raise NoCalibrationMotion(f"{source}: every magnetometer reading is the same {_vec(mag[0])}, so the "
                                   "magnetometer is stuck (no new readings); check its driver, then record again.")


def _check_not_normalised(mag, source):
    norm = np.linalg.norm(mag, axis=1)
    mean = float(np.mean(norm))
    spread = float(np.std(norm)) / mean if mean > 0 else 0.0
    if spread >= CONSTANT_MAGNITUDE_SPREAD or EARTH_FIELD_UT[0] <= mean <= EARTH_FIELD_UT[1]:
        return
    if _direction_spread_deg(mag) < 10.0:
        return  # a still board's constant reading is the motion check's to refuse
    raise ImplausibleRecording(
        f"{source}: the magnetometer's magnitude stays at {mean:.4g} (within {100 * spread:.2g} %) while its "
        "direction changes, so its driver normalises the readings; record the raw magnetometer in µT instead.")


def _check_raw_strength(mag, source):
    strength = float(np.percentile(np.linalg.norm(mag, axis=1), 95))
    if strength < MIN_RAW_FIELD_UT:
        guess = _unit_guess(strength, (("gauss (multiply by 100)", 100.0), ("tesla (multiply by 10^6)", 1e6)))
        raise ImplausibleRecording(
            f"{source}: the magnetometer reads at most {strength:.3g}, far below the Earth's field of 22-67 µT; "
            f"the readings look like {guess}, and mx,my,mz must be in µT.")
    if strength > MAX_RAW_FIELD_UT:
        guess = _unit_guess(strength, (("milligauss (divide by 10)", 0.1), ("nanotesla (divide by 1000)", 1e-3)))
        raise ImplausibleRecording(
            f"{source}: the magnetometer reads up to {strength:.4g}, far above the Earth's field of 22-67 µT even "
            f"with a board's hard iron; the readings look like {guess}, and mx,my,mz must be in µT.")


def _unit_guess(value, candidates):
    """The candidate unit whose conversion puts `value` nearest a plausible raw field (~50 µT), or 'raw counts'."""
    scored = [(abs(math.log10(value * factor / 50.0)), name) for name, factor in candidates if value > 0]
    best = min(scored, default=(math.inf, ""))
    return best[1] if best[0] < 1.5 else "raw sensor counts or another unit"


def _check_accelerometer(accel, source):
    norm = float(np.median(np.linalg.norm(accel, axis=1)))
    low, high = ACCEL_RANGE
    if low <= norm <= high:
        return
    if 0.6 <= norm <= 1.4:
        unit = " in g (multiply by 9.80665)"
    elif 600 <= norm <= 1400:
        unit = " in milli-g (multiply by 0.00980665)"
    elif norm == 0:
        unit = "; it reads zero, so the recording has no accelerometer data"
    else:
        unit = ", not in m/s²"
    raise ImplausibleRecording(
        f"{source}: the accelerometer's magnitude is {norm:.4g} (median), where gravity alone gives 9.8 m/s²; "
        f"it looks{unit}, and ax,ay,az must be in m/s².")


def _gyro_turn_deg(t, gyro) -> float:
    """The largest net angle the gyro turned the board through within any TURN_HORIZON_S (degrees).

    Net, not summed: a hand holding a board still sways by a degree or two back and forth, which a sum of angles
    would count as turning. The gyro's offset (a MEMS gyro's reaches a few °/s) is the median rate of the WINDOW_S
    windows slower than MAX_BIAS_DPS (faster is motion, not offset), and the horizon limits what a remaining offset
    error can add.
    """
    from magcal.fit.common import gyro_orientation  # here: magcal.fit imports this module at its front door

    dt = np.diff(t, prepend=t[0])
    window = np.floor((t - t[0]) / WINDOW_S).astype(np.int64)
    turn = np.stack([np.bincount(window, weights=gyro[:, i] * dt) for i in range(3)], axis=1)  # rad per window
    span = np.bincount(window, weights=dt)
    full = span > 0.5 * WINDOW_S
    if full.any():
        rates = turn[full] / span[full][:, None]
        slow = rates[np.linalg.norm(rates, axis=1) < math.radians(MAX_BIAS_DPS)]
        if len(slow):  # the median over the slow windows: a hand's sway averages out, one window's would not
            turn = turn - np.median(slow, axis=0) * span[:, None]
    orientation = gyro_orientation(np.arange(len(turn) + 1, dtype=float), np.vstack([np.zeros(3), turn]))
    reach = max(1, int(round(TURN_HORIZON_S / WINDOW_S)))
    largest = 0.0
    for lag in range(1, min(reach, len(orientation) - 1) + 1):
        relative = np.einsum("nji,njk->nik", orientation[:-lag], orientation[lag:])
        cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        largest = max(largest, float(np.degrees(np.arccos(cos)).max()))
    return largest


def _direction_spread_deg(mag) -> float:
    """The largest angle between a reading's direction and the readings' mean direction (degrees)."""
    unit = mag / np.maximum(np.linalg.norm(mag, axis=1, keepdims=True), 1e-300)
    mean = unit.mean(axis=0)
    mean /= max(float(np.linalg.norm(mean)), 1e-300)
    return float(np.degrees(np.arccos(np.clip(np.percentile(unit @ mean, 1), -1.0, 1.0))))


def _check_motion(mag, turned_deg, source):
    field_range = float(np.max(np.percentile(mag, 99, axis=0) - np.percentile(mag, 1, axis=0)))
    if turned_deg < MIN_TURN_DEG and field_range < CLEAR_FIELD_RANGE_UT:
        raise NoCalibrationMotion(
            f"{source}: the board did not turn (the gyro turned {turned_deg:.0f}° at most, the field moved "
            f"{field_range:.2g} µT); a fit needs at least a full level turn, so record again turning the board.")
    if field_range < MIN_FIELD_RANGE_UT:
        raise NoCalibrationMotion(
            f"{source}: the gyro turned {turned_deg:.0f}° but the magnetometer moved only {field_range:.2g} µT: it "
            "does not follow the board (stuck, or on another board), or the board was still and the gyro's offset is "
            "large; check the magnetometer, then record again turning the board.")
    if turned_deg < MIN_TURN_DEG:
        raise NoCalibrationMotion(
            f"{source}: the field moved {field_range:.3g} µT while the gyro turned only {turned_deg:.0f}°, so the "
            "board did not turn (a magnet or steel moving near a still board, or a gyro that is not recorded); "
            "record again turning the board away from steel.")


def _check_radius(mag, source):
    """While the board turns, the readings' distance from their centre is the field itself (hard iron removed)."""
    centre = 0.5 * (np.percentile(mag, 1, axis=0) + np.percentile(mag, 99, axis=0))
    radius = float(np.median(np.linalg.norm(mag - centre, axis=1)))
    if radius > MAX_RADIUS_UT:
        guess = _unit_guess(radius, (("milligauss (divide by 10)", 0.1), ("nanotesla (divide by 1000)", 1e-3)))
        raise ImplausibleRecording(
            f"{source}: the field the board turned through has a radius of {radius:.4g}, several times the Earth's "
            f"22-67 µT; the readings look like {guess}, and mx,my,mz must be in µT.")


def _check_gyro_against_field(rec, rows, turned_deg):
    """The field must turn at minus the gyro's rate (d m/dt = -w x (m - c)): fit the ratio and check it."""
    source = rec.source
    fit = rotation_fit(rec, rows)
    if fit is None:
        return
    if fit.axes is not None and not np.array_equal(fit.axes, np.eye(3)):
        raise ImplausibleRecording(
            f"{source}: the field turns about other axes than the gyro, so the magnetometer's axes are swapped, "
            f"mirrored or turned against the IMU's; the map that fixes it is axes=imu:x,y,z;mag:"
            f"{format_axes(fit.axes.T)} (for a recording file: mx,my,mz := that map of the columns), then fit "
            "again.")
    ratio = fit.scale
    low, high = GYRO_RATIO_RANGE
    if fit.axes is None and -high <= ratio <= -low:
        raise ImplausibleRecording(
            f"{source}: the field turns the same way as the gyro instead of against it, so the magnetometer's axes "
            "are mirrored against the IMU's (one axis flipped, or two swapped, e.g. axes=imu:x,y,z;mag:x,-y,z or "
            "mag:y,x,z); record again with the board's axes= map corrected, or correct the mx,my,mz columns.")
    if low <= ratio <= high:
        return
    times = 1.0 / abs(ratio) if ratio != 0 else math.inf
    for factor, cause in ((math.degrees(1.0), "the gyro is in degrees per second (gx,gy,gz must be in rad/s)"),
                          (1e3, "the times are in milliseconds (t must be in seconds)"),
                          (1e3 * math.degrees(1.0), "the gyro is in degrees per second and the times in milliseconds"),
                          (1e6, "the times are in microseconds (t must be in seconds)")):
        if factor / 2.5 <= times <= factor * 2.5:
            raise ImplausibleRecording(
                f"{source}: the gyro turns the board {times:.3g} times as far as the field turns; {cause}.")
    raise ImplausibleRecording(
        f"{source}: the field turns {abs(ratio):.3g} times as far as the gyro says the board did (it must be about "
        "1); the gyro (rad/s), the times (s) or the magnetometer are in the wrong unit or from different boards.")


@dataclass
class RotationFit:
    """How the field turned against the gyro: `scale` is 1 for a right unit and handedness (negative: mirrored);
    `axes` the magnetometer's axes in the IMU's (readings = axes @ body) when a 3-D motion showed them, else None."""

    scale: float
    explained: float
    axes: np.ndarray | None


def rotation_fit(rec, rows) -> RotationFit | None:
    """Fit  m[j+lag] - m[j] = -(A phi_j) x (m̄_j - c)  over readings ~STEP_S apart, where phi_j is the gyro
    integrated between them (rad, with the recording's own times) and m̄_j their midpoint.

    With rotation about every axis, A is a general 3x3 matrix (linear with B = [c]x A: 18 unknowns); A = det(P) P
    for a magnetometer whose axes are P times the IMU's. With a turn about one axis only (a level turn) A = k I:
    k and c, four unknowns. None when the fit explains too little of the field's change to say anything.
    """
    t, gyro = rec.t, rec.gyro
    dt = np.diff(t, prepend=t[0])
    cumulative = np.cumsum(gyro * dt[:, None], axis=0)  # sample i turns by gyro[i] over t[i] - t[i-1]
    mag = rec.mag[rows]
    # Readings ~STEP_S apart: far enough that the turn between them stands above the sensor's noise, close enough
    # that the midpoint rule holds (under 3 % error up to 300 °/s).
    lag = int(np.clip(round(STEP_S / max(float(np.median(np.diff(t[rows]))), 1e-12)), 1, max(1, len(rows) // 10)))
    phi = cumulative[rows[lag:]] - cumulative[rows[:-lag]]
    change = mag[lag:] - mag[:-lag]
    mid = 0.5 * (mag[lag:] + mag[:-lag])
    moving = np.flatnonzero(np.linalg.norm(phi, axis=1) > 1e-6)
    if moving.size < 10:
        return None
    moving = moving[np.unique(np.linspace(0, moving.size - 1, min(moving.size, MAX_PAIRS)).astype(int))]
    phi, change, mid = phi[moving], change[moving], mid[moving]
    target = change.reshape(-1)
    total = float(np.sum(target**2))
    if not total > 0:
        return None
    spread = np.linalg.eigvalsh(phi.T @ phi)
    if spread[0] >= MIN_AXIS_SHARE * spread[-1]:
        # change = [m̄]x A phi - B phi
        part_a = np.einsum("nrs,nt->nrst", _skew(mid), phi).reshape(-1, 9)
        part_b = -np.einsum("rs,nt->nrst", np.eye(3), phi).reshape(-1, 9)
        design = np.concatenate([part_a, part_b], axis=1)
        solution, *_ = np.linalg.lstsq(design, target, rcond=None)
        explained = 1.0 - float(np.sum((design @ solution - target) ** 2)) / total
        a = solution[:9].reshape(3, 3)
        picked = np.argmax(np.abs(a), axis=1)
        if explained >= MIN_EXPLAINED and sorted(picked) == [0, 1, 2]:
            perm = np.zeros((3, 3))
            perm[np.arange(3), picked] = np.sign(a[np.arange(3), picked])
            scale = float(np.mean(np.abs(a[np.arange(3), picked])))
            if np.linalg.norm(a / scale - perm) < MAX_AXIS_MISFIT:
                # A fits P and -P alike (a rotation and its mirror turn the field the same); name the one with fewer
                # sign changes: a swapped pair or one flipped axis is the usual wiring or driver mistake.
                if not np.array_equal(perm, np.eye(3)):
                    perm = min((perm, -perm), key=lambda p: int((p < 0).sum()))
                return RotationFit(scale, explained, perm)
    # -phi x (m̄ - c) = m̄ x phi + phi x c; unknowns k and d = k c.
    design = np.concatenate([np.cross(mid, phi)[:, :, None], -_skew(phi)], axis=2).reshape(-1, 4)
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    explained = 1.0 - float(np.sum((design @ solution - target) ** 2)) / total
    return RotationFit(float(solution[0]), explained, None) if explained >= MIN_EXPLAINED else None


def _skew(v):
    """[v]x for each row: [v]x @ u = v x u."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"
