"""Benchmark: how long `magcal --help` takes, beside a bare click program. Target: under 0.15 s wall.

Run by hand: `python bench/cli_startup.py [--runs 7]`. Each run is a fresh interpreter, so the figure is what a
user waits for: interpreter start, imports, the listing. The bare click program (one group, one command) is the
floor any click CLI pays; `import magcal.cli` is timed too, to tell the import from the interpreter's own start.
"""

import argparse
import shutil
import statistics
import subprocess
import sys
import time

TARGET_S = 0.15
BARE_CLICK = """
import click

@click.group()
def cli():
    "A bare click program."

@cli.command()
def hello():
    "Say hello."

cli(["--help"])
"""


def median_wall(argv: list[str], runs: int) -> float:
    """Median wall time of `argv` over `runs` fresh runs, after one untimed run that warms the file cache."""
    subprocess.run(argv, capture_output=True, check=True)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(argv, capture_output=True, check=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="fresh runs per program (the median is shown)")
    args = parser.parse_args()
    script = shutil.which("magcal")
    magcal_help = [script, "--help"] if script else [sys.executable, "-m", "magcal", "--help"]
    rows = [
        ("bare click program --help", [sys.executable, "-c", BARE_CLICK]),
        ("python -c 'import magcal.cli'", [sys.executable, "-c", "import magcal.cli"]),
        ("magcal --help", magcal_help),
        ("magcal devices --help", [*magcal_help[:-1], "devices", "--help"]),
    ]
    print(f"median wall time of {args.runs} fresh runs each (target for magcal --help: < {TARGET_S} s)")
    results = {}
    for label, argv in rows:
        results[label] = median_wall(argv, args.runs)
        print(f"  {label:<32} {results[label]:6.3f} s")
    bare, ours = results["bare click program --help"], results["magcal --help"]
    verdict = "meets" if ours < TARGET_S else "MISSES"
    print(f"magcal --help {ours:.3f} s vs bare click {bare:.3f} s ({ours / bare:.1f}x); {verdict} the target")


if __name__ == "__main__":
    main()
