"""Fitting a session: every method run once on one prepared recording, scored, and one calibration chosen.

    outcome = fit_session(data, method="auto", current=cal)     # data: magcal.fit.common.FitData
    outcome.result()        # the chosen FitResult, or raises the CalibrationRefused that stopped it
    outcome.rows()          # every method's figures, for a table

`calibrate` (the session), `fit`, `compare` and `evaluate` all go through here, so a session fits each method
once and cross-validates it once, however many of its numbers are shown.

Each method is fitted once, forced: a fit that passes its gates gives the same calibration forced or not, and
one that fails them gives its numbers for the table with the refusal as its first warning
(`quality.unforced_reason`). Only the methods `auto` may choose count as candidates; among those that pass their
gates the one whose calibration follows the gyro best on held-out data (`judge.Judge`) replaces the current
calibration only when clearly better (`judge.clearly_better`); otherwise the result is the current calibration,
and says so. force=True takes the best candidate anyway. A named method (not auto) is the only candidate, and its
own refusal passes through unchanged.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused
from magcal.fit import evidence
from magcal.fit.common import FitData, FitResult, calibration_heading
from magcal.fit.judge import Judge, Scored, clearly_better, is_flat_turn, keep_current, report_evidence
from magcal.fit.quality import NoCalibration, unforced_reason
from magcal.fit.registry import DATA_FITS
from magcal.fit.vertical import vertical_from_dip, vertical_from_tilted_circle
from magcal.methods import AUTO, FITTED_NAMES
from magcal.threads import single_threaded_blas


@dataclass
class MethodFit:
    """One method's single fit on the session's data."""

    name: str
    forced: FitResult | None         # the fit forced past its gates; None when it gives no calibration at all
    refused: str | None = None       # the refusal it gives unforced, None when it passes every gate
    failure: CalibrationRefused | None = None   # why `forced` is None

    @property
    def passed(self) -> bool:
        return self.forced is not None and self.refused is None


@dataclass
class SessionFit:
    """Every method's fit and score on one recording, and the calibration chosen from them."""

    data: FitData
    method: str                      # what was asked for: "auto" or one method's name
    current: Calibration
    judge: Judge
    fits: dict[str, MethodFit]       # in the order of magcal.methods.FITTED
    fit_functions: dict              # name -> the fit function as this board's constraints shape it
    chosen: FitResult | None = None
    refusal: CalibrationRefused | None = None
    _scores: dict = field(default_factory=dict)
    _current_score: Scored | None = None

    def result(self) -> FitResult:
        """The chosen calibration's FitResult; raises the refusal when there is none."""
        if self.chosen is None:
            raise self.refusal
        return self.chosen

    def score(self, name: str) -> Scored | None:
        """The method's held-out score (cross-validated once, on first use); None when it cannot be scored."""
        if name not in self._scores:
            self._scores[name] = (self.judge.candidate(self.fit_functions[name])
                                  if self.fits[name].forced is not None else None)
        return self._scores[name]

    def current_score(self) -> Scored:
        if self._current_score is None:
            self._current_score = self.judge.current(self.current)
        return self._current_score

    def rows(self) -> list[dict]:
        """One dict per fitted method: method, refused (reason or None), evidence_deg (held-out RMS or None),
        fit_residual and fit_residual_unit (absent when the method gives no calibration)."""
        rows = []
        for name, fit in self.fits.items():
            score = self.score(name)
            row = {"method": name, "refused": fit.refused, "evidence_deg": score.rms if score is not None else None}
            if fit.forced is not None:
                q = fit.forced.quality
                row["fit_residual"] = q.get("fit_rms_uT", q.get("fit_rms_deg"))
                row["fit_residual_unit"] = "uT" if "fit_rms_uT" in q else "deg"
            rows.append(row)
        return rows


@single_threaded_blas()
def fit_session(data: FitData, method: str = AUTO.name, *, candidates=None, every_method: bool = False,
                force: bool = False, current: Calibration | None = None, earth_field=None,
                deviation: bool = True) -> SessionFit:
    """Fit and score, once each, the methods on `data` and choose (see the module docstring).

    candidates: the methods auto may choose (the board can hold; None: all). every_method: fit the methods auto
    may not choose too, for a table (else only the candidates are fitted). earth_field
    (magcal.earth_field.EarthField): on a level turn, every calibration's vertical hard iron comes from its dip;
    without it a level turn leaves the vertical hard iron to what the turn's small tilts show, and says so.
    deviation=False: no calibration carries a deviation curve (the board cannot store one).
    """
    current = current if current is not None else Calibration.identity()
    named = method != AUTO.name
    names = [method] if named else list(candidates or FITTED_NAMES)
    fit_functions = board_fit_functions(data, earth_field, deviation)
    fitted_names = FITTED_NAMES if every_method else [n for n in FITTED_NAMES if n in names]
    session = SessionFit(data, method, current, Judge(data), {n: _fit_once(n, fit_functions[n], data)
                                                              for n in fitted_names}, fit_functions)
    try:
        session.chosen = _choose(session, names, named, force, level_turn_without_field=(
            earth_field is None and is_flat_turn(data)))
    except CalibrationRefused as exc:
        session.refusal = exc
    return session


def fit_input_session(inp, method: str = AUTO.name, **options) -> SessionFit:
    """`fit_session` on a `magcal.fit.preparation.FitInput`, then the tilted circle's vertical given to the chosen
    calibration when the input has one: the one way `fit`, `calibrate`, `compare` and `evaluate` fit a recording."""
    session = fit_session(inp.data, method, **options)
    result = session.chosen
    if result is not None and inp.tilted is not None and not result.quality.get("kept_current"):
        vertical_from_tilted(result, inp.data, inp.tilted)
    return session


def vertical_from_tilted(result: FitResult, level: FitData, tilted) -> None:
    """The level fit's vertical hard iron from the tilted circle (magcal.fit.vertical); `level` is the level
    part's FitData, `tilted` the tilted circle's Recording."""
    better = vertical_from_tilted_circle(result.calibration, level.mag, tilted.mag[tilted.has_mag])
    if better is None:
        result.quality["vertical_undetermined"] = 1.0
        return
    result.quality.pop("vertical_undetermined", None)
    result.quality["vertical_from_tilted_circle"] = 1.0
    better.quality = dict(result.quality)
    result.calibration = better
    result.heading = calibration_heading(better, level)


def board_fit_functions(data: FitData, earth_field, deviation: bool) -> dict:
    """Every method's fit function, shaped by what the board stores and what is known of the Earth's field."""
    fits = dict(DATA_FITS)
    if not deviation:
        fits = {name: without_deviation(fn) for name, fn in fits.items()}
    if earth_field is not None and is_flat_turn(data):
        fits = {name: with_earth_field(fn, earth_field) for name, fn in fits.items()}
    return fits


def _fit_once(name: str, fit_function, data: FitData) -> MethodFit:
    try:
        forced = fit_function(data, force=True)
    except NoCalibration as exc:
        return MethodFit(name, None, exc.unforced_reason, exc)
    return MethodFit(name, forced, unforced_reason(forced.warnings))


def _own_copy(result: FitResult) -> FitResult:
    """The chosen result gets its own quality, warnings and calibration, so the table's rows stay as fitted."""
    return replace(result, quality=dict(result.quality), warnings=list(result.warnings),
                   calibration=copy.copy(result.calibration))


def _choose(session: SessionFit, names: list, named: bool, force: bool, level_turn_without_field: bool) -> FitResult:
    fits = session.fits
    if named:
        only = fits[names[0]]
        if only.forced is None:
            raise only.failure if force else CalibrationRefused(only.refused)
        if only.refused is not None and not force:
            raise CalibrationRefused(only.refused)
        fitted = {names[0]: only.forced}
    else:
        fitted = {name: fits[name].forced for name in names if fits[name].passed}
    refused = {name: fits[name].refused for name in names if name not in fitted}
    if not fitted:
        if force:  # nothing passes its gates: take the most general method past them, and say so
            first = fits[names[0]]
            if first.forced is None:
                raise first.failure
            result = _own_copy(first.forced)
            result.reason = f"every method was refused; forced {names[0]} past its gates"
            return result
        # The two most general methods name what each kind of motion lacks: a level turn and a 3-D tumble.
        general = [name for name in ("joint", "ellipsoid") if name in refused] or names[:1]
        raise CalibrationRefused("no method can calibrate this recording; "
                                 + " ".join(f"{name}: {refused[name]}" for name in general))
    judge = session.judge
    scores = {name: session.score(name) for name in fitted}
    scores = {name: s for name, s in scores.items() if s is not None and np.isfinite(s.rms)}
    not_used = f"; refused by the gates: {', '.join(refused)}" if refused else ""
    if not scores:  # no candidate could be fitted on both halves: none can be shown better than the current one
        first = next(iter(fitted))
        if force or named:
            result = _own_copy(fitted[first])
            result.reason = f"{result.method}: no held-out data to compare methods on{not_used}"
            return result
        return keep_current(session.current, session.data,
                            f"no method could be fitted on both halves of the recording, so none can be shown "
                            f"better than the current {session.current.method} calibration; kept the current one "
                            f"(--force takes {first}){not_used}")
    ranked = sorted(scores, key=lambda n: scores[n].rms)
    best = ranked[0]
    base = session.current_score()
    better, z = clearly_better(scores[best], base)
    current = session.current
    versus = (f"{scores[best].rms:.2f}° against {base.rms:.2f}° for the current {current.method} calibration "
              f"({z:.1f} standard errors; {evidence.SIGNIFICANCE:.0f} needed)")
    if not better and not force:
        kept = keep_current(current, session.data, f"no method is clearly better than the current {current.method} "
                            f"calibration: best {best} {versus}; kept the current one (--force takes {best})")
        kept.quality.update(current_heading_rms_deg=base.rms, best_candidate_rms_deg=scores[best].rms,
                            improvement_z=z)
        report_evidence(kept, session.data, judge.flat, base.rms)
        return kept
    result = _own_copy(fitted[best])
    result.quality.update(cv_heading_rms_deg=scores[best].rms, current_heading_rms_deg=base.rms, improvement_z=z)
    runner_up = f", next {ranked[1]} {scores[ranked[1]].rms:.1f}°" if len(ranked) > 1 else ""
    forced = "" if better else " (forced: not clearly better)"
    result.reason = (f"{best}: its calibration followed the gyro best on held-out data, {judge.kind}{runner_up}; "
                     f"{versus}{forced}{not_used}")
    if not better:
        result.warnings.append(f"{best} is not clearly better than the current calibration: {versus}")
    report_evidence(result, session.data, judge.flat, scores[best].rms)
    if level_turn_without_field:
        result.quality["vertical_undetermined"] = 1.0  # the CLI says what would determine it
    return result


def with_earth_field(fit_from_data, field):
    """`fit_from_data` whose calibration takes its vertical hard iron from the Earth's dip (level turns only)."""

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
