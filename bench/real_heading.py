"""magcal's heading filter on the real development recordings, beside vqf with the same inputs.

    python bench/real_heading.py [--cases-dir DIR] [--cases NAME ...] [--vqf] [--check]

For every case in ../shared/data/real (README.md there): the baselines' own ellipsoid calibration from meta.json
(`fits_on_calib.ellipsoid`: m_cal = W (m - center)) becomes a magcal Calibration with the field strength and dip
it implies on calib.csv (quasi-static rows, accelerometer tilt). `magcal heading`'s filter (`track_heading`) runs
on test.csv with it and with the identity calibration, and the RMS heading error against truth_test.csv is
computed with rows matched on t within 1e-6 s and differences wrapped to +-180.
`f_vqf` is meta.json's `baselines.f_vqf_ellipsoid`; `--vqf` also runs vqf (default parameters) on the same inputs:
`vqf_here` is the causal `vqf.VQF` the baseline used (it reproduces f_vqf to ~0.3°), `vqf_off` is `vqf.offlineVQF`,
which, like magcal's filter, sees the whole recording; and `--check` reproduces `d_ellipsoid` (accelerometer tilt
and the calibrated magnetometer, no filter) to confirm the W / center convention. A case without an ellipsoid fit
(the planar iphone5_texting_turn) uses meta.json's sphere fit instead and is compared with the best baseline.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from magcal.calibration import Calibration
from magcal.heading import track_heading
from magcal.recording import read_recording

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
TOL = 1e-6  # s: a truth row is scored against the output row with the same t


def meta_calibration(case_dir: Path) -> tuple[Calibration, str]:
    """The baselines' ellipsoid (or, failing that, sphere) fit as a Calibration, field and dip from calib.csv."""
    meta = json.loads((case_dir / "meta.json").read_text())
    fits = meta["fits_on_calib"]
    if "W" in fits.get("ellipsoid", {}):
        w, center, label = np.array(fits["ellipsoid"]["W"]), np.array(fits["ellipsoid"]["center"]), "ellipsoid"
    else:
        w, center, label = np.eye(3), np.array(fits["sphere"]["center"]), "sphere"
    cal = Calibration(hard_iron=center, soft_iron=w, deviation=np.zeros(5), heading_mode="tilt",
                      field_uT=math.nan, dip_deg=math.nan, method=f"meta {label}")
    field, dip = field_and_dip(read_recording(case_dir / "calib.csv"), cal)
    return Calibration(hard_iron=center, soft_iron=w, deviation=np.zeros(5), heading_mode="tilt",
                       field_uT=field, dip_deg=dip, method=f"meta {label}"), label


def field_and_dip(rec, cal: Calibration) -> tuple[float, float]:
    """Median field strength (µT) and dip (deg) of the corrected field over quasi-static rows of a recording."""
    f = np.linalg.norm(rec.accel, axis=1)
    rate = np.linalg.norm(rec.gyro, axis=1)
    quiet = rec.has_mag & (np.abs(f - np.median(f)) < 0.5) & (rate < 0.5)
    if quiet.sum() < 20:
        quiet = rec.has_mag
    m = cal.correct(rec.mag[quiet])
    down = -rec.accel[quiet] / f[quiet, None]
    magnitude = np.linalg.norm(m, axis=1)
    dip = np.degrees(np.arcsin(np.clip(np.sum(m * down, axis=1) / magnitude, -1, 1)))
    return float(np.median(magnitude)), float(np.median(dip))


def read_truth(case_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(case_dir / "truth_test.csv", delimiter=",", names=True, comments="#")
    return np.asarray(data["t"], float), np.asarray(data["heading_true"], float)


def rms_against_truth(t_out, h_out, t_truth, h_truth) -> float:
    """The RMS heading error: each truth row matched to the output row with the same t (within 1e-6 s)."""
    order = np.argsort(t_out)
    t_sorted, h_sorted = t_out[order], h_out[order]
    k = np.clip(np.searchsorted(t_sorted, t_truth - TOL), 0, len(t_sorted) - 1)
    ok = (np.abs(t_sorted[k] - t_truth) <= TOL) & np.isfinite(h_sorted[k]) & np.isfinite(h_truth)
    err = (h_sorted[k][ok] - h_truth[ok] + 180.0) % 360.0 - 180.0
    return float(np.sqrt(np.mean(err**2))) if ok.any() else math.nan


def tilt_heading(rec, cal: Calibration) -> np.ndarray:
    """The d_ellipsoid baseline: accelerometer tilt and the calibrated field, no filter (deg, every row)."""
    return cal.heading(rec.mag, *accel_roll_pitch(rec.accel))


def accel_roll_pitch(accel):
    """The paper's eq. (1) in docs/design.md's frames: pitch = asin(f_x / g), roll = atan2(-f_y, -f_z), radians."""
    g = np.linalg.norm(accel, axis=1)
    return np.arctan2(-accel[:, 1], -accel[:, 2]), np.arcsin(np.clip(accel[:, 0] / g, -1, 1))


def vqf_heading(rec, cal: Calibration, offline: bool = False) -> np.ndarray:
    """vqf's 9-D heading (deg) on the calibrated data, default parameters; vqf works in a z-up frame, so FRD -> FLU.

    The meta.json baseline is the causal filter (`vqf.VQF.updateBatch`); `offline=True` runs `vqf.offlineVQF`.
    """
    import vqf
    from scipy.spatial.transform import Rotation

    to_flu = np.array([1.0, -1.0, -1.0])
    mag = cal.correct(rec.mag)
    if np.isnan(mag).any():  # vqf wants a reading on every row: hold the last one
        idx = np.maximum.accumulate(np.where(rec.has_mag, np.arange(len(rec)), 0))
        mag = mag[idx]
    gyr, acc = np.ascontiguousarray(rec.gyro * to_flu), np.ascontiguousarray(rec.accel * to_flu)
    mag = np.ascontiguousarray(mag * to_flu)
    dt = float(np.median(np.diff(rec.t)))
    out = vqf.offlineVQF(gyr, acc, mag, dt) if offline else vqf.VQF(dt).updateBatch(gyr, acc, mag)
    x_axis = Rotation.from_quat(out["quat9D"][:, [1, 2, 3, 0]]).as_matrix()[:, :, 0]  # FLU x in ENU
    return np.degrees(np.arctan2(x_axis[:, 0], x_axis[:, 1])) % 360.0


def run_case(case_dir: Path, with_vqf: bool, check: bool) -> dict:
    meta = json.loads((case_dir / "meta.json").read_text())
    baselines = {k: (v or {}).get("rms") for k, v in meta["baselines"].items()}
    cal, label = meta_calibration(case_dir)
    rec = read_recording(case_dir / "test.csv")
    t_truth, h_truth = read_truth(case_dir)
    row = dict(case=case_dir.name, fit=label, field=cal.field_uT, dip=cal.dip_deg,
               f_vqf=baselines.get("f_vqf_ellipsoid"),
               best=min(v for v in baselines.values() if v is not None))
    start = time.perf_counter()
    track = track_heading(rec, cal)
    row["seconds"] = time.perf_counter() - start
    m = track.has_mag
    row["ours"] = rms_against_truth(track.t[m], track.heading[m], t_truth, h_truth)
    row["coasted"] = track.coasted_fraction
    ident = Calibration.identity()
    track_id = track_heading(rec, ident)
    row["identity"] = rms_against_truth(track_id.t[m], track_id.heading[m], t_truth, h_truth)
    if with_vqf:
        row["vqf_here"] = rms_against_truth(rec.t, vqf_heading(rec, cal), t_truth, h_truth)
        row["vqf_offline"] = rms_against_truth(rec.t, vqf_heading(rec, cal, offline=True), t_truth, h_truth)
    if check:
        row["d_here"] = rms_against_truth(rec.t[m], tilt_heading(rec, cal)[m], t_truth, h_truth)
        row["d_meta"] = baselines.get("d_ellipsoid")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases-dir", type=Path, default=DATA)
    ap.add_argument("--cases", nargs="*")
    ap.add_argument("--vqf", action="store_true", help="also run vqf on the same inputs")
    ap.add_argument("--check", action="store_true", help="also reproduce d_ellipsoid (convention check)")
    a = ap.parse_args(argv)
    dirs = sorted(d for d in a.cases_dir.iterdir() if (d / "meta.json").exists() and (not a.cases or d.name in a.cases))
    if not dirs:
        print(f"no cases in {a.cases_dir}")
        return 1
    head = f"{'case':40s} {'fit':9s} {'field':>6s} {'dip':>5s} {'ours':>6s} {'f_vqf':>6s} {'ident':>6s} {'coast':>6s}"
    head += (" vqf_here vqf_off" if a.vqf else "") + (" d_here d_meta" if a.check else "") + "  best"
    print(head)
    worse = 0
    for d in dirs:
        r = run_case(d, a.vqf, a.check)
        f_vqf = "-" if r["f_vqf"] is None else f"{r['f_vqf']:6.2f}"
        line = (f"{r['case']:40s} {r['fit']:9s} {r['field']:6.1f} {r['dip']:5.1f} {r['ours']:6.2f} {f_vqf:>6s} "
                f"{r['identity']:6.2f} {r['coasted']:6.1%}")
        if a.vqf:
            line += f" {r['vqf_here']:8.2f} {r['vqf_offline']:8.2f}"
        if a.check:
            line += f" {r['d_here']:6.2f} {r['d_meta'] if r['d_meta'] is not None else float('nan'):6.2f}"
        line += f" {r['best']:5.2f}"
        reference = r["f_vqf"] if r["f_vqf"] is not None else r["best"]
        if r["ours"] > reference:
            worse += 1
            line += "  WORSE"
        print(line, flush=True)
    print(f"cases worse than f_vqf_ellipsoid (best baseline where it has none): {worse}/{len(dirs)}")
    print("ours/ident: magcal heading with the meta calibration / with the identity; coast: share of magnetometer "
          "readings through which the gyro carried the heading")
    return 0


if __name__ == "__main__":
    sys.exit(main())
