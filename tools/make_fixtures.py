"""Make the replay:// captures in fixtures/ (see fixtures/README.md for what each holds).

    python tools/make_fixtures.py [--out fixtures] [--broad /work/shared/data/broad]

Sources: the simulator (devices.simulated) and the BROAD excerpts re-encoded into each wire format: the C
board_emulator streams a BROAD CSV over a pseudo-terminal (magcal protocol, serial), the Python MotionCal fake prints
it as Raw: lines (serial), and the protocol firmware sends it in HID reports to the fake hidapi device. Each capture
is a short session through the real drivers: open, stream, read the calibration, write one, commit / confirm.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from firmware_protocol.record import CalibrationRecord  # noqa: E402

from devices.capture import CaptureWriter, CapturingI2CBus, capture_board  # noqa: E402
from devices.clock import VirtualClock  # noqa: E402
from devices.drivers.protocol import ProtocolBoard  # noqa: E402
from devices.i2c import open_i2c_board  # noqa: E402
from devices.registry import open_board  # noqa: E402
from devices.simulated.board import ProtocolFirmware, RecordingSource, SimulatedBoard  # noqa: E402
from devices.transports.hid import HidTransport  # noqa: E402
from tests.doubles.emulator import EmulatorProcess, emulator_path  # noqa: E402
from tests.doubles.hid_device import FakeHidDevice  # noqa: E402
from tests.doubles.i2c_chips import fake_board, recording_scene  # noqa: E402
from tests.doubles.motioncal_board import FakeMotionCalBoard  # noqa: E402

# A calibration every session writes: plausible values, symmetric soft iron, no deviation terms (MotionCal-safe).
FIXTURE_RECORD = CalibrationRecord(
    method=4, hard_iron_uT=(4.7, -3.3, 7.6),
    soft_iron=(1.02, 0.01, 0.005, 0.01, 0.985, -0.004, 0.005, -0.004, 1.01),
    field_uT=48.0, dip_deg=62.0, quality_deg=1.5, timestamp=1_700_000_000)


def read_csv_head(path: Path, seconds: float) -> dict:
    """The first `seconds` of a magcal recording as columns (numpy only: tools may not need magcal)."""
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    names = lines[0].split(",")
    rows = []
    for line in lines[1:]:
        cells = line.split(",")
        rows.append([float(c) if c else np.nan for c in cells])
        if rows[-1][0] - rows[0][0] > seconds:
            break
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(names)}


def write_csv(columns: dict, path: Path) -> None:
    names = ["t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"]
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        for i in range(columns["t"].size):
            f.write(",".join("" if np.isnan(columns[n][i]) else f"{columns[n][i]:.6g}" for n in names) + "\n")


def protocol_session(board, seconds: float, write=True):
    """Stream `seconds`, read the active record, stage / commit FIXTURE_RECORD; returns the stored record."""
    board.start_stream()
    got = 0.0
    first = None
    while True:
        batch = board.read_samples(timeout=0.5)
        if batch:
            first = batch[0].t if first is None else first
            got = batch[-1].t - first
        if got >= seconds:
            break
    board.stop_stream()
    board.get_calibration("active")
    if write:
        board.set_calibration(FIXTURE_RECORD)
        board.get_calibration("staged")
        board.commit()
        return board.get_calibration("stored")
    return None


def sim_serial(out: Path):
    board = SimulatedBoard(place="A", seed=1, rate=100, script="still:1,turn:90:45", identify=False)
    capture_board(board, out / "serial" / "sim_A_protocol.jsonl",
                  {"made_by": "tools/make_fixtures.py sim_serial", "board": "magcal-protocol",
                   "source": "sim://?place=A&seed=1&script=still:1,turn:90:45 (virtual time)"})
    board.identify()
    protocol_session(board, 3.0)
    board.close()


def sim_hid(out: Path, broad: Path):
    columns = read_csv_head(broad / "broad_36_attached_magnet.csv", 1.5)
    clock = VirtualClock()
    firmware = ProtocolFirmware(RecordingSource(columns), clock)
    device = FakeHidDevice(firmware)
    device.open(device.vendor_id, device.product_id)
    board = ProtocolBoard(HidTransport(device, name="hid://1209:4d43"), identify=False)
    writer = CaptureWriter(out / "hid" / "broad36_protocol.jsonl",
                           {"transport": "hid", "board": "magcal-protocol", "protocol": "magcal",
                            "made_by": "tools/make_fixtures.py sim_hid",
                            "source": "BROAD trial 36 excerpt, first 1.5 s, protocol firmware in HID reports"},
                           clock=clock.monotonic)
    board.transport.tap = writer.tap
    board.identify()
    protocol_session(board, 1.2)
    board.close()
    writer.close()


def emulator_serial(out: Path, broad: Path, tmp: Path):
    if emulator_path() is None:
        print("skipping the C emulator fixture: no C compiler here")
        return
    columns = read_csv_head(broad / "broad_01_slow_rotation.csv", 2.0)
    csv = tmp / "broad01_head.csv"
    write_csv(columns, csv)
    with EmulatorProcess(recording=csv, flash=tmp / "flash.bin") as emu:
        board = open_board(emu.port, capture=out / "serial" / "emulator_broad01.jsonl")
        protocol_session(board, 1.5)
        board.close()
    _retitle(out / "serial" / "emulator_broad01.jsonl", {
        "made_by": "tools/make_fixtures.py emulator_serial",
        "source": "BROAD trial 01 excerpt, first 2 s, streamed by the C board_emulator over a pty"})


def motioncal_serial(out: Path, broad: Path):
    columns = read_csv_head(broad / "broad_04_slow_rotation_breaks.csv", 8.0)
    fake = FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0).start()
    try:
        board = open_board(fake.port, capture=out / "serial" / "motioncal_broad04.jsonl")
        board.read_samples()
        board.get_calibration()
        board.set_calibration(FIXTURE_RECORD)
        board.commit()
        time.sleep(0.3)
        board.read_samples()
        board.close()
    finally:
        fake.stop()
    _retitle(out / "serial" / "motioncal_broad04.jsonl", {
        "made_by": "tools/make_fixtures.py motioncal_serial",
        "source": "BROAD trial 04 excerpt printed as Raw: lines by tests.doubles.motioncal_board (adafruit profile)"})


def i2c_capture(out: Path, broad: Path):
    """An MPU-9250 (+AK8963) read over I2C, its chips fed from BROAD-01: register-level fakes of devices.i2c."""
    columns = read_csv_head(broad / "broad_01_slow_rotation.csv", 1.5)
    rig = fake_board("mpu9250", recording_scene(columns), eeprom=False)
    writer = CaptureWriter(out / "i2c" / "mpu9250_broad01.jsonl",
                           {"transport": "i2c", "board": "i2c", "options": {"chip": "mpu9250", "eeprom": False},
                            "clock": "virtual", "clock_start": rig.clock.monotonic(),
                            "made_by": "tools/make_fixtures.py i2c_capture",
                            "source": "BROAD trial 01 excerpt, first 1.5 s, tests.doubles.i2c_chips MPU-9250 + AK8963"},
                           clock=rig.clock.monotonic)
    board = open_i2c_board(CapturingI2CBus(rig.bus, writer), chip="mpu9250", eeprom=False, clock=rig.clock)
    board.start_stream()
    samples = []
    while len(samples) < 50:
        samples += board.read_samples(timeout=0.5)
    board.stop_stream()
    board.close()
    writer.close()


def _retitle(path: Path, extra: dict) -> None:
    """Add provenance to a capture's header line."""
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    header.update(extra)
    header["name"] = "pty"  # the pty path of the session means nothing later
    lines[0] = json.dumps(header)
    path.write_text("\n".join(lines) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "fixtures"))
    parser.add_argument("--broad", default=str(REPO.parent / "shared" / "data" / "broad"))
    args = parser.parse_args(argv)
    out, broad = Path(args.out), Path(args.broad)
    with tempfile.TemporaryDirectory() as tmp:
        sim_serial(out)
        sim_hid(out, broad)
        emulator_serial(out, broad, Path(tmp))
        motioncal_serial(out, broad)
        i2c_capture(out, broad)
    total = sum(p.stat().st_size for p in out.rglob("*.jsonl"))
    print(f"fixtures: {total / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
