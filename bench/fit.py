"""Benchmark: fit time of each method for 1k, 10k, 100k and 1M magnetometer readings, and peak memory of a
full 1M-row fit. Targets: ellipsoid under 100 ms at 100k readings; the 1M-row fit under 1.5 GB.

Run by hand: `python bench/fit.py [--runs 3] [--skip-1m-for joint,auto]`. The readings are simulated turns
(place B, one continuous recording of the size with as many turns as fit), with the attitude track computed
beforehand, so the times are the fits alone. BLAS runs single-threaded (set before numpy loads): on a shared
machine threaded BLAS only adds contention for these tall, thin matrices. Each memory figure comes from a fresh
subprocess (ru_maxrss) that loads a simulated 1M-row recording (saved as .npz by the parent) and runs
`fit(rec, method)` on it, EKF included. "about linear" allows up to 1.5x per reading from 100k to 1M (caches).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from devices.simulated import simulate  # noqa: E402
from magcal.fit import DATA_FITS, auto  # noqa: E402
from magcal.fit.preparation import prepare  # noqa: E402
from magcal.methods import AUTO, PAPER_ORDER  # noqa: E402
from magcal.recording import Recording  # noqa: E402

SIZES = (1_000, 10_000, 100_000, 1_000_000)
METHODS = (*PAPER_ORDER, AUTO.name)

MEMORY_CHILD = r"""
import os
os.environ["OPENBLAS_NUM_THREADS"] = "1"
import json, resource, sys, time
import numpy as np
from magcal.fit import fit
from magcal.recording import Recording
with np.load(sys.argv[2]) as saved:
    rec = Recording.from_columns({k: saved[k] for k in saved.files}, {})
start = time.perf_counter()
result = fit(rec, sys.argv[1], force=True)
print(json.dumps({"seconds": time.perf_counter() - start, "method": result.method,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def big_recording(n_rows: int):
    """One continuous simulated recording at place B of about n_rows rows (100 Hz): 3 s still, as many full turns
    as fit at about 15°/s (at least one, faster for the small sizes), 3 s still."""
    turns = max(1, round(n_rows / 2400))
    sim = simulate("B", seed=1, turns=turns, turn_s=max(n_rows / 100.0 - 6.0, 2.0))
    return Recording.from_columns(sim.columns, sim.metadata)


def fit_data(n: int):
    """FitData of the first n magnetometer readings of `big_recording(n)` (attitude tracked beforehand)."""
    data = prepare(big_recording(n + 1))
    return data.subset(np.arange(min(n, len(data))))


def time_fit(method: str, data, runs: int) -> float:
    fn = auto.fit_from_data if method == "auto" else DATA_FITS[method]
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn(data, force=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--skip-1m-for", default="", help="comma-separated methods not timed at 1M readings")
    parser.add_argument("--no-memory", action="store_true")
    args = parser.parse_args()
    skip_1m = {m for m in args.skip_1m_for.split(",") if m}
    warnings.simplefilter("ignore")

    results = {}
    for n in SIZES:
        data = fit_data(n)
        for method in METHODS:
            if n == 1_000_000 and method in skip_1m:
                print(f"{method:>12} {n:>9,} readings: skipped (--skip-1m-for)")
                continue
            runs = 1 if n == 1_000_000 else args.runs
            seconds = time_fit(method, data, runs)
            results[(method, n)] = seconds
            print(f"{method:>12} {n:>9,} readings: {1000 * seconds:10.1f} ms (median of {runs})", flush=True)

    print("growth from 100k to 1M readings (10x more data; 10x = linear):")
    for method in METHODS:
        if (method, 1_000_000) in results:
            ratio = results[(method, 1_000_000)] / results[(method, 100_000)]
            verdict = "linear or better" if ratio <= 11 else "about linear" if ratio <= 15 else "WORSE than linear"
            print(f"{method:>12}: x{ratio:.1f} ({verdict})")

    if not args.no_memory:
        rec = big_recording(1_000_000)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "rec.npz")
            np.savez(path, **{name: rec.column(name) for name in rec.column_names})
            for method in ("ellipsoid", "joint", "auto"):
                out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, method, path], capture_output=True,
                                     text=True, check=True)
                info = json.loads(out.stdout.strip().splitlines()[-1])
                print(f"full fit of a {len(rec):,}-row recording ({method} -> {info['method']}): "
                      f"{info['seconds']:.1f} s incl. the EKF, peak {info['peak_mb']:.0f} MB")
    print(f"fit_ellipsoid_100k: {1000 * results[('ellipsoid', 100_000)]:.1f} ms")


if __name__ == "__main__":
    main()
