"""Benchmark: how long `magcal fit` takes, beside a plain closed-form ellipsoid fit on the same readings.

Targets (issue 23): `magcal fit` (auto) under 1 s wall for a 10,000-row recording, start-up included; the fit
proper (every method fitted, cross-validated and chosen on prepared readings) under 0.3 s; about linear growth
to 1M rows, under 5 s in all.

For each size (1k, 10k, 100k, 1M rows; simulated level turns at place B, 100 Hz, as many turns as fit) it prints
the medians over --runs of:
- `magcal fit REC --json` as a user runs it, in a fresh process (start-up, reading the CSV, the attitude filter
  and the fit), wall clock;
- the parts in process: preparing the fit input (`magcal.fit.preparation.fit_input`: the gyro-bias estimate, the
  attitude filter, the gyro's orientation) and the fit proper (`fit_input_session`, auto);
- the plain closed-form ellipsoid (`magcal.fit.ellipsoid.fit_quadric`, one eigen-decomposition: the algebraic
  fit MotionCal's and most tools' first step is) on the same magnetometer readings;
- each method's fit alone (`--methods`).
`--recording PATH` (repeatable) adds recordings of your own, e.g. a 3-D motion. CPU seconds are printed beside
the wall clock: on a shared machine they show what the work costs when other programs compete for the cores.
BLAS runs single-threaded (set before numpy loads): threaded BLAS only adds contention for these small matrices.

Run by hand: `python bench/fit.py [--runs 3] [--sizes 1000,10000,100000,1000000] [--recording PATH]`.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

from devices.simulated import simulate  # noqa: E402
from magcal.fit import DATA_FITS  # noqa: E402
from magcal.fit.ellipsoid import fit_quadric  # noqa: E402
from magcal.fit.preparation import fit_input  # noqa: E402
from magcal.fit.session_fit import fit_input_session  # noqa: E402
from magcal.recording import Recording, read_recording, write_recording  # noqa: E402

SIZES = (1_000, 10_000, 100_000, 1_000_000)
ROOT = Path(__file__).resolve().parents[1]


def big_recording(n_rows: int) -> Recording:
    """One continuous simulated recording at place B of about n_rows rows (100 Hz): 3 s still, as many full turns
    as fit at about 15°/s (at least one, faster for the small sizes), 3 s still."""
    turns = max(1, round(n_rows / 2400))
    sim = simulate("B", seed=1, turns=turns, turn_s=max(n_rows / 100.0 - 6.0, 2.0))
    return Recording.from_columns(sim.columns, sim.metadata, source=f"<place B, {n_rows} rows>")


def median_time(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_cpu(fn, runs: int) -> float:
    """CPU seconds of this process (less sensitive than the wall clock to other programs on a shared machine)."""
    times = []
    for _ in range(runs):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times)


def cli_seconds(path: Path, runs: int) -> tuple[float, float]:
    """Wall and CPU time (user + system) of `python -m magcal fit PATH --json` in a fresh process (this checkout
    first on the path)."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    walls, cpus = [], []
    for _ in range(runs):
        before = os.times()
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "magcal", "fit", str(path), "--json"], env=env, check=False, cwd=ROOT,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        walls.append(time.perf_counter() - start)
        after = os.times()
        cpus.append(after.children_user - before.children_user + after.children_system - before.children_system)
    return statistics.median(walls), statistics.median(cpus)


def bench(label: str, rec: Recording, path: Path, runs: int, methods) -> dict:
    inp = fit_input(rec)
    cli_wall, cli_cpu = cli_seconds(path, runs)
    out = {
        "rows": len(rec),
        "cli": cli_wall,
        "cli_cpu": cli_cpu,
        "prepare": median_time(lambda: fit_input(rec), runs),
        "fit": median_time(lambda: fit_input_session(inp), runs),
        "fit_cpu": median_cpu(lambda: fit_input_session(inp), runs),
        "quadric": median_time(lambda: fit_quadric(inp.data.mag), runs),
    }
    out.update({m: median_time(lambda m=m: DATA_FITS[m](inp.data, force=True), runs) for m in methods})
    chosen = fit_input_session(inp).chosen
    print(f"{label:>28} {len(rec):>9,} rows: magcal fit {out['cli']:6.2f} s wall ({out['cli_cpu']:.2f} s CPU) | "
          f"prepare {out['prepare']:6.3f} s | fit proper {out['fit']:6.3f} s ({out['fit_cpu']:.3f} s CPU, "
          f"{chosen.method if chosen else 'refused'}) | plain closed-form "
          f"ellipsoid {1000 * out['quadric']:7.2f} ms"
          + "".join(f" | {m} {1000 * out[m]:.0f} ms" for m in methods), flush=True)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)))
    parser.add_argument("--methods", default="", help="comma-separated methods to time alone as well")
    parser.add_argument("--recording", action="append", default=[], help="a recording of your own to time too")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    methods = [m for m in args.methods.split(",") if m]
    print(f"medians of {args.runs} run(s); times in seconds unless marked")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",") if s):
            rec = big_recording(n)
            path = Path(tmp) / f"rec_{n}.csv"
            write_recording(path, rec)
            results[n] = bench("simulated level turns", rec, path, 1 if n >= 1_000_000 else args.runs, methods)
    for path in args.recording:
        bench(Path(path).parent.name or Path(path).name, read_recording(path), Path(path), args.runs, methods)
    sizes = sorted(results)
    for small, big in zip(sizes, sizes[1:]):
        for part in ("cli", "prepare", "fit"):
            ratio = results[big][part] / max(results[small][part], 1e-9)
            print(f"growth {small:,} -> {big:,} rows ({big / small:.0f}x): {part} x{ratio:.1f}")
    if 10_000 in results:
        r = results[10_000]
        print(f"targets at 10,000 rows: magcal fit {r['cli']:.2f} s wall, {r['cli_cpu']:.2f} s CPU (< 1 s); fit proper "
              f"{r['fit']:.3f} s wall, {r['fit_cpu']:.3f} s CPU (< 0.3 s)")
    if 1_000_000 in results:
        big = results[1_000_000]
        print(f"target at 1M rows: magcal fit {big['cli']:.1f} s wall, {big['cli_cpu']:.1f} s CPU (< 5 s)")


if __name__ == "__main__":
    main()
