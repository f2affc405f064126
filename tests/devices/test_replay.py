"""replay:// captures: the committed fixtures replay through the real drivers and give back what was recorded."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from devices.capture import capture_board
from devices.errors import DeviceError
from devices.registry import open_board
from devices.replay import EndOfCapture
from devices.simulated.board import SimulatedBoard
from magcal.recording import read_recording

REPO = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("make_fixtures", REPO / "tools" / "make_fixtures.py")
make_fixtures = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_fixtures)


def stream_all(board):
    board.start_stream()
    samples = []
    try:
        while True:
            samples += board.read_samples(timeout=0.5)
    except EndOfCapture:
        return samples


@pytest.mark.parametrize("fixture, seconds", [("serial/sim_A_protocol.jsonl", 3.0),
                                              ("serial/emulator_broad01.jsonl", 1.5),
                                              ("hid/broad36_protocol.jsonl", 1.2)])
def test_fixture_sessions_replay_exactly(fixture, seconds):
    """The same calls as when the capture was made give the same writes; the stored record reads back."""
    board = open_board(f"replay://fixtures/{fixture}")
    stored = make_fixtures.protocol_session(board, seconds)
    assert board.dropped_samples == 0
    assert stored.pack() == make_fixtures.FIXTURE_RECORD.pack()


def test_simulated_capture_replays_the_same_samples():
    live = SimulatedBoard(place="A", seed=1, rate=100, script="still:1,turn:90:45")
    live.start_stream()
    want = []
    while len(want) < 250:
        want += live.read_samples()
    replayed = open_board("replay://fixtures/serial/sim_A_protocol.jsonl")
    replayed.start_stream()
    got = []
    while len(got) < 250:
        got += replayed.read_samples()
    for a, b in zip(want[:250], got[:250]):
        assert a == b


def _broad_rows(broad_file, name, rows):
    return read_recording(broad_file(name)).select(slice(0, rows))


def test_emulator_capture_holds_the_broad_rows(broad_file):
    rec = _broad_rows(broad_file, "broad_01_slow_rotation.csv", 100)
    samples = stream_all(open_board("replay://fixtures/serial/emulator_broad01.jsonl"))[:100]
    accel = np.array([s.accel for s in samples])
    gyro = np.array([s.gyro for s in samples])
    assert np.abs(accel - rec.accel).max() <= 9.80665 / 8192 / 2 + 1e-6
    assert np.abs(gyro - rec.gyro).max() <= np.radians(2000 / 32768) / 2 + 1e-6
    mag = np.array([s.mag for s in samples if s.mag is not None])
    assert np.abs(mag - rec.mag[: len(mag)]).max() <= 0.075 + 1e-5


def test_hid_capture_holds_the_broad_rows(broad_file):
    rec = _broad_rows(broad_file, "broad_36_attached_magnet.csv", 100)
    samples = stream_all(open_board("replay://fixtures/hid/broad36_protocol.jsonl"))[:100]
    assert np.abs(np.array([s.mag for s in samples]) - rec.mag).max() <= 0.025 + 1e-5
    assert np.allclose([s.t for s in samples], rec.t - rec.t[0], atol=2e-6)


def test_motioncal_capture_replays_and_confirms():
    board = open_board("replay://fixtures/serial/motioncal_broad04.jsonl")
    assert board.info.kind == "motioncal"
    assert board.read_samples()
    assert board.get_calibration().field_uT == 50.0
    board.set_calibration(make_fixtures.FIXTURE_RECORD)  # must match the recorded packet and its echo
    board.commit()
    board.close()


def test_a_write_that_differs_from_the_capture_is_an_error():
    board = open_board("replay://fixtures/serial/sim_A_protocol.jsonl")
    with pytest.raises(DeviceError, match=r"the host wrote .* but line 4 of the capture has"):
        board.commit()  # the capture's next host write is STREAM_START


def test_broken_captures_name_the_line(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"transport": "serial"}\n')
    with pytest.raises(DeviceError, match="line 1: the first line must be a JSON header"):
        open_board(f"replay://{bad}")
    bad.write_text('{"magcal_capture": 1}\n{"t": 0, "in": "zz"}\n')
    with pytest.raises(DeviceError, match="line 2: not a capture event"):
        open_board(f"replay://{bad}")
    bad.write_text('{"magcal_capture": 2}\n')
    with pytest.raises(DeviceError, match="capture format 2"):
        open_board(f"replay://{bad}")
    with pytest.raises(DeviceError, match="There is no capture file"):
        open_board(f"replay://{tmp_path / 'missing.jsonl'}")


def test_capture_and_real_time_replay_round_trip(tmp_path):
    path = tmp_path / "short.jsonl"
    board = SimulatedBoard(seed=9, rate=50, identify=False)
    capture_board(board, path)
    board.identify()
    board.start_stream()
    want = []
    while len(want) < 10:
        want += board.read_samples()
    board.close()
    header = json.loads(path.read_text().splitlines()[0])
    assert header["magcal_capture"] == 1 and header["protocol"] == "magcal"
    replay = open_board(f"replay://{path}?timing=real")
    got = stream_all(replay)
    assert got[: len(want)] == want
    replay.close()


def test_i2c_register_trace_replays_through_the_i2c_driver(broad_file):
    rec = _broad_rows(broad_file, "broad_01_slow_rotation.csv", 200)  # the board is still for the first 8.8 s
    board = open_board("replay://fixtures/i2c/mpu9250_broad01.jsonl")
    assert board.info.kind == "i2c" and "MPU-9250" in board.info.name
    board.start_stream()
    samples = []
    while len(samples) < 50:
        samples += board.read_samples(timeout=0.5)
    # the fake chips filter and quantise, so compare the means over the still half second (axes and scales)
    t = np.array([s.t for s in samples[:50]])
    rows = rec.t <= t[-1]
    assert np.abs(np.mean([s.accel for s in samples[:50]], axis=0) - rec.accel[rows].mean(axis=0)).max() < 0.05
    mags = [s.mag for s in samples[:50] if s.mag is not None]
    assert np.abs(np.mean(mags, axis=0) - rec.mag[rows].mean(axis=0)).max() < 0.5
    board.stop_stream()
    board.close()
