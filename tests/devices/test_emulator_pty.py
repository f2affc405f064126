"""The serial stack against the C reference board_emulator on a real pseudo-terminal, and protocol detection."""

import numpy as np
import pytest

from devices.errors import DeviceDisconnected
from devices.registry import open_board
from devices.simulated.board import RecordingSource
from firmware_protocol.record import CalibrationRecord
from tests.doubles.emulator import EmulatorProcess
from tests.doubles.motioncal_board import FakeMotionCalBoard


def write_csv(path, rows=200, rate=100.0):
    t = np.arange(rows) / rate
    with open(path, "w") as f:
        f.write("t,ax,ay,az,gx,gy,gz,mx,my,mz\n")
        for i, ti in enumerate(t):
            mag = f"{10 + i * 0.15:.2f},-5,30" if i % 4 == 0 else ",,"
            f.write(f"{ti:.4f},0.1,-0.2,-9.81,0.01,0,{i * 0.001:.3f},{mag}\n")


def test_stream_and_store_over_a_pty(emulator, tmp_path):
    csv = tmp_path / "rec.csv"
    write_csv(csv)
    flash = tmp_path / "flash.bin"
    record = CalibrationRecord.unpack(CalibrationRecord(method=5, hard_iron_uT=(-1.0, 2.0, 0.5), field_uT=49.0).pack())
    with EmulatorProcess(emulator, recording=csv, flash=flash, fast=True) as emu:
        board = open_board(emu.port)  # protocol detected
        assert board.info.kind == "magcal-protocol" and board.info.rates_hz["mag"] == 25.0
        board.start_stream()
        samples = []
        while len(samples) < 400:  # the emulator loops its recording
            samples += board.read_samples(timeout=2.0)
        board.stop_stream()
        assert board.dropped_samples == 0
        gz = np.array([s.gyro[2] for s in samples[:200]])
        assert np.abs(gz - np.arange(200) * 0.001).max() < 0.0011  # 2000 deg/s in 16 bits: 1.07e-3 rad/s/count
        mags = [s.mag for s in samples[:200]]
        assert [m is not None for m in mags] == [i % 4 == 0 for i in range(200)]
        assert abs(mags[8][0] - 11.2) <= 0.075
        t = np.array([s.t for s in samples])
        assert np.allclose(np.diff(t), 0.01, atol=1e-5)  # time runs on across the recording's loop
        board.set_calibration(record)
        board.commit()
        board.close()
    with EmulatorProcess(emulator, recording=csv, flash=flash) as emu:  # power cycle: the flash file stays
        board = open_board(f"serial://{emu.port}?protocol=magcal")
        assert board.get_calibration("active") == record
        board.close()


def test_a_board_that_goes_away_is_reported(emulator, tmp_path):
    with EmulatorProcess(emulator, fast=True) as emu:
        board = open_board(emu.port)
        board.start_stream()
        assert board.read_samples(timeout=2.0)
        emu.stop()
        with pytest.raises(DeviceDisconnected):
            for _ in range(200):
                board.read_samples(timeout=0.1)
        board.close()


def test_detection_finds_a_motioncal_sketch():
    t = np.arange(50) / 50.0
    columns = {"t": t, **{c: np.zeros(50) for c in ("ax", "ay", "gx", "gy", "gz", "mx", "my")},
               "az": np.full(50, -9.8), "mz": np.full(50, 40.0)}
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0) as fake:
        board = open_board(fake.port)
        assert board.info.kind == "motioncal"
        sample = board.read_samples(timeout=2.0)[0]
        assert np.allclose(sample.accel, (0, 0, -9.8), atol=2e-3) and np.allclose(sample.mag, (0, 0, 40.0))
        board.close()
