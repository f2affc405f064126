"""How well a calibration follows the gyro on data it was not fitted on: the score `auto` ranks methods by, and
the test that keeps the board's current calibration unless a candidate is clearly better.

The score depends on the motion:

- a flat turn (the readings lie in one plane, `common.spread_ratio`): how far the corrected heading strays from the
  gyro's rotation angle once the start heading is lined up (the whole turn is the baseline, so the deviation curve
  is judged too). The methods fit that same heading, so they are scored on data they were not fitted on: blocked
  two-fold cross-validation, the turn cut into CV_BLOCKS consecutive blocks, fitted on the even blocks and scored
  on the odd ones and the other way round (alternating blocks keep every direction in both halves);
- any other motion: the gyro's agreement with the corrected field vector over short turns
  (`magcal.fit.evidence`), which needs no level board and no full turn. The joint fit uses the gyro too, and in a
  disturbed room it bends its calibration to the disturbance it was fitted on, so this is cross-validated the same
  way, with blocks at least PAIR_BLOCK_S long (pairs span up to evidence.PAIR_MAX_S) and only the pairs whose two
  readings fall in held-out blocks.

The current calibration (identity for a raw recording) is scored on the same held-out units, with no fit, so the
two pair up for `clearly_better` (a paired test over time blocks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused
from magcal.fit import evidence
from magcal.fit.common import (MIN_SPREAD_RATIO, FitData, FitResult, calibration_heading, evenly_spaced,
                               gyro_offset_deg, spread_ratio)

CV_BLOCKS = 24  # 15° of a single turn per block
CV_READINGS = 20000  # cross-validation uses at most this many readings, evenly spaced
PAIR_BLOCK_S = 2.0 * evidence.PAIR_MAX_S


@dataclass
class Scored:
    """Held-out squared errors (deg^2) of one calibration on the shared units, and their time blocks."""

    squares: np.ndarray
    weight: np.ndarray
    block: np.ndarray

    @property
    def rms(self) -> float:
        if not len(self.squares):
            return float("nan")
        return float(np.sqrt(np.sum(self.weight * self.squares) / np.sum(self.weight)))


def is_flat_turn(data: FitData) -> bool:
    """The readings lie nearly in one plane: the same test that keeps the ellipsoid fit from a level turn."""
    return spread_ratio(data.mag) < MIN_SPREAD_RATIO


def _blocks(n: int) -> np.ndarray:
    return np.minimum((np.arange(n) * CV_BLOCKS) // max(n, 1), CV_BLOCKS - 1)


def _heading_squares(cal: Calibration, data: FitData) -> np.ndarray:
    """Squared heading error (deg^2) against the gyro's rotation angle, start heading lined up."""
    h = calibration_heading(cal, data)
    psi0 = gyro_offset_deg(h, data.yaw, data.weight)
    return wrap_180(h - psi0 - np.degrees(data.yaw)) ** 2


class Judge:
    """Scores calibrations on one recording's held-out data, the same way for every candidate and the current."""

    def __init__(self, data: FitData):
        self.data = data.subset(evenly_spaced(len(data), CV_READINGS))
        self.flat = is_flat_turn(self.data)
        self.kind = "heading against the gyro over the turn" if self.flat else "field direction against the gyro"
        n = len(self.data)
        if self.flat:
            self.block = _blocks(n)
        else:
            span = float(self.data.t[-1] - self.data.t[0]) if n else 0.0
            n_blocks = int(max(2, min(CV_BLOCKS, span // PAIR_BLOCK_S)))
            self.block = np.minimum(((self.data.t - self.data.t[0]) / max(span, 1e-9) * n_blocks).astype(int),
                                    n_blocks - 1)
            pairs = evidence.find_pairs(self.data)
            same = (self.block[pairs.first] % 2) == (self.block[pairs.second] % 2)
            self.pairs = evidence.Pairs(pairs.first[same], pairs.second[same], pairs.turn[same], pairs.block[same])
            self.pair_even = self.block[self.pairs.first] % 2 == 0
        self.even = self.block % 2 == 0

    def _score(self, cal: Calibration, held_out_even: bool) -> Scored:
        if self.flat:
            part = self.even if held_out_even else ~self.even
            sub = self.data.subset(part)
            return Scored(_heading_squares(cal, sub), sub.weight, self.block[part])
        pick = self.pair_even if held_out_even else ~self.pair_even
        squares = evidence.reading_squares(cal, self.data, self.pairs)[pick]
        return Scored(squares, np.ones(len(squares)), self.pairs.block[pick])

    def current(self, cal: Calibration) -> Scored:
        return _join(self._score(cal, True), self._score(cal, False))

    def candidate(self, fit_from_data) -> Scored | None:
        """Fitted on one half, scored on the other, both ways; None when a half cannot give a calibration."""
        parts = []
        for held_out_even in (True, False):  # the order of `current`, so that the units pair up
            try:
                cal = fit_from_data(self.data.subset(~self.even if held_out_even else self.even),
                                    force=True).calibration
            except CalibrationRefused:
                return None
            parts.append(self._score(cal, held_out_even))
        return _join(*parts)


def _join(a: Scored, b: Scored) -> Scored:
    return Scored(np.concatenate([a.squares, b.squares]), np.concatenate([a.weight, b.weight]),
                  np.concatenate([a.block, b.block]))


def clearly_better(candidate: Scored, current: Scored) -> tuple[bool, float]:
    """Paired test over time blocks: (better with significance, the difference in standard errors)."""
    diff = current.weight * (current.squares - candidate.squares)
    blocks = np.unique(current.block)
    if len(blocks) < 3:
        return False, 0.0
    means = np.array([diff[current.block == b].sum() / current.weight[current.block == b].sum() for b in blocks])
    se = float(np.std(means, ddof=1) / np.sqrt(len(means)))
    z = float(np.mean(means) / max(se, 1e-12))
    return z > evidence.SIGNIFICANCE and candidate.rms < current.rms, z


def keep_current(current: Calibration, data: FitData, reason: str) -> FitResult:
    """The result that leaves the board on its current calibration, unchanged; the field strength and dip it
    gives on this recording go into the quality figures (the heading filter learns them anyway)."""
    name = "identity" if current.method == "identity" else "current"
    kept = Calibration.from_dict(current.to_dict())
    field, dip = evidence.field_and_dip(kept, data)
    return FitResult(kept, data.t, calibration_heading(kept, data), name, reason=reason,
                     quality={"kept_current": 1.0, "measured_field_uT": field, "measured_dip_deg": dip})


def report_evidence(result: FitResult, data: FitData, flat: bool, held_out_rms: float) -> None:
    """Put the evidence figures of the result's calibration into its quality. Its estimated heading error is the
    held-out score on a flat turn, and the field-direction evidence's heading figure under 3-D motion (the
    heading against the gyro's yaw means nothing there)."""
    ev = evidence.score(result.calibration, data)
    result.quality.update({f"evidence_{k}": v for k, v in ev.summary().items() if v is not None})
    if flat and np.isfinite(held_out_rms):
        result.quality["est_heading_rms_deg"] = held_out_rms
    elif not flat and np.isfinite(ev.heading_rms_deg):
        result.quality["est_heading_rms_deg"] = ev.heading_rms_deg
    result.calibration.quality = dict(result.quality)
