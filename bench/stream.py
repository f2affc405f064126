"""Stream from the C board emulator over a pseudo-terminal at 1 kHz: dropped samples and host CPU use.

    python bench/stream.py [--seconds 60] [--rate 1000]

The emulator plays a simulated recording at `--rate` in real time; this process opens the pty through
devices.registry (serial transport + protocol driver) and reads samples the way `magcal record` does. Reported:
samples received against the emulator's clock, samples dropped (counter gaps), and this process's CPU time over
wall time. Last line: `stream_cpu: <pct> %`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.doubles.emulator import EmulatorProcess, emulator_path  # noqa: E402
from devices.registry import open_board  # noqa: E402
from devices.simulated import simulate  # noqa: E402


def write_recording(path: Path, rate_hz: float, seconds: float) -> None:
    sim = simulate("A", seed=5, rate_hz=rate_hz, mag_rate_hz=100.0, still_s=1.0, turn_s=max(2.0, seconds - 2.0))
    names = ["t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"]
    cols = sim.columns
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        for i in range(cols["t"].size):
            cells = [cols[n][i] for n in names]
            f.write(",".join("" if c != c else f"{c:.6g}" for c in cells) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--poll", type=float, default=0.05, help="read timeout per call, s (as magcal record)")
    args = parser.parse_args(argv)
    if emulator_path() is None:
        sys.exit("bench/stream.py needs the C board emulator (make and a C compiler)")
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "rec.csv"
        write_recording(csv, args.rate, min(args.seconds, 20.0))  # the emulator loops the recording
        with EmulatorProcess(recording=csv) as emu:
            board = open_board(emu.port)
            board.start_stream()
            received = 0
            first_t = last_t = None
            cpu0, wall0 = os.times(), time.monotonic()
            while time.monotonic() - wall0 < args.seconds:
                batch = board.read_samples(timeout=args.poll)
                if batch:
                    received += len(batch)
                    first_t = batch[0].t if first_t is None else first_t
                    last_t = batch[-1].t
                time.sleep(args.poll)  # like a consumer that writes a file and updates a display between reads
            cpu1, wall1 = os.times(), time.monotonic()
            dropped = board.dropped_samples
            stats = board.link_stats()
            board.close()
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    wall = wall1 - wall0
    span = (last_t - first_t) if received else 0.0
    print(f"streamed {received} samples in {wall:.1f} s wall ({span:.2f} s of device time, "
          f"{received / wall:.0f} samples/s)")
    print(f"dropped samples: {dropped}; link: {stats}")
    print(f"host process CPU: {cpu:.2f} s over {wall:.1f} s")
    print(f"stream_cpu: {100 * cpu / wall:.1f} %")
    if dropped:
        sys.exit(1)


if __name__ == "__main__":
    main()
