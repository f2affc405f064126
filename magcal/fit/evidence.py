"""Evidence that a calibration is right, for any motion: what `auto` ranks candidates by, and what decides whether
a new calibration is clearly better than the one the board already has.

The yardstick is the gyro. Over a few seconds the integrated gyro knows how the board turned to a fraction of a
degree (its bias is estimated, `magcal.fit.gyro_bias`), and the Earth's field does not move. So for two readings
k and j a few seconds apart, a right calibration gives corrected fields b_k, b_j with

    b_j = dR^T b_k,      dR = Q_k^T Q_j, Q the gyro's own integrated orientation (no accelerometer in it)

and a wrong one does not wherever the board turned between them, because its error depends on the orientation.
The angle between b_j and dR^T b_k is the pair's direction error; the RMS over the pairs divided by sqrt(2) (two
readings, each with its own error) estimates the direction error of one corrected reading, and dividing that by
sqrt(2) cos(dip) turns it into a heading error (an isotropic direction error, of which the heading sees the
horizontal half, magnified by 1 / cos(dip) as the horizontal field is the cos(dip) part of the field). A constant
heading offset is invisible to it. Pairs are readings at most PAIR_MAX_S apart between which the board turned by
at least PAIR_MIN_TURN_DEG. Two more figures are reported beside it: the spread of the corrected field's magnitude
and of its dip (the angle to the accelerometer's gravity at readings where the board is not accelerating); both
are constant for a right calibration in a clean room.

A candidate is clearly better than the current calibration when its squared pair errors are lower with
significance (`magcal.fit.judge.clearly_better`): the paired differences are averaged over N_BLOCKS blocks of
consecutive pairs (pairs close in time are correlated) and their mean must exceed SIGNIFICANCE standard errors of
those block means.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.fit.common import FitData

PAIR_MAX_S = 3.0
PAIR_MIN_TURN_DEG = 30.0
MAX_ANCHORS = 4000  # pairs start at most this many readings, evenly spread
PAIR_CLIP_DEG = 45.0  # a pair off by more than this is a disturbance passing, for every calibration alike
N_BLOCKS = 10
SIGNIFICANCE = 2.0
QUIET_ACCEL = 0.5  # m/s^2: |f| this close to gravity counts as not accelerating, for the dip
MIN_PAIRS = 20


@dataclass
class Pairs:
    first: np.ndarray  # reading indices k
    second: np.ndarray  # reading indices j
    turn: np.ndarray  # (P, 3, 3) dR of the module docstring
    block: np.ndarray  # time block of each pair

    def __len__(self) -> int:
        return len(self.first)


@dataclass
class Evidence:
    heading_rms_deg: float  # estimated orientation-dependent heading error (NaN without pairs)
    direction_rms_deg: float  # estimated direction error of one corrected reading
    field_spread: float  # std / mean of |corrected field|
    dip_spread_deg: float  # robust std of the dip over non-accelerating readings (NaN without accel)
    n_pairs: int

    def summary(self) -> dict:
        return {"heading_rms_deg": _round(self.heading_rms_deg), "direction_rms_deg": _round(self.direction_rms_deg),
                "field_spread": _round(self.field_spread, 4),
                "dip_spread_deg": _round(self.dip_spread_deg), "pairs": self.n_pairs}


def _round(value: float, digits: int = 2):
    return None if not np.isfinite(value) else round(float(value), digits)


def find_pairs(data: FitData) -> Pairs:
    """The reading pairs the evidence compares (see the module docstring)."""
    n = len(data)
    empty = np.zeros(0, dtype=int)
    if n < 3 or data.orientation is None:
        return Pairs(empty, empty, np.zeros((0, 3, 3)), empty)
    rot = data.orientation
    anchors = np.unique(np.linspace(0, n - 2, min(n - 1, MAX_ANCHORS)).round().astype(int))
    rate = (n - 1) / max(data.t[-1] - data.t[0], 1e-9)
    lags = np.unique(np.geomspace(1, max(2.0, PAIR_MAX_S * rate), 12).round().astype(int))
    chosen = np.full(len(anchors), -1)
    for lag in lags:  # the shortest lag at which the board has turned enough
        j = anchors + lag
        ok = (chosen < 0) & (j < n)
        if not ok.any():
            continue
        k, jj = anchors[ok], j[ok]
        cos_angle = (np.einsum("kij,kij->k", rot[k], rot[jj]) - 1.0) / 2.0
        turned = np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0))) >= PAIR_MIN_TURN_DEG
        within = (data.t[jj] - data.t[k]) <= PAIR_MAX_S
        idx = np.flatnonzero(ok)[turned & within]
        chosen[idx] = anchors[idx] + lag
    keep = chosen >= 0
    k, j = anchors[keep], chosen[keep]
    turn = np.einsum("kji,kjl->kil", rot[k], rot[j])  # Q_k^T Q_j
    block = (np.arange(len(k)) * N_BLOCKS) // max(len(k), 1)  # consecutive in time, equal counts
    return Pairs(k, j, turn, block)


def pair_errors(cal, data: FitData, pairs: Pairs) -> np.ndarray:
    """The angle (deg) between b_j and dR^T b_k for each pair."""
    if len(pairs) == 0:
        return np.zeros(0)
    b = cal.correct(data.mag)
    predicted = np.einsum("kji,kj->ki", pairs.turn, b[pairs.first])  # dR^T b_k
    seen = b[pairs.second]
    cos_angle = np.sum(predicted * seen, axis=1) / (np.linalg.norm(predicted, axis=1) * np.linalg.norm(seen, axis=1))
    return np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0)))


def reading_squares(cal, data: FitData, pairs: Pairs) -> np.ndarray:
    """Per pair, the squared direction error (deg^2) of one reading: the clipped pair angle squared over 2."""
    return np.minimum(pair_errors(cal, data, pairs), PAIR_CLIP_DEG) ** 2 / 2.0


def score(cal, data: FitData, pairs: Pairs | None = None) -> Evidence:
    """The evidence for `cal` on these readings."""
    pairs = find_pairs(data) if pairs is None else pairs
    squares = reading_squares(cal, data, pairs)
    corrected = cal.correct(data.mag)
    norm = np.linalg.norm(corrected, axis=1)
    spread = float(np.std(norm) / np.mean(norm)) if np.mean(norm) > 0 else float("inf")
    dip = _dips(corrected, norm, data)
    direction = float(np.sqrt(np.mean(squares))) if len(squares) >= MIN_PAIRS else float("nan")
    cos_dip = np.cos(np.radians(np.median(dip))) if len(dip) else float("nan")
    heading = direction / np.sqrt(2.0) / max(cos_dip, 0.2)
    dip_spread = float(1.4826 * np.median(np.abs(dip - np.median(dip)))) if len(dip) else float("nan")
    return Evidence(heading, direction, spread, dip_spread, len(squares))


def _dips(corrected, norm, data: FitData) -> np.ndarray:
    """The dip (deg, + down) of each corrected reading taken while the board was not accelerating."""
    if data.accel is None:
        return np.zeros(0)
    f = np.linalg.norm(data.accel, axis=1)
    quiet = np.abs(f - np.median(f)) < QUIET_ACCEL
    if quiet.sum() < MIN_PAIRS:
        return np.zeros(0)
    down = -data.accel[quiet] / f[quiet, None]
    return np.degrees(np.arcsin(np.clip(np.sum(corrected[quiet] * down, axis=1) / norm[quiet], -1.0, 1.0)))


def field_and_dip(cal, data: FitData) -> tuple[float, float]:
    """Median strength (µT) and dip (deg) of the corrected field; the dip over non-accelerating readings (NaN
    without accelerometer data)."""
    corrected = cal.correct(data.mag)
    norm = np.linalg.norm(corrected, axis=1)
    dip = _dips(corrected, norm, data)
    return float(np.median(norm)), float(np.median(dip)) if len(dip) else float("nan")
