"""Reading speed of DataFlash logs: magcal's parser against pymavlink's DFReader, and read + convert of a long flight.

Builds a log of at least --mb MB (not kept) from log171.bin (../shared/data/logs, a real ArduCopter 3.3 flight):
the whole log once, then its messages again and again with their TimeMS moved on, so the result is one continuous
flight of about an hour and a half. Without the shared data it synthesises one with the tests' DataFlash writer.
Prints the median of --runs runs of each figure, side by side:

    python bench/logs.py            # about a minute
    python bench/logs.py --mb 200 --runs 5

DFReader is timed on a 5 MB slice of the same bytes (it builds one Python object per message and would take
minutes on the whole log) and its rate extrapolated.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from magcal.logs.dataflash_format import parse_dataflash, read_dataflash_log  # noqa: E402
from magcal.logs.flight_fit import fit_flight  # noqa: E402
from magcal.recording import read_recording, write_recording  # noqa: E402

LOG171 = REPO.parent / "shared" / "data" / "logs" / "log171.bin"
READER_NAMES = ("IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3", "PARM", "ATT", "GPS", "CURR", "BAT", "CTUN", "MSG", "VER")
SLICE_MB = 5


def long_flight(target_bytes: int) -> bytes:
    """log171 repeated into one continuous flight: every message whose first field is its TimeMS/TimeUS gets the
    copy's time offset."""
    data = LOG171.read_bytes()
    log = read_dataflash_log(LOG171)
    body_start = int(log["IMU"].offsets[0])  # the FMT, PARM and MSG records come once
    span_ms = int(log["IMU"]["TimeMS"][-1]) + 1000
    timed = []  # (offsets of messages in the body, numpy type of their time field)
    for name, messages in log.messages.items():
        fmt = messages.format
        if fmt.columns and fmt.columns[0] in ("TimeMS", "TimeUS") and fmt.format[0] in "IQ":
            rows = messages.offsets >= body_start
            timed.append((messages.offsets[rows] - body_start + 3, "<u4" if fmt.format[0] == "I" else "<u8",
                          1 if fmt.columns[0] == "TimeMS" else 1000))
    body = data[body_start:]
    copies = [data]
    size, k = len(data), 1
    while size < target_bytes:
        copy = bytearray(body)
        for offsets, kind, per_ms in timed:
            width = np.dtype(kind).itemsize
            view = np.frombuffer(copy, dtype=np.uint8)
            cells = view[offsets[:, None] + np.arange(width)].copy().view(kind).ravel()
            cells += k * span_ms * per_ms
            view[offsets[:, None] + np.arange(width)] = cells.view(np.uint8).reshape(-1, width)
        copies.append(bytes(copy))
        size += len(body)
        k += 1
    return b"".join(copies)


def synthetic_flight(target_bytes: int) -> bytes:
    from magcal.simulation import simulated_recording
    from tests.doubles.ardupilot_log import compass_params, write_dataflash

    rec = simulated_recording(place="B", seed=1, turn_s=600.0, mag_rate_hz=10)
    n = len(rec)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "flight.bin"
        size = write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, compass_params((100, -50, 20)),
                               attitude=(np.zeros(n), np.zeros(n), np.linspace(0, 359, n)),
                               battery_A=np.full(n, 10.0), throttle=np.full(n, 0.5))
        data = path.read_bytes()
    return data * max(1, -(-target_bytes // size))  # joined boots; the reader takes the longest


def median_time(function, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def dfreader_seconds(data: bytes) -> float:
    from pymavlink import DFReader

    with tempfile.NamedTemporaryFile(suffix=".bin") as handle:
        handle.write(data)
        handle.flush()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            start = time.perf_counter()
            reader = DFReader.DFReader_binary(handle.name)
            while reader.recv_msg() is not None:
                pass
            return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mb", type=float, default=100.0, help="size of the log to build (MB)")
    parser.add_argument("--runs", type=int, default=3, help="runs of each figure (their median is printed)")
    args = parser.parse_args()

    target = int(args.mb * 1e6)
    data = long_flight(target) if LOG171.exists() else synthetic_flight(target)
    mb = len(data) / 1e6
    source = "log171.bin repeated as one flight" if LOG171.exists() else "a synthetic flight (no shared data)"
    print(f"log: {mb:.1f} MB, {source}")

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "long.bin"
        path.write_bytes(data)
        every = median_time(lambda: parse_dataflash(data), args.runs)
        reader = median_time(lambda: parse_dataflash(data, READER_NAMES), args.runs)
        counts = parse_dataflash(data, ()).counts
        csv = Path(folder) / "long.csv"
        rec_holder = {}

        def read_and_convert():
            rec_holder["rec"] = rec = read_recording(path)
            write_recording(csv, rec)

        read_only = median_time(lambda: read_recording(path), args.runs)
        convert = median_time(read_and_convert, args.runs)
        rec = rec_holder["rec"]
        start = time.process_time()  # once: the fit of a long flight is the slow figure, and it is deterministic
        wall = time.perf_counter()
        outcome = fit_flight(rec)
        fit_cpu, fit_wall = time.process_time() - start, time.perf_counter() - wall
        slice_bytes = data[:SLICE_MB * 1_000_000]
        try:
            df = statistics.median(dfreader_seconds(slice_bytes) for _ in range(args.runs))
        except ImportError:
            df = None

    print(f"messages: {sum(counts.values()):,}; recording: {len(rec):,} rows, {int(rec.has_mag.sum()):,} "
          f"magnetometer readings, {rec.t[-1] / 60:.1f} min")
    print(f"median of {args.runs} runs         seconds     MB/s")
    print(f"magcal, every message       {every:8.2f}  {mb / every:7.1f}")
    print(f"magcal, the reader's types  {reader:8.2f}  {mb / reader:7.1f}")
    if df is not None:
        print(f"DFReader, every message     {df * mb / SLICE_MB:8.1f}  {SLICE_MB / df:7.2f}   "
              f"(timed on {SLICE_MB} MB: {df:.2f} s, extrapolated)")
    print(f"read as a recording         {read_only:8.2f}  {mb / read_only:7.1f}")
    print(f"read + convert to CSV       {convert:8.2f}")
    print(f"fit (compass 1, auto)       {fit_wall:8.2f}   ({fit_cpu:.2f} s CPU; {outcome.result.method})")


if __name__ == "__main__":
    main()
