"""Benchmark: `magcal fit` on a 2 GB recording CSV. Target: refused (or fitted) with under 500 MB peak memory.

Run by hand: `python bench/memory.py [--gb 2] [--keep-dir /tmp]`. The file is made in /tmp (real recording rows,
one block of 100,000 rows written again and again, the times of each copy shifted so they keep increasing), `magcal
fit` runs on it in a subprocess, and its peak resident memory (ru_maxrss of the child) and wall time are printed;
the file is deleted afterwards, also after a failure or Ctrl-C.
"""

import argparse
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BLOCK_ROWS = 100_000


def make_file(path: Path, size_bytes: int) -> int:
    """A recording of at least `size_bytes`: returns the rows written."""
    rng = np.random.default_rng(0)
    n = BLOCK_ROWS
    cells = np.column_stack([rng.normal(0, 0.1, (n, 2)), rng.normal(-9.81, 0.1, n), rng.normal(0, 0.01, (n, 3)),
                             rng.normal(20, 5, (n, 3))])
    tail = [",".join(f"{v:.6g}" for v in row) for row in cells]
    rows = 0
    with open(path, "w") as f:
        f.write("# source: bench/memory.py\nt,ax,ay,az,gx,gy,gz,mx,my,mz\n")
        while f.tell() < size_bytes:
            t0 = rows * 0.01
            f.write("\n".join(f"{t0 + i * 0.01:.2f},{cells_text}" for i, cells_text in enumerate(tail)) + "\n")
            rows += n
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gb", type=float, default=2.0)
    parser.add_argument("--keep-dir", default=tempfile.gettempdir(), help="Folder for the file (default /tmp).")
    args = parser.parse_args()
    fd, name = tempfile.mkstemp(suffix=".csv", dir=args.keep_dir)
    os.close(fd)
    path = Path(name)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so `finally` deletes the file on kill too
    try:
        start = time.perf_counter()
        rows = make_file(path, int(args.gb * 1e9))
        print(f"file: {path.stat().st_size / 1e9:.2f} GB, {rows:,} rows, made in {time.perf_counter() - start:.0f} s")
        start = time.perf_counter()
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
        run = subprocess.run([sys.executable, "-m", "magcal", "fit", str(path)], capture_output=True, text=True,
                             env=env)
        seconds = time.perf_counter() - start
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"magcal fit: exit {run.returncode} in {seconds:.1f} s; {(run.stderr or run.stdout).strip()[:300]}")
        print(f"peak memory of magcal fit: {peak_mb:.0f} MB (target < 500 MB)")
    finally:
        path.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
