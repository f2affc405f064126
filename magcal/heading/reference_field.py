"""The local field's strength and dip, learned from the recording (vqf-style new-field acceptance)."""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import maximum_filter, median_filter

from magcal.calibration import Calibration


def reference_field(t, m_g, magnitude, dip, rows, w, quiet, calibration: Calibration, s):
    """The local field's strength and dip at every row: the calibration's where the recording agrees, else learned.

    The model: an undisturbed field is fixed in space, so in the gyro frame (fixed in space up to the gyro's slow
    drift) its vector stays put while the board turns; a disturbance moves it (a magnet on the board turns with
    the board, a steel beam changes the field as the board is carried past it). A reading is *steady* when all
    readings within ±steady_s/2 lie within `tol` of their median vector while the gyro turned by at least
    `steady_turn_deg` (a field that stays put only because nothing turned says nothing; vqf likewise counts a
    candidate field's time only while the gyro turns). `tol` is `steady_sigma` robust standard deviations of the
    readings' own scatter about that median, so it scales with the magnetometer's noise and the calibration's
    residual error instead of being a fixed number of µT.

    Strength and dip are learned from readings that are steady and `quiet` (where the accelerometer gives the
    vertical well, which the dip needs). The first reference is the calibration's saved strength and dip
    (measured at rest when it was made) if the learned medians agree with them within field_tolerance and
    dip_tolerance_deg, else the learned medians (the calibration was carried to another room or city). Then,
    as vqf's new-field acceptance does, the steady readings are walked through in time: a candidate field that
    disagrees with the reference but stays together (within the same tolerances) for `new_field_s` of turning
    time becomes the reference, from the candidate's start (offline, nothing forces the filter to wait).
    Returns (field_ref, dip_ref) per row and a note saying which was used and whether the field changed.
    """
    idx, steady, dt = _steady_readings(t, m_g, rows, w, s)
    learn = steady & quiet[idx]
    saved_field, saved_dip = calibration.field_uT, calibration.dip_deg
    have_saved = not (math.isnan(saved_field) or math.isnan(saved_dip))
    if learn.sum() < 10:
        if have_saved:
            return (np.full(len(t), saved_field), np.full(len(t), saved_dip),
                    "field strength and dip: the calibration's (the recording never held a steady field to learn from)")
        learn = np.ones(len(idx), dtype=bool)  # nothing better: the recording's own medians
    rows_l = idx[learn]
    t_l, b_l, d_l = t[rows_l], magnitude[rows_l], dip[rows_l]

    # the first reference: the calibration's if the recording's steady field agrees with it (over the whole
    # recording or its first new_field_s), else the recording's median steady field
    first_b, first_d = float(np.median(b_l)), float(np.median(d_l))
    early = t_l <= t_l[0] + s.new_field_s
    early_b, early_d = float(np.median(b_l[early])), float(np.median(d_l[early]))
    saved_kept = have_saved and (_near(first_b, first_d, saved_field, saved_dip, s)
                                 or _near(early_b, early_d, saved_field, saved_dip, s))
    ref_b, ref_d = (saved_field, saved_dip) if saved_kept else (first_b, first_d)
    t_a = t[idx]
    credit = np.where(learn, np.minimum(np.diff(t_a, prepend=t_a[0]), 2 * dt), 0.0)
    changes = [(t[0], ref_b, ref_d)] + _new_fields(t_a, magnitude[idx], dip[idx], credit, ref_b, ref_d, s)
    starts = np.array([c[0] for c in changes])
    which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(changes) - 1)
    field_ref = np.array([c[1] for c in changes])[which]
    dip_ref = np.array([c[2] for c in changes])[which]
    moved = f"; a new steady field was taken up {len(changes) - 1} time(s)" if len(changes) > 1 else ""
    if saved_kept:
        note = "field strength and dip: the calibration's, which the recording agrees with" + moved
    elif have_saved:
        note = (f"field strength and dip learned from the recording ({first_b:.1f} µT, {first_d:.1f}°): the "
                f"calibration's ({saved_field:.1f} µT, {saved_dip:.1f}°) do not hold here" + moved)
    else:
        note = f"field strength and dip learned from the recording ({first_b:.1f} µT, {first_d:.1f}°)" + moved
    return field_ref, dip_ref, note


def _steady_readings(t, m_g, rows, w, s):
    """The magnetometer rows, which of them are steady in the gyro frame while the board turns, and their step."""

    idx = np.flatnonzero(rows)
    m = m_g[idx]
    dt = float(np.median(np.diff(t[idx]))) if len(idx) > 1 else 1.0
    k = max(3, int(round(s.steady_s / dt)) | 1)
    local = np.column_stack([median_filter(m[:, c], size=k, mode="nearest") for c in range(3)])  # 1-D: fast path
    spread = np.linalg.norm(m - local, axis=1)
    tol = s.steady_sigma * float(np.median(spread)) / 1.538  # median norm of a 3-D Gaussian residual = 1.538 sigma
    turned = np.concatenate([[0.0], np.cumsum(np.linalg.norm(w[1:], axis=1) * np.diff(t))])[idx]
    pos = np.arange(len(idx))
    lo, hi = np.clip(pos - k // 2, 0, len(idx) - 1), np.clip(pos + k // 2, 0, len(idx) - 1)
    steady_here = (maximum_filter(spread, size=k, mode="nearest") < tol) & (
        turned[hi] - turned[lo] >= np.radians(s.steady_turn_deg))
    return idx, maximum_filter(steady_here.astype(np.uint8), size=k, mode="nearest").astype(bool), dt


def _near(b, d, b_ref, d_ref, s) -> bool:
    """The same field: strength within field_tolerance and dip within dip_tolerance_deg."""
    return abs(b - b_ref) <= s.field_tolerance * b_ref and abs(d - d_ref) <= s.dip_tolerance_deg


def _new_fields(t_a, b_a, d_a, credit, ref_b, ref_d, s) -> list:
    """vqf's new-field acceptance, walked through in time: [(start time, strength, dip)] of each field taken up.

    A candidate that every reading stays close to (within the tolerances) while disagreeing with the reference,
    for new_field_s of `credit` (steady turning time), becomes the reference from its start.
    """
    changes = []
    credit = credit.tolist()
    cand_start, cand_b, cand_d, cand_time = 0, b_a[0], d_a[0], 0.0
    for i, (b, d) in enumerate(zip(b_a.tolist(), d_a.tolist())):
        if _near(b, d, ref_b, ref_d, s):
            cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
        elif _near(b, d, cand_b, cand_d, s):
            cand_time += credit[i]  # only steady readings while turning count, as vqf counts only while turning
            if cand_time >= s.new_field_s:
                ref_b, ref_d = float(np.median(b_a[cand_start:i + 1])), float(np.median(d_a[cand_start:i + 1]))
                changes.append((t_a[cand_start], ref_b, ref_d))
                cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
        else:  # any reading that leaves the candidate ends it
            cand_start, cand_b, cand_d, cand_time = i, b, d, 0.0
    return changes
