"""`auto`: pick the method for this recording from evidence inside it, never from truth columns, and never leave
the board worse than its current calibration.

Every method that passes its quality gates is scored against the gyro. The score depends on the motion:

- a flat turn (the readings lie in one plane, `ellipsoid.spread_ratio`): how far the corrected heading strays from the gyro's rotation angle once
  the start heading is lined up (the whole turn is the baseline, so the deviation curve is judged too). The
  methods fit that same heading, so they are scored on data they were not fitted on: blocked two-fold
  cross-validation, the turn cut into CV_BLOCKS consecutive blocks, fitted on the even blocks and scored on the
  odd ones and the other way round (alternating blocks keep every direction in both halves);
- any other motion: the gyro's agreement with the corrected field vector over short turns
  (`magcal.fit.evidence`), which needs no level board and no full turn. The joint fit uses the gyro too, and in a
  disturbed room it bends its calibration to the disturbance it was fitted on, so this is cross-validated the same
  way, with blocks at least PAIR_BLOCK_S long (pairs span up to evidence.PAIR_MAX_S) and only the pairs whose two
  readings fall in held-out blocks.

The board's current calibration (identity for a raw recording) is scored on the same held-out units, with no
fit. The best candidate replaces it only when it is clearly better (`evidence.clearly_better`: a paired test over
time blocks); otherwise the result is the current calibration, and says so. force=True takes the best candidate
anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused
from magcal.fit import evidence
from magcal.fit.common import (MIN_SPREAD_RATIO, FitData, FitResult, calibration_heading, evenly_spaced, gyro_offset_deg,
                               prepare, spread_ratio)
from magcal.threads import single_threaded_blas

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
        return float(np.sqrt(np.sum(self.weight * self.squares) / np.sum(self.weight))) if len(self.squares) else float("nan")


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


def with_earth_field(fit_from_data, field):
    """`fit_from_data` whose calibration takes its vertical hard iron from the Earth's dip (level turns only)."""
    from magcal.fit.vertical import vertical_from_dip

    def fit_level_turn(data: FitData, force: bool = False) -> FitResult:
        result = fit_from_data(data, force=force)
        result.calibration = vertical_from_dip(result.calibration, data, field)
        result.calibration.quality = dict(result.quality)
        result.heading = calibration_heading(result.calibration, data)
        result.quality["vertical_from_earth_field"] = 1.0
        return result

    return fit_level_turn


def without_deviation(fit_from_data):
    """`fit_from_data` whose calibration drops its deviation curve, for a board that stores only hard and soft
    iron: the joint fit then gives its hard and soft iron, which a flat turn determines better than the rest."""

    def fit_plain(data: FitData, force: bool = False) -> FitResult:
        result = fit_from_data(data, force=force)
        if np.any(result.calibration.deviation):
            result.calibration = Calibration.from_dict(result.calibration.to_dict())
            result.calibration.deviation = np.zeros(5)
            result.heading = calibration_heading(result.calibration, data)
            result.quality["deviation_dropped"] = 1.0
            result.calibration.quality = dict(result.quality)
        return result

    return fit_plain


@single_threaded_blas()
def fit_from_data(data: FitData, force: bool = False, candidates=None, current: Calibration | None = None,
                  refuse_like_the_method: bool = False, earth_field=None, deviation: bool = True) -> FitResult:
    """The best of `candidates` (default every method) if clearly better than `current` (default identity).

    refuse_like_the_method: one named method, whose own refusal (or forced fit) passes through unchanged.
    earth_field (magcal.earth_field.EarthField): on a level turn, the vertical hard iron comes from its dip;
    without it a level turn leaves the vertical hard iron to what the turn's small tilts show, and says so.
    deviation=False: the calibration must not carry a deviation curve (the board cannot store one).
    """
    from magcal.fit import DATA_FITS

    current = current if current is not None else Calibration.identity()
    names = list(candidates or [n for n in DATA_FITS if n != "auto"])
    fits = dict(DATA_FITS)
    level_turn = is_flat_turn(data)
    if not deviation:
        fits = {name: without_deviation(fn) for name, fn in fits.items()}
    if level_turn and earth_field is not None:
        fits = {name: with_earth_field(fn, earth_field) for name, fn in fits.items()}
    fitted, refused = {}, {}
    for name in names:
        try:
            fitted[name] = fits[name](data, force=force and refuse_like_the_method)
        except CalibrationRefused as exc:
            if refuse_like_the_method:
                raise
            refused[name] = str(exc)
    if not fitted:
        if force:  # nothing passes its gates: take the most general method past them, and say so
            result = fits[names[0]](data, force=True)
            result.reason = f"every method was refused; forced {names[0]} past its gates"
            return result
        # The two most general methods name what each kind of motion lacks: a level turn and a 3-D tumble.
        general = [name for name in ("joint", "ellipsoid") if name in refused] or names[:1]
        raise CalibrationRefused("no method can calibrate this recording; "
                                 + " ".join(f"{name}: {refused[name]}" for name in general))
    judge = Judge(data)
    scores = {name: judge.candidate(fits[name]) for name in fitted}
    scores = {name: s for name, s in scores.items() if s is not None and np.isfinite(s.rms)}
    not_used = f"; refused by the gates: {', '.join(refused)}" if refused else ""
    if not scores:
        result = fitted[next(iter(fitted))]
        result.reason = f"{result.method}: no held-out data to compare methods on{not_used}"
        return result
    ranked = sorted(scores, key=lambda n: scores[n].rms)
    best = ranked[0]
    base = judge.current(current)
    better, z = clearly_better(scores[best], base)
    result = fitted[best]
    result.quality.update(cv_heading_rms_deg=scores[best].rms, current_heading_rms_deg=base.rms,
                          improvement_z=z)
    runner_up = f", next {ranked[1]} {scores[ranked[1]].rms:.1f}°" if len(ranked) > 1 else ""
    versus = (f"{scores[best].rms:.2f}° against {base.rms:.2f}° for the current {current.method} calibration "
              f"({z:.1f} standard errors; {evidence.SIGNIFICANCE:.0f} needed)")
    if not better and not force:
        kept = keep_current(current, data, f"no method is clearly better than the current {current.method} "
                            f"calibration: best {best} {versus}; kept the current one (--force takes {best})")
        kept.quality.update(current_heading_rms_deg=base.rms, best_candidate_rms_deg=scores[best].rms,
                            improvement_z=z)
        report_evidence(kept, data, judge.flat, base.rms)
        return kept
    forced = "" if better else " (forced: not clearly better)"
    result.reason = (f"{best}: its calibration followed the gyro best on held-out data, {judge.kind}{runner_up}; "
                     f"{versus}{forced}{not_used}")
    if not better:
        result.warnings.append(f"{best} is not clearly better than the current calibration: {versus}")
    report_evidence(result, data, judge.flat, scores[best].rms)
    if level_turn and earth_field is None:
        result.quality["vertical_undetermined"] = 1.0  # the CLI says what would determine it
    return result


def fit_auto(rec, attitude=None, force: bool = False, current: Calibration | None = None) -> FitResult:
    """The method whose calibration best agrees with the gyro on held-out data, if clearly better than current."""
    return fit_from_data(prepare(rec, attitude), force, current=current)
