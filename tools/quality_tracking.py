"""How well the estimated heading error of a fit tracks the true error.

    python tools/quality_tracking.py [--seeds 10] [--real DIR]

For each simulated turn (places A, B, C) and each real case with truth on its calibration recording
(../shared/data/real/*/truth_calib.csv), `magcal fit` (auto) gives `est_heading_rms_deg`; the true error is the
RMS of the fit's own corrected heading against the truth on the same readings (moving rows on the simulator).
Prints each pair, the ratio est / true, and the spread of the ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from magcal.angles import wrap_180
from magcal.fit import fit
from magcal.recording import read_recording
from magcal.simulation import simulated_recording

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def rms(a, b) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.sqrt(np.mean(wrap_180(a[ok] - b[ok]) ** 2)))


def simulated(seeds: int):
    for place in "ABC":
        for seed in range(seeds):
            rec = simulated_recording(place=place, seed=seed)
            result = fit(rec)
            truth = rec.extra["heading_true"][rec.has_mag]
            yield f"sim {place} seed {seed}", result, rms(result.heading, truth)


def real(root: Path):
    if not (root / "index.json").exists():
        return
    for case in json.loads((root / "index.json").read_text())["cases"]:
        truth_path = root / case / "truth_calib.csv"
        if not truth_path.exists():
            continue
        rec = read_recording(root / case / "calib.csv")
        truth = np.loadtxt(truth_path, delimiter=",", skiprows=1, comments="#", ndmin=2)
        result = fit(rec)
        t = rec.t[rec.has_mag]
        idx = np.clip(np.searchsorted(t, truth[:, 0]), 0, len(t) - 1)
        near = np.abs(t[idx] - truth[:, 0]) < 1e-6
        yield f"real {case}", result, rms(result.heading[idx[near]], truth[near, 1])


def main(argv) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--real", default=str(REAL))
    args = parser.parse_args(argv[1:])
    ratios = {"sim": [], "real": []}
    print(f"{'case':52s} {'method':10s} {'estimated':>9s} {'true':>7s} {'ratio':>6s}")
    for name, result, true in [*simulated(args.seeds), *real(Path(args.real))]:
        est = float(result.quality.get("est_heading_rms_deg", np.nan))
        ratio = est / true if true > 0 else np.nan
        ratios[name.split()[0]].append(ratio)
        print(f"{name:52s} {result.method:10s} {est:9.2f} {true:7.2f} {ratio:6.2f}", flush=True)
    for kind, values in ratios.items():
        v = np.array([r for r in values if np.isfinite(r)])
        if len(v):
            within = np.mean((v >= 1 / 1.5) & (v <= 1.5))
            print(f"{kind}: ratio est/true median {np.median(v):.2f}, range {v.min():.2f}-{v.max():.2f}, "
                  f"{100 * within:.0f}% within a factor of 1.5")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
