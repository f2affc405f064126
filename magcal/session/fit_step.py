"""The session's fit step: the attempt's level recording fitted once by every method (magcal.fit.session_fit),
the tilted circle's vertical given to the chosen calibration, and the table of methods the view shows."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.ekf import AttitudeTrack, track_attitude
from magcal.errors import CalibrationRefused
from magcal.fit.common import FitResult, calibration_heading
from magcal.fit.preparation import prepare
from magcal.fit.session_fit import SessionFit, fit_session
from magcal.fit.vertical import vertical_from_tilted_circle
from magcal.recording import Recording


@dataclass
class FittedPart:
    """What the fit step fitted: the attempt's level recording, its attitude track, every method's fit, and the
    chosen calibration (with its vertical from the tilted circle, when there was one) or why there is none."""

    recording: Recording
    track: AttitudeTrack
    session: SessionFit
    result: FitResult | None
    refusal: CalibrationRefused | None

    def table(self, chosen_method: str, candidates) -> list[dict]:
        """One row per method for the view: its held-out evidence, fit residual, refusal, chosen, and whether the
        board can hold it (`candidates` None: any)."""
        return [{"method": row["method"], "est_heading_rms_deg": row["evidence_deg"],
                 "fit_residual": row.get("fit_residual"), "fit_residual_unit": row.get("fit_residual_unit"),
                 "refused": row["refused"], "chosen": row["method"] == chosen_method,
                 "board_can_hold": candidates is None or row["method"] in candidates}
                for row in self.session.rows()]


def fit_attempt(rec: Recording, level_end: int | None, method: str, *, candidates, current, earth_field,
                deviation: bool, vertical_from_tilted: bool = True) -> FittedPart:
    """Fit the attempt: the level part only when a tilted circle follows it from row `level_end` (that circle
    gives the vertical afterwards, unless vertical_from_tilted is False: tipped up too little to tell it); one
    attitude track, every method once."""
    tilted = None
    if level_end:
        rows = np.arange(len(rec))
        tilted = rec.select(rows >= level_end)
        rec = rec.select(rows < level_end)
    track = track_attitude(rec.t, rec.accel, rec.gyro)
    session = fit_session(prepare(rec, track), method, candidates=candidates, every_method=True, current=current,
                          earth_field=earth_field, deviation=deviation)
    result = session.chosen
    if result is not None and tilted is not None and not result.quality.get("kept_current"):
        if vertical_from_tilted:
            vertical_from_tilted_part(result, session.data, tilted)
        else:
            result.quality["vertical_undetermined"] = 1.0
    return FittedPart(rec, track, session, result, session.refusal)


def vertical_from_tilted_part(result: FitResult, level, tilted: Recording) -> None:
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
