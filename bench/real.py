"""The real recordings (calibrate on one part, check heading on another), beside the data set's baselines.

    python bench/real.py [REAL_DATA_DIR] [--cases NAME ...]

REAL_DATA_DIR defaults to ../shared/data/real beside the checkout (its README describes the cases and
baselines). For each case: `magcal fit` (method auto) on calib.csv, then `magcal heading` on test.csv with that
calibration, RMS heading error (deg, wrapped) against truth_test.csv, rows matched on t within
1e-6 s. Beside it: the same heading filter with an identity calibration (what
the board does with no new calibration) and with the baselines' own ellipsoid calibration (meta.json
fits_on_calib; its sphere where it has no ellipsoid), against vqf given that same ellipsoid calibration
(f_vqf_ellipsoid). The ratio is ours over the
best baseline; the last lines are the median ratio and the worst.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from magcal.calibration import Calibration
from magcal.errors import MagcalError
from magcal.fit import fit
from magcal.heading import track_heading
from magcal.recording import read_recording

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_heading import meta_calibration, read_truth, rms_against_truth  # noqa: E402  (bench/real_heading.py)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
BASELINES = ("a_raw", "b_os", "c_sphere", "d_ellipsoid", "e_vqf_os", "f_vqf_ellipsoid")


def truth_rms(rec, cal: Calibration, t_truth, h_truth) -> float:
    """RMS (deg) of `magcal heading` with `cal` on `rec` against the truth, rows matched on t within 1e-6 s;
    NaN when the filter gives no heading."""
    try:
        track = track_heading(rec, cal)
    except MagcalError:
        return float("nan")
    rows = rec.has_mag
    return rms_against_truth(track.t[rows], track.heading[rows], t_truth, h_truth)


def main(argv) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", default=str(DATA))
    parser.add_argument("--cases", nargs="*")
    args = parser.parse_args(argv[1:])
    root = Path(args.data)
    if not (root / "index.json").exists():
        print(f"no real data at {root}")
        return 1
    cases = args.cases or json.loads((root / "index.json").read_text())["cases"]
    print(f"{'case':40s} {'method':10s} {'ours':>6s} {'best':>6s} {'ratio':>6s} {'ident':>6s} "
          f"{'ell+ours':>8s} {'ell+vqf':>8s} {'fit s':>6s}")
    ratios = []
    for case in cases:
        folder = root / case
        meta = json.loads((folder / "meta.json").read_text())
        calib, test = read_recording(folder / "calib.csv"), read_recording(folder / "test.csv")
        truth = read_truth(folder)
        start = time.perf_counter()
        result = fit(calib, method="auto")
        fit_s = time.perf_counter() - start
        ours = truth_rms(test, result.calibration, *truth)
        known = [meta["baselines"][k]["rms"] for k in BASELINES if meta["baselines"].get(k, {}).get("rms") is not None]
        best = min(known)
        identity = truth_rms(test, Calibration.identity(), *truth)
        ell_ours = truth_rms(test, meta_calibration(folder)[0], *truth)
        ell_vqf = (meta["baselines"].get("f_vqf_ellipsoid") or {}).get("rms")
        ratios.append(ours / best)
        print(f"{case:40s} {result.method:10s} {ours:6.2f} {best:6.2f} {ours / best:6.2f} {identity:6.2f} "
              f"{ell_ours:8.2f} {ell_vqf if ell_vqf is not None else float('nan'):8.2f} {fit_s:6.2f}", flush=True)
    print(f"median ratio ours / best baseline: {np.median(ratios):.3f}; worst {max(ratios):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
