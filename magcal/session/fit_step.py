"""The session's fit step: the attempt's level recording fitted once by every method (magcal.fit.session_fit),
the tilted circle's vertical given to the chosen calibration, and the table of methods the view shows."""

from __future__ import annotations

from dataclasses import dataclass

from magcal.ekf import AttitudeTrack
from magcal.errors import CalibrationRefused
from magcal.fit.common import FitResult
from magcal.fit.preparation import fit_input
from magcal.fit.session_fit import SessionFit, fit_input_session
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
    gives the vertical afterwards, unless vertical_from_tilted is False: tipped up too little to tell it); through
    the one front door (`magcal.fit.preparation.fit_input`: one gyro-bias estimate, one attitude track), every
    method once, as `magcal fit` does on the session's recording."""
    inp = fit_input(rec, level_end=level_end)
    too_flat = inp.tilted is not None and not vertical_from_tilted
    if too_flat:
        inp.tilted = None  # the circle was tipped too little to give the vertical (magcal.session.machine)
    session = fit_input_session(inp, method, candidates=candidates, every_method=True, current=current,
                                earth_field=earth_field, deviation=deviation)
    result = session.chosen
    if too_flat and result is not None and not result.quality.get("kept_current"):
        result.quality["vertical_undetermined"] = 1.0
    return FittedPart(inp.recording, inp.track, session, result, session.refusal)
