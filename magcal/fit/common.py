"""What every fit shares: the result type, the per-reading inputs, heading maths and the deviation curve.

A fit sees only the magnetometer rows of a recording, each with the attitude filter's roll, pitch and yaw at that
row (`FitData`). Directions are weighted so that every 5° of the turn counts the same: a user who lingers at one
heading (the still periods, a slow part of the turn) must not pull the fit towards that heading.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from magcal.angles import deviation_basis, deviation_deg, tilt_compensated, wrap_180, wrap_360
from magcal.calibration import Calibration
from magcal.errors import InputDataError

WEIGHT_BIN_DEG = 5.0
MIN_SPREAD_RATIO = 0.25  # smallest / largest principal spread of the readings; a flat turn gives ~0.05
OUTLIER_DEG = 45.0  # a reading this far off the fitted deviation curve is a glitch, not deviation


class FitInputError(InputDataError):
    """The recording or attitude track handed to a fit cannot be used (no magnetometer rows, mismatched lengths)."""


@dataclass
class FitResult:
    """What a fit returns (see `magcal.fit` for the meaning of each field)."""

    calibration: Calibration
    t: np.ndarray  # (M,) times of the magnetometer rows
    heading: np.ndarray  # (M,) deg in [0, 360): the session's own corrected heading per magnetometer row
    method: str
    reason: str = ""
    quality: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    gyro_heading: np.ndarray | None = None  # (M,) deg: the fit's gyro-based heading (start heading + yaw), if any
    gyro_bias: object = None  # magcal.fit.gyro_bias.BiasEstimate the attitude was tracked with, when known


@dataclass
class FitData:
    """The magnetometer rows of one recording with the attitude at each of them."""

    t: np.ndarray  # (M,) s
    mag: np.ndarray  # (M, 3) µT, raw
    roll: np.ndarray  # (M,) rad
    pitch: np.ndarray  # (M,) rad
    yaw: np.ndarray  # (M,) rad, continuous, relative to the start of the recording
    weight: np.ndarray  # (M,) direction-balancing weights, mean 1
    gyro_bias: object = None  # magcal.fit.gyro_bias.BiasEstimate when `preparation.prepare` estimated it, else None
    accel: np.ndarray | None = None  # (M, 3) m/s^2 at the magnetometer rows, when known (for the dip evidence)
    orientation: np.ndarray | None = None  # (M, 3, 3) the gyro's own integrated orientation (`gyro_orientation`)

    def __len__(self) -> int:
        return len(self.t)

    def subset(self, mask_or_index) -> "FitData":
        """The chosen readings, with weights recomputed for them."""
        pick = lambda a: a[mask_or_index]  # noqa: E731
        sub = FitData.build(pick(self.t), pick(self.mag), pick(self.roll), pick(self.pitch), pick(self.yaw))
        sub.gyro_bias = self.gyro_bias
        sub.accel = None if self.accel is None else pick(self.accel)
        sub.orientation = None if self.orientation is None else pick(self.orientation)
        return sub

    @classmethod
    def build(cls, t, mag, roll, pitch, yaw) -> "FitData":
        return cls(t, mag, roll, pitch, yaw, direction_weights(yaw, mag))


def gyro_orientation(t: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """Body-to-reference rotation matrices (N, 3, 3) from the gyro alone, identity at the first sample; sample k
    turns by gyro[k] over t[k] - t[k-1], as in the attitude filter.

    The product of N small rotations is taken as a parallel prefix scan (log2 N vectorised quaternion products)
    because a Python loop over every sample would cost a second per 100k rows.
    """
    dt = np.diff(t, prepend=t[0])
    rotvec = np.asarray(gyro, dtype=float) * dt[:, None]
    angle = np.linalg.norm(rotvec, axis=1)
    half = angle / 2.0
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-12), 0.5)
    q = np.column_stack([np.cos(half), rotvec * scale[:, None]])  # w, x, y, z
    step = 1
    while step < len(q):
        q[step:] = _quat_multiply(q[:-step], q[step:])
        step *= 2
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.column_stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        np.column_stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        np.column_stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ], axis=1)


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.column_stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def direction_weights(yaw_rad: np.ndarray, mag: np.ndarray | None = None) -> np.ndarray:
    """Weights that make every direction count the same (mean weight 1): every WEIGHT_BIN_DEG of a level turn,
    or, when the readings span 3-D (`spread_ratio`), every one of the 26 direction cells the field was seen from
    (a yaw angle means little for a board tumbled in the hand)."""
    if len(yaw_rad) == 0:
        return np.ones(0)
    if mag is not None and len(mag) > 3 and spread_ratio(mag) >= MIN_SPREAD_RATIO:
        bins = direction_cell(mag)
    else:
        bins = np.floor(wrap_360(np.degrees(yaw_rad)) / WEIGHT_BIN_DEG).astype(int)
    counts = np.bincount(bins)
    w = 1.0 / counts[bins]
    return w * (len(w) / w.sum())


def spread_ratio(mag: np.ndarray) -> float:
    """sqrt(smallest / largest eigenvalue) of the readings' covariance: 1 for a covered sphere, ~0 for a flat turn."""
    vals = np.linalg.eigvalsh(np.cov(mag.T))
    return float(np.sqrt(max(vals[0], 0.0) / vals[-1])) if vals[-1] > 0 else 0.0


def _direction_cells() -> np.ndarray:
    """26 unit directions (the faces, edges and corners of a cube)."""
    cells = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                     dtype=float)
    return cells / np.linalg.norm(cells, axis=1, keepdims=True)


DIRECTION_CELLS = _direction_cells()


def direction_cell(mag: np.ndarray) -> np.ndarray:
    """Which of the 26 direction cells each reading lies in, seen from the centre of the readings' bounding box
    (which stands in for the hard iron, not known yet)."""
    centre = (mag.max(axis=0) + mag.min(axis=0)) / 2.0
    d = mag - centre
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.argmax(d @ DIRECTION_CELLS.T, axis=1)


def evenly_spaced(n: int, limit: int) -> np.ndarray:
    """Indices of at most `limit` of n items, evenly spread (for iterative fits that gain nothing from more)."""
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


# ---------------------------------------------------------------------------------------------------------------
# Heading maths (docs/design.md "Units and frames": body FRD, nav NED, heading = atan2(-y, x) clockwise from north)


def attitude_matrices(yaw, pitch, roll) -> np.ndarray:
    """R(yaw, pitch, roll), body to nav (ZYX), for each reading: (n, 3, 3)."""
    cr, sr, ct, st, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    r = np.empty((len(yaw), 3, 3))
    r[:, 0] = np.column_stack([cy * ct, cy * st * sr - sy * cr, cy * st * cr + sy * sr])
    r[:, 1] = np.column_stack([sy * ct, sy * st * sr + cy * cr, sy * st * cr - cy * sr])
    r[:, 2] = np.column_stack([-st, ct * sr, ct * cr])
    return r


def heading_2d(mag: np.ndarray) -> np.ndarray:
    """Azimuth in degrees [0, 360) from the x, y components alone (the paper's 2-D azimuth)."""
    return wrap_360(np.degrees(np.arctan2(-mag[:, 1], mag[:, 0])))


def horizontal(mag: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The field's horizontal components (Xh, Yh) after undoing roll and pitch (ZYX)."""
    return tilt_compensated(mag[:, 0], mag[:, 1], mag[:, 2], roll, pitch)


def heading_tilt(mag: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Tilt-compensated azimuth in degrees [0, 360)."""
    xh, yh = horizontal(mag, roll, pitch)
    return wrap_360(np.degrees(np.arctan2(-yh, xh)))


def calibration_heading(cal: Calibration, data: FitData) -> np.ndarray:
    """The calibration's heading for these readings (uses roll/pitch only when the calibration tilt-compensates)."""
    if cal.heading_mode == "tilt":
        return cal.heading(data.mag, data.roll, data.pitch)
    return cal.heading(data.mag)


# ---------------------------------------------------------------------------------------------------------------
# The deviation curve (magcal.angles.deviation_deg): heading = h - (A + B sin h + C cos h + D sin 2h + E cos 2h)


def fit_deviation(h_deg: np.ndarray, reference_deg: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
    """A..E (degrees) so that h - deviation(h) best matches the reference heading, by weighted least squares.

    Readings more than OUTLIER_DEG off the first curve (a glitch, a magnet passing by) are dropped and the curve
    refitted once. A plain least squares is right for the rest: the deviation of a disturbed place is systematic
    and large, and a robust loss would treat its peaks as outliers and leave them uncorrected.
    """
    error = wrap_180(h_deg - reference_deg)
    basis = deviation_basis(h_deg)
    w = np.ones_like(error) if weight is None else np.asarray(weight, dtype=float)
    keep = np.ones(len(error), dtype=bool)
    coef = np.zeros(5)
    for _ in range(2):
        sw = np.sqrt(w * keep)
        coef = np.linalg.lstsq(basis * sw[:, None], error * sw, rcond=None)[0]
        keep = np.abs(error - basis @ coef) < OUTLIER_DEG
    return coef


def apply_deviation(h_deg: np.ndarray, coef: np.ndarray) -> np.ndarray:
    return wrap_360(h_deg - deviation_deg(h_deg, coef))


# ---------------------------------------------------------------------------------------------------------------
# Agreement with the gyro


def gyro_offset_deg(heading_deg: np.ndarray, yaw_rad: np.ndarray, weight=None) -> float:
    """The start heading psi0 (deg) that best lines the gyro's yaw up with a heading series (circular mean)."""
    d = np.radians(heading_deg) - yaw_rad
    w = np.ones_like(d) if weight is None else weight
    return float(wrap_360(np.degrees(np.arctan2(np.sum(w * np.sin(d)), np.sum(w * np.cos(d))))))


def heading_rms_vs_gyro(heading_deg: np.ndarray, yaw_rad: np.ndarray, weight=None) -> float:
    """RMS disagreement (deg) between a heading series and the gyro's yaw once the start heading is lined up."""
    if len(heading_deg) == 0:
        return float("nan")
    psi0 = gyro_offset_deg(heading_deg, yaw_rad, weight)
    err = wrap_180(heading_deg - psi0 - np.degrees(yaw_rad))
    w = np.ones_like(err) if weight is None else weight
    return float(np.sqrt(np.sum(w * err**2) / np.sum(w)))


def field_spread(corrected: np.ndarray) -> float:
    """Relative spread (std / mean) of the corrected field's magnitude; a clean field keeps it near the noise."""
    norm = np.linalg.norm(corrected, axis=1)
    return float(np.std(norm) / np.mean(norm))


def make_calibration(hard_iron, soft_iron, deviation, heading_mode, field_uT, dip_deg, method, quality) -> Calibration:
    return Calibration(
        hard_iron=np.asarray(hard_iron, dtype=float),
        soft_iron=np.asarray(soft_iron, dtype=float),
        deviation=np.asarray(deviation, dtype=float),
        heading_mode=heading_mode,
        field_uT=float(field_uT),
        dip_deg=float(dip_deg),
        method=method,
        quality={k: float(v) for k, v in quality.items()},
    )
