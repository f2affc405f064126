"""Fitting one compass of a flight log: judged against the calibration the vehicle flew with, checked against the
autopilot's own yaw, with its motor interference, and the calibration file it gives.

    outcome = fit_flight(rec, method="auto", current=None, force=False, gyro_bias=None, earth_field=None)
    outcome.result        # magcal.fit.FitResult of the choice (the flown calibration when it is kept)
    outcome.calibration   # what `fit -o` saves: forced gates marked, device and motor fit attached
    outcome.report()      # the JSON-ready report; format_report(...) the text

The choice is magcal.fit's (every method scored against the gyro on held-out data, replacing the current
calibration only when clearly better), with the log's own calibration as the current one (`rec.current`, the
reader's "flown" calibration; an explicit --current wins). Where the log has the autopilot's yaw
(`magcal.logs.reference_yaw`), every candidate's agreement with it is reported, and a replacement that agrees with
it clearly worse than the flown calibration (the paired block test, EVIDENCE significance) is not taken: the flown
calibration is kept and the reason says so; --force takes the replacement anyway, with a warning. The reference
never promotes a candidate, because the autopilot's yaw was made with the flown calibration and leans towards it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from magcal.bounds import bound_problems
from magcal.calibration import Calibration
from magcal.fit.judge import keep_current
from magcal.fit.preparation import fit_input
from magcal.fit.session_fit import fit_input_session
from magcal.logs import motor_fit, reference_yaw
from magcal.threads import single_threaded_blas


@dataclass
class FlightFit:
    rec: object
    current: Calibration
    result: object  # FitResult
    calibration: Calibration
    agreement: list = field(default_factory=list)  # rows: {"candidate", "method", level_rows, constant, rms, median}
    reference_note: str | None = None  # why there is no agreement table, when there is none
    reference_constant: str | None = None  # what the constant taken out of the differences is
    motor: motor_fit.MotorFit | None = None
    vetoed: str | None = None  # the reason a replacement was refused by the reference

    @property
    def kept_current(self) -> bool:
        return bool(self.result.quality.get("kept_current"))

    def report(self) -> dict:
        return {"current_calibration": self.current.method,
                "reference_agreement": self.agreement, "reference_note": self.reference_note,
                "reference_level_deg": reference_yaw.LEVEL_DEG, "reference_constant": self.reference_constant,
                "motor": self.motor.applied_summary() if self.motor is not None else None,
                "vetoed_by_reference": self.vetoed}


@single_threaded_blas()
def _fit_session(rec, method, force, gyro_bias, current, earth_field):
    """magcal.fit.fit's steps (its one front door, so a session recording is fitted as its session fitted it),
    keeping the session so each method's fit can be shown beside the choice."""
    inp = fit_input(rec, None, gyro_bias)
    data = inp.data
    session = fit_input_session(inp, method, force=force, current=current, earth_field=earth_field)
    unusable = None
    if session.chosen is None:
        unusable = session.refusal
    elif not session.chosen.quality.get("kept_current") and bound_problems(session.chosen.calibration):
        unusable = f"the {session.chosen.method} fit is outside the physical bounds " \
                   f"({'; '.join(bound_problems(session.chosen.calibration))})"
    if unusable is not None and current.method != "identity" and not force:
        # Never worse than before: a log's vehicle flew with a calibration, and a flight that no method can fit
        # within the bounds (too little turning, a wild deviation curve) leaves it as it is, saying why.
        result = keep_current(current, data, f"no method can replace the current {current.method} calibration: "
                                             f"{unusable}; kept the current one")
    else:
        result = session.result()
    if data.gyro_bias is not None:
        result.quality.setdefault("gyro_bias_from_still", float(data.gyro_bias.source == "still"))
    result.gyro_bias = data.gyro_bias
    return data, session, result


def fit_flight(rec, method: str = "auto", current: Calibration | None = None, force: bool = False,
               gyro_bias=None, earth_field=None) -> FlightFit:
    """Fit one compass's recording (see the module docstring); `current` defaults to the log's own."""
    current = current if current is not None else (rec.current or Calibration.identity())
    ref = reference_yaw.reference_of(rec)
    motor, fitted_rec, as_flown = None, rec, None
    if any(column in rec.extra for column in motor_fit.COLUMNS.values()):
        # The motor interference first, on the current calibration: the readings are then compensated with it
        # (or with the flown compensation the reader undid), so every calibration is judged, and fitted, on the
        # field the vehicle will use once the exported COMPASS_MOT is in force.
        motor = motor_fit.fit_motor(rec, current, ref, current)
        fitted_rec = motor_fit.compensated(rec, current, motor.applied_summary())[0]
        if motor.determined and motor.flown_mG is not None:
            as_flown = motor_fit.compensated(rec, current, motor.flown_summary())[0]
    data, session, result = _fit_session(fitted_rec, method, force, gyro_bias, current, earth_field)
    outcome = FlightFit(rec, current, result, result.calibration, motor=motor)
    mag = fitted_rec.mag[fitted_rec.has_mag]
    declination = earth_field.declination_deg if earth_field is not None else None
    if ref is None:
        outcome.reference_note = "the recording has no autopilot attitude (ref_yaw)"
    elif ref.n_level < reference_yaw.MIN_LEVEL_ROWS:
        outcome.reference_note = (f"only {ref.n_level} level readings have the autopilot's attitude "
                                  f"({reference_yaw.MIN_LEVEL_ROWS} needed)")
    else:
        outcome.reference_constant = reference_yaw.constant_text(declination)
        _compare_with_reference(outcome, session, data, mag, ref, force, declination)
        if as_flown is not None:  # what the vehicle flew with, before the new motor compensation
            a = reference_yaw.agreement(current, as_flown.mag[as_flown.has_mag], ref, declination)
            outcome.agreement.insert(0, {"candidate": "as flown", "method": current.method,
                                         "label": f"{current.method}, as flown (its own motor compensation)",
                                         **a.summary()})
    outcome.calibration = _calibration_to_save(outcome, force)
    return outcome


def _compare_with_reference(outcome: FlightFit, session, data, mag, ref, force: bool, declination) -> None:
    current, result = outcome.current, outcome.result
    flown = reference_yaw.agreement(current, mag, ref, declination)
    rows = [("current", current.method, flown)]
    chosen = None
    if not outcome.kept_current:
        chosen = reference_yaw.agreement(result.calibration, mag, ref, declination)
        rows.append(("chosen", result.method, chosen))
    for name, fit in session.fits.items():
        if fit.forced is not None:
            rows.append(("method", name, reference_yaw.agreement(fit.forced.calibration, mag, ref, declination)))
    outcome.agreement = [{"candidate": kind, "method": name, **a.summary()} for kind, name, a in rows]
    if chosen is None:
        return
    worse, z = reference_yaw.clearly_worse(chosen, flown)
    if not worse:
        return
    why = (f"{result.method} agrees with the autopilot's GPS-aided yaw clearly worse than the current "
           f"{current.method} calibration ({chosen.rms_deg:.2f}° against {flown.rms_deg:.2f}° RMS on level rows, "
           f"{z:.1f} standard errors)")
    if force:
        result.warnings.append(f"{why}; taken anyway because of --force")
        return
    kept = keep_current(current, data, f"{why}; kept the current one (--force takes {result.method})")
    kept.gyro_bias = result.gyro_bias
    kept.quality.update(reference_rms_deg=flown.rms_deg, replacement_reference_rms_deg=chosen.rms_deg)
    kept.calibration.quality = dict(kept.quality)
    outcome.result, outcome.vetoed = kept, why


def _calibration_to_save(outcome: FlightFit, force: bool) -> Calibration:
    """The chosen calibration with what a file must say: the gates --force overrode, the autopilot and compass
    it is for with the flown parameters it was fitted against, and the motor fit."""
    cal = copy.copy(outcome.result.calibration)
    cal.quality = dict(cal.quality)
    if force and outcome.result.warnings:
        cal.forced = list(outcome.result.warnings)
    device = dict(cal.device or {})
    flown = outcome.current.device or {}
    for key in ("autopilot", "compass", "params"):
        if key in flown and key not in device:
            device[key] = flown[key]
    if outcome.motor is not None and outcome.motor.kind is not None:
        device["motor"] = outcome.motor.applied_summary()
    cal.device = device or None
    return cal


def format_agreement(rows: list[dict], level_deg: float, constant: str) -> list[str]:
    """The agreement table, one line per candidate."""
    lines = [f"agreement with the autopilot's yaw (EKF, GPS-aided) on level rows (|roll|, |pitch| < {level_deg:g}°), "
             f"after taking out one constant, {constant}:",
             ]
    labels = [r.get("label") or {"current": f"current ({r['method']})",
                                 "chosen": f"chosen ({r['method']})"}.get(r["candidate"], r["method"]) for r in rows]
    width = max([26] + [len(label) + 2 for label in labels])
    lines.append(f"  {'candidate':<{width}}{'rows':>6}{'constant':>10}{'RMS':>8}{'median':>8}")
    for label, r in zip(labels, rows):
        lines.append(f"  {label:<{width}}{r['level_rows']:>6}{r['constant_deg']:>9.1f}°{r['rms_deg']:>7.2f}°"
                     f"{r['median_deg']:>7.2f}°")
    return lines


def format_motor(motor: dict | None) -> list[str]:
    """The motor fit's line, from its summary (MotorFit.summary)."""
    if not motor or motor.get("input") is None:
        return [f"motor interference: undetermined ({motor['undetermined']})"] if motor else []
    if motor.get("mot_mG") is None:
        return [f"motor interference from {motor['input']}: undetermined ({motor['undetermined']})"]
    values = ", ".join(f"{v:.3g} ± {s:.2g}" for v, s in zip(motor["mot_mG"], motor["se_mG"]))
    state = (f"determined; --format ardupilot exports COMPASS_MOTCT {motor['motct']} and its COMPASS_MOT values"
             if motor["determined"] else f"undetermined: {motor['undetermined']}; not exported")
    return [f"motor interference from {motor['input']}: MOT = ({values}) {motor['unit']}, "
            f"{motor['readings']} readings; {state}"]


def compare_compasses(reports: list[dict]) -> list[str]:
    """One line per compass for `fit --compass all`."""
    lines = [f"{'compass':<9}{'result':<34}{'est. heading':>13}{'ref RMS':>9}  file"]
    for r in reports:
        if r.get("error"):
            lines.append(f"{r['compass']:<9}refused: {r['error']}")
            continue
        pick = "current" if r["kept_current"] else "chosen"
        ref = next((a for a in r["log"]["reference_agreement"] if a["candidate"] == pick), None)
        what = f"kept {r['log']['current_calibration']}" if r["kept_current"] else f"new {r['method']}"
        est = r["quality"].get("est_heading_rms_deg")
        est_text = f"{est:.2f}°" if est is not None and np.isfinite(est) else "-"
        ref_text = f"{ref['rms_deg']:.2f}°" if ref else "-"
        lines.append(f"{r['compass']:<9}{what:<34}{est_text:>13}{ref_text:>9}  {r['calibration_file'] or '-'}")
    return lines
