"""Benchmark: read a 1,000,000-row recording. Targets: under 1 s (issue 23) and under 0.5 GB peak memory.

Run by hand: `python bench/recording.py [--rows N]`. Each read runs in a fresh subprocess so its peak resident
memory (ru_maxrss) is its own; the figure includes the interpreter and numpy (~60 MB, printed separately).
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
import numpy
from magcal.recording import read_recording
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
rec = read_recording(sys.argv[1])
elapsed = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"rows": len(rec), "seconds": elapsed, "peak_mb": peak / 1024, "baseline_mb": base / 1024}))
"""


def make_file(path: Path, rows: int):
    """A recording shaped like a real one: 100 Hz IMU, magnetometer on every other row, one extra column."""
    rng = np.random.default_rng(0)
    t = np.arange(rows) * 0.01
    data = np.column_stack([t, rng.normal(0, 0.1, (rows, 2)), rng.normal(-9.81, 0.1, rows),
                            rng.normal(0, 0.01, (rows, 3)),
                            rng.normal(20, 5, (rows, 3)), rng.uniform(0, 360, rows)])
    with open(path, "w") as f:
        f.write("# source: bench/recording.py\nt,ax,ay,az,gx,gy,gz,mx,my,mz,heading_true\n")
        for start in range(0, rows, 100_000):
            block = data[start:start + 100_000]
            lines = []
            for i, row in enumerate(block):
                cells = [f"{row[0]:.4f}"] + [f"{v:.6g}" for v in row[1:7]]
                cells += [f"{v:.6g}" for v in row[7:10]] if (start + i) % 2 == 0 else ["", "", ""]
                cells.append(f"{row[10]:.3f}")
                lines.append(",".join(cells))
            f.write("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.csv"
        make_file(path, args.rows)
        print(f"file: {args.rows} rows, {path.stat().st_size / 1e6:.0f} MB")
        runs = [json.loads(subprocess.check_output([sys.executable, "-c", CHILD, str(path)]))
                for _ in range(args.repeat)]
    seconds = statistics.median(r["seconds"] for r in runs)
    peak = statistics.median(r["peak_mb"] for r in runs)
    times = ", ".join(f"{r['seconds']:.2f}" for r in runs)
    print(f"read time per run: {times} s (target < 1 s)")
    print(f"peak memory: {peak:.0f} MB, of which interpreter + imports {runs[0]['baseline_mb']:.0f} MB "
          "(target < 500 MB)")
    print(f"recording_read_1M: {seconds:.2f} s")


if __name__ == "__main__":
    main()
