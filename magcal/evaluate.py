"""Reproduce the paper's Table I on the simulator's places A, B, C, and score the methods on real recordings.

`evaluate(seeds=10)` fits every method to simulated turns and returns the RMS heading error against the
simulator's `heading_true` over the turn's magnetometer rows, per method and place, as mean and spread over
seeds, beside the paper's numbers. Extra rows:
- oracle: the true calibration (metadata) with the TRUE attitude; the world-fixed dipoles remain, so this is the
  floor of any magnetometer-only heading, not zero;
- "<method> cross-session": the method's saved Calibration (written to JSON and read back) applied to another
  turn at the same place (other seed, start heading 120° further), with that recording's own EKF attitude;
- joint (gyro): the joint fit's own gyro-based heading (start heading + rotation angle) for the session.
`format_table(result)` prints it. `evaluate_recordings(paths)` scores each method on recordings that carry a
`heading_true` column (same-session, over the moving rows), e.g. the BROAD excerpts.
"""

from __future__ import annotations

import math

import numpy as np

from magcal.calibration import Calibration
from magcal.fit.common import heading_2d, heading_tilt
from magcal.fit.comparison import moving_rows, rms_error
from magcal.fit.preparation import fit_input
from magcal.fit.session_fit import SessionFit, fit_input_session
from magcal.methods import AUTO, PAPER_ORDER
from magcal.recording import Recording, read_recording
from magcal.simulation import simulated_recording

PLACES = ("A", "B", "C")
METHOD_ROWS = (*PAPER_ORDER, AUTO.name)
PAPER_TABLE_I = {  # RMS azimuth error, degrees, places A, B, C (Oh, Table I)
    "none": (13.3, 18.5, 42.5),
    "conventional": (6.5, 13.4, 29.0),
    "linear": (5.8, 12.2, 12.9),
    "sinusoidal": (5.1, 12.5, 28.8),
}
CROSS_SEED_OFFSET = 1000
CROSS_HEADING_STEP_DEG = 120.0


def simulated(place: str, seed: int, start_heading_deg: float | None = None) -> Recording:
    return simulated_recording(place=place, seed=seed, start_heading_deg=start_heading_deg)


def turn_mask(rec: Recording) -> np.ndarray:
    """Among the magnetometer rows, those inside the turn (metadata turn_start_s..turn_end_s)."""
    t = rec.t[rec.has_mag]
    return (t >= float(rec.metadata["turn_start_s"])) & (t <= float(rec.metadata["turn_end_s"]))


def oracle_heading(rec: Recording) -> np.ndarray:
    """The true calibration (from the metadata) with the true roll and pitch: the magnetometer-only floor."""
    rows = rec.has_mag
    hard = np.array(rec.metadata["hard_iron"].split(), dtype=float)
    soft = np.array(rec.metadata["soft_iron"].split(), dtype=float).reshape(3, 3)
    corrected = (rec.mag[rows] - hard) @ soft.T
    return heading_tilt(corrected, np.radians(rec.extra["roll_true"][rows]), np.radians(rec.extra["pitch_true"][rows]))


def _forced(session: SessionFit, name: str):
    """One method past its gates (Table I needs a number even where a gate would refuse), or auto's choice; with
    the refusals it was forced past."""
    if name == AUTO.name:
        return session.result(), []
    fit = session.fits[name]
    if fit.forced is None:
        raise fit.failure
    return fit.forced, fit.forced.warnings


def _saved_and_loaded(cal: Calibration) -> Calibration:
    """The calibration as another session sees it: through its file format."""
    return Calibration.from_dict(cal.to_dict())


def evaluate_one(place: str, seed: int, methods=METHOD_ROWS, cross_session: bool = True) -> dict:
    """Errors (deg) of every method for one simulated turn, plus refusals and auto's pick."""
    rec = simulated(place, seed)
    inp = fit_input(rec)  # the one front door, as `fit` and the session
    data = inp.data
    session = fit_input_session(inp, every_method=True)
    truth = rec.extra["heading_true"][rec.has_mag]
    turn = turn_mask(rec)
    out = {"errors": {}, "cross": {}, "refused": {}, "auto_pick": None}
    out["errors"]["none"] = rms_error(heading_2d(data.mag)[turn], truth[turn])
    out["errors"]["oracle"] = rms_error(oracle_heading(rec)[turn], truth[turn])
    if cross_session:
        start = float(rec.metadata["start_heading_deg"]) + CROSS_HEADING_STEP_DEG
        other = simulated(place, seed + CROSS_SEED_OFFSET, start_heading_deg=start % 360.0)
        other_track = fit_input(other).track
        rows = other.has_mag
        other_truth, other_turn = other.extra["heading_true"][rows], turn_mask(other)
    for name in methods:
        result, warnings = _forced(session, name)
        out["errors"][name] = rms_error(result.heading[turn], truth[turn])
        if warnings:
            out["refused"][name] = warnings[0]
        if name == "auto":
            out["auto_pick"] = result.method
        if name == "joint" and result.gyro_heading is not None:
            out["errors"]["joint (gyro)"] = rms_error(result.gyro_heading[turn], truth[turn])
        if cross_session:
            cal = _saved_and_loaded(result.calibration)
            heading = cal.heading(other.mag[rows], other_track.roll[rows], other_track.pitch[rows])
            out["cross"][name] = rms_error(heading[other_turn], other_truth[other_turn])
    return out


def evaluate(seeds: int = 10, places=PLACES, methods=METHOD_ROWS, cross_session: bool = True) -> dict:
    """Table I on the simulator: {"places", "seeds", "rows": {row: {place: {mean, std, values}}}, "paper", ...}."""
    if seeds < 1:
        raise ValueError("evaluate needs at least one seed.")
    runs = {place: [evaluate_one(place, seed, methods, cross_session) for seed in range(seeds)] for place in places}
    rows = {}
    row_names = ["none", *methods, "joint (gyro)", "oracle"]
    row_names += [f"{m} cross-session" for m in methods] if cross_session else []
    for row in row_names:
        key, source = (row[: -len(" cross-session")], "cross") if row.endswith(" cross-session") else (row, "errors")
        cells = {}
        for place in places:
            values = [run[source][key] for run in runs[place] if key in run[source]]
            if values:
                cells[place] = {"mean": float(np.mean(values)), "std": float(np.std(values)), "values": values}
        if cells:
            rows[row] = cells
    picks = {place: {} for place in places}
    refused = {}
    for place in places:
        for run in runs[place]:
            if run["auto_pick"]:
                picks[place][run["auto_pick"]] = picks[place].get(run["auto_pick"], 0) + 1
            for name, why in run["refused"].items():
                refused.setdefault(name, why)
    result = {"places": list(places), "seeds": seeds, "rows": rows, "auto_picks": picks, "forced_past_gates": refused,
              "paper": {k: dict(zip(PLACES, v)) for k, v in PAPER_TABLE_I.items()}}
    result["targets"] = check_targets(result)
    return result


def check_targets(result: dict) -> dict:
    """The accuracy targets: best method and auto within 1.3 x oracle + 0.5°, cross-session <= 1.5 x same-session."""
    rows, checks = result["rows"], {}
    for place in result["places"]:
        floor = 1.3 * rows["oracle"][place]["mean"] + 0.5
        candidates = [m for m in PAPER_ORDER if m in rows]
        best = min(candidates, key=lambda m: rows[m][place]["mean"])
        checks[f"best_within_floor_{place}"] = {"best": best, "value": rows[best][place]["mean"], "limit": floor,
                                                "ok": rows[best][place]["mean"] <= floor}
        if "auto" in rows:
            checks[f"auto_within_floor_{place}"] = {"value": rows["auto"][place]["mean"], "limit": floor,
                                                    "ok": rows["auto"][place]["mean"] <= floor}
        for name in ("joint", "auto"):
            cross = rows.get(f"{name} cross-session", {}).get(place)
            if cross:
                same = rows[name][place]["mean"]
                checks[f"{name}_cross_session_{place}"] = {"value": cross["mean"], "limit": 1.5 * same,
                                                           "ok": cross["mean"] <= 1.5 * same}
    return checks


def format_table(result: dict) -> str:
    """Table I beside ours: one line per row, `mean ± std (paper)` per place."""
    places = result["places"]
    width = 24
    lines = [f"RMS heading error, degrees, over {result['seeds']} seed(s): ours mean ± spread (paper's Table I)",
             "method".ljust(width) + "".join(f"place {p}".rjust(22) for p in places)]
    for row, cells in result["rows"].items():
        text = row.ljust(width)
        for place in places:
            cell = cells.get(place)
            paper = result["paper"].get(row, {}).get(place)
            value = f"{cell['mean']:.1f} ± {cell['std']:.1f}" if cell else "-"
            value += f" ({paper:.1f})" if paper is not None else "       "
            text += value.rjust(22)
        lines.append(text)
    picks = "; ".join(f"{p}: " + ", ".join(f"{m} x{n}" for m, n in result["auto_picks"][p].items()) for p in places)
    lines.append(f"auto picked: {picks}")
    for name, why in result["forced_past_gates"].items():
        lines.append(f"{name} was forced past a gate ({why.removeprefix('forced past a quality gate: ')})")
    for key, check in result["targets"].items():
        lines.append(f"target {key}: {check['value']:.2f} <= {check['limit']:.2f} {'ok' if check['ok'] else 'MISSED'}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------------
# Real recordings with a reference heading


def evaluate_recording(rec: Recording, methods=METHOD_ROWS) -> dict:
    """Same-session RMS heading error of each method on one recording with `heading_true` (NaN where refused)."""
    if "heading_true" not in rec.extra:
        raise ValueError(f"{rec.source} has no heading_true column to score against.")
    inp = fit_input(rec)
    rec, track, data = inp.recording, inp.track, inp.data
    use = moving_rows(rec, track)
    truth = rec.extra["heading_true"][rec.has_mag][use]
    out = {"source": rec.source, "rows_scored": int(use.sum()), "errors": {}, "gated": {}, "auto_pick": None}
    # The raw heading with the filter's tilt: what the recording gives with no calibration at all.
    out["errors"]["none (tilt-compensated)"] = rms_error(heading_tilt(data.mag, data.roll, data.pitch)[use], truth)
    session = fit_input_session(inp, every_method=True)
    for name in methods:
        if name == AUTO.name:
            result = session.chosen
            if result is None:
                out["gated"][name] = str(session.refusal)
            else:
                out["auto_pick"] = result.method
        else:
            fit = session.fits[name]
            result = fit.forced
            if fit.refused is not None:
                out["gated"][name] = fit.refused
        out["errors"][name] = rms_error(result.heading[use], truth) if result is not None else math.nan
    return out


def evaluate_recordings(paths, methods=METHOD_ROWS) -> list[dict]:
    return [evaluate_recording(read_recording(p), methods) for p in paths]


def format_recordings(results: list[dict]) -> str:
    names = list(results[0]["errors"]) if results else []
    lines = ["RMS heading error, degrees, same session, over moving rows with a reference heading "
             "(* = refused by a quality gate, number from a forced fit)"]
    lines.append("recording".ljust(42) + "".join(n[:12].rjust(13) for n in names))
    for r in results:
        cells = "".join((f"{r['errors'][n]:.1f}" + ("*" if n in r["gated"] else " ")).rjust(13) for n in names)
        lines.append(str(r["source"]).split("/")[-1][:41].ljust(42) + cells)
        if r["auto_pick"]:
            lines.append(f"  auto picked {r['auto_pick']}")
    return "\n".join(lines)
