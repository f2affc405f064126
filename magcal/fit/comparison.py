"""`magcal compare`: every method side by side on one recording, with the current calibration, from one
`session_fit.fit_session` (each method fitted and cross-validated once)."""

from __future__ import annotations

import numpy as np

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.fit.judge import keep_current
from magcal.fit.preparation import fit_input
from magcal.fit.session_fit import fit_input_session
from magcal.recording import Recording


def rms_error(heading_deg, truth_deg) -> float:
    """RMS of the wrapped difference (deg) between a heading series and the truth."""
    err = wrap_180(np.asarray(heading_deg) - np.asarray(truth_deg))
    return float(np.sqrt(np.mean(err**2)))


def moving_rows(rec: Recording, track) -> np.ndarray:
    """Among the magnetometer rows: those with a reference heading that are not in a still period."""
    rows = rec.has_mag
    moving = ~track.still[rows] if track.still is not None else np.ones(int(rows.sum()), dtype=bool)
    return moving & np.isfinite(rec.extra["heading_true"][rows])


def compare_methods(rec: Recording, gyro_bias=None, current=None) -> dict:
    """Every method on one recording: fit residual, the evidence auto judges by (held-out, against the gyro), the
    current calibration on the same evidence, auto's pick, and the true RMS heading error over the moving rows
    when the recording has `heading_true`. A method refused by a gate is reported with the reason, and its numbers
    come from a forced fit."""
    inp = fit_input(rec, gyro_bias=gyro_bias)  # the one front door: one bias estimate, one attitude track
    rec, track, data, bias = inp.recording, inp.track, inp.data, inp.data.gyro_bias
    current = current if current is not None else Calibration.identity()
    session = fit_input_session(inp, current=current, every_method=True)
    truth = rec.extra.get("heading_true")
    use = moving_rows(rec, track) if truth is not None else None

    def true_rms(result) -> dict:
        if use is None or not use.any():
            return {}
        return {"true_rms_deg": rms_error(result.heading[use], truth[rec.has_mag][use])}

    rows = [{**row, **true_rms(session.fits[row["method"]].forced)} if "fit_residual" in row else row
            for row in session.rows()]
    kept = keep_current(current, data, "")
    rows.append({"method": f"current ({current.method})", "refused": None,
                 "evidence_deg": session.current_score().rms, "fit_residual": None, "fit_residual_unit": "deg",
                 **true_rms(kept)})
    if session.chosen is not None:
        pick = {"method": session.chosen.method, "reason": session.chosen.reason}
    else:
        pick = {"method": None, "reason": str(session.refusal)}
    return {"recording": rec.source, "evidence": session.judge.kind, "gyro_bias": bias.summary(), "methods": rows,
            "auto": pick}


def format_comparison(result: dict) -> str:
    has_truth = any("true_rms_deg" in r for r in result["methods"])
    header = (f"{'method':<22}{'fit residual':>13} {'unit':<5}{'evidence':>10}" +
              (f"{'true RMS':>10}" if has_truth else ""))
    lines = [f"evidence: {result['evidence']}, held out (degrees; lower is better)", header]
    notes = []
    for r in result["methods"]:
        if "fit_residual" not in r:
            lines.append(f"{r['method']:<22}{'no calibration':>13}")
        else:
            resid = f"{r['fit_residual']:.2f}" if r["fit_residual"] is not None else "-"
            unit = "µT" if r["fit_residual_unit"] == "uT" else "deg"
            if r["fit_residual"] is None:
                unit = ""
            ev = f"{r['evidence_deg']:.2f}°" if r.get("evidence_deg") is not None else "-"
            true = f"{r['true_rms_deg']:.2f}°" if "true_rms_deg" in r else ""
            flag = " *" if r["refused"] else ""
            lines.append(f"{r['method']:<22}{resid:>13} {unit:<5}{ev:>10}" + (f"{true:>10}" if has_truth else "")
                         + flag)
        if r["refused"]:
            notes.append(f"* {r['method']}: refused by a quality gate ({r['refused']}); numbers from a forced fit")
    pick = result["auto"]
    lines.append(f"auto picks: {pick['method']} ({pick['reason']})" if pick["method"] else f"auto: {pick['reason']}")
    return "\n".join(lines + notes)
