"""The magcal-protocol driver against the in-process protocol firmware (sim://) and against misbehaving boards."""

import math

import numpy as np
import pytest

from firmware_protocol.record import CalibrationRecord

from devices.errors import BoardRejected, DeviceError
from devices.simulated.board import ACCEL_SCALE, GYRO_SCALE, MAG_SCALE, SimulatedBoard, parse_script
from devices.simulated.hand import Still
from devices.simulated.simulate import BoardSimulator

RECORD = CalibrationRecord.unpack(CalibrationRecord(  # through binary32 once, as every board stores it
    method=4, hard_iron_uT=(4.7, -3.3, 7.6), soft_iron=(1.02, 0.01, 0.005, 0.01, 0.985, -0.004, 0.005, -0.004, 1.01),
    field_uT=48.0, dip_deg=62.0, quality_deg=1.5, timestamp=1_700_000_000).pack())


def read_n(board, n):
    out = []
    while len(out) < n:
        out += board.read_samples(timeout=1.0)
    return out[:n]


def test_identity_becomes_board_info():
    board = SimulatedBoard(place="B", seed=3, rate=200, mag_rate=50)
    info = board.info
    assert (info.kind, info.name, info.protocol_version, info.firmware) == ("simulated", "magcal sim", 1, "1.0.0")
    assert info.rates_hz == {"accel": 200.0, "gyro": 200.0, "mag": 50.0}
    assert info.can_store and "factory_reset" in info.capabilities and "rate_control" not in info.capabilities


def test_samples_are_the_simulator_rows_in_si_units():
    """The stream reproduces the simulator's rows to within half a count of each scale."""
    board = SimulatedBoard(place="A", seed=7, rate=100, mag_rate=25, script="still:0.5,turn:180:60")
    board.start_stream()
    samples = read_n(board, 400)
    truth = BoardSimulator("A", seed=7, rate_hz=100, mag_rate_hz=25)
    truth.script.extend(parse_script("still:0.5,turn:180:60"))
    truth.script.append(Still(10))  # the board's hand holds still after its script
    rows = truth.read(400)
    accel = np.array([s.accel for s in samples])
    gyro = np.array([s.gyro for s in samples])
    assert np.abs(accel - np.column_stack([rows["ax"], rows["ay"], rows["az"]])).max() <= ACCEL_SCALE / 2 + 1e-9
    assert np.abs(gyro - np.column_stack([rows["gx"], rows["gy"], rows["gz"]])).max() <= GYRO_SCALE / 2 + 1e-9
    has_mag = [s.mag is not None for s in samples]
    assert has_mag == list(~np.isnan(rows["mx"]))
    assert sum(has_mag) == 100  # 25 Hz of 100 Hz
    mags = np.array([s.mag for s in samples if s.mag is not None])
    true_mag = np.column_stack([rows[c] for c in ("mx", "my", "mz")])[np.array(has_mag)]
    assert np.abs(mags - true_mag).max() <= MAG_SCALE / 2 + 1e-6
    t = np.array([s.t for s in samples])
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.01)
    assert board.dropped_samples == 0


def test_device_clock_wrap_is_unwrapped():
    board = SimulatedBoard(seed=1, rate=100, t0_us=2**32 - 1_500_000)  # wraps 1.5 s into the stream
    board.start_stream()
    t = np.array([s.t for s in read_n(board, 400)])
    assert np.allclose(np.diff(t), 0.01, atol=2e-6) and math.isclose(t[-1], 3.99, abs_tol=1e-5)


def test_lost_sample_frames_are_counted():
    board = SimulatedBoard(seed=1, rate=100, drop_every=10)
    board.start_stream()
    samples = read_n(board, 180)
    assert board.dropped_samples == 20  # 180 delivered of 200 sent: every 10th frame lost
    assert board.link_stats()["seq_gaps"] == 20
    gaps = np.diff([s.t for s in samples])
    assert np.isclose(gaps.max(), 0.02)  # the times keep the hole


def test_stage_commit_survives_a_power_cycle_and_revert_drops_staging():
    flash = None
    board = SimulatedBoard(seed=2)
    flash = board.firmware.flash
    assert board.get_calibration("stored") is None and board.get_calibration("staged") is None
    assert board.get_calibration("active") == CalibrationRecord.identity()
    board.set_calibration(RECORD)
    assert board.get_calibration("staged") == RECORD
    assert board.get_calibration("active") == CalibrationRecord.identity()  # staging changes nothing in force
    board.commit()
    assert board.get_calibration("active") == RECORD and board.get_calibration("stored") == RECORD
    board.close()

    again = SimulatedBoard(seed=2, flash=flash)  # same flash, new boot
    assert again.get_calibration("active") == RECORD
    other = CalibrationRecord(method=1, hard_iron_uT=(1.0, 2.0, 3.0))
    again.set_calibration(other)
    again.revert()
    assert again.get_calibration("staged") is None and again.get_calibration("active") == RECORD
    again.factory_reset()
    assert again.get_calibration("stored") is None and again.get_calibration("active") == CalibrationRecord.identity()


def test_naks_become_board_rejected_with_the_error_name():
    board = SimulatedBoard(seed=2)
    with pytest.raises(BoardRejected, match=r"refused COMMIT \(NOTHING_STAGED\)") as info:
        board.commit()
    assert info.value.code == "NOTHING_STAGED"
    bad = CalibrationRecord(method=4, soft_iron=(9.0, 0, 0, 0, 1, 0, 0, 0, 1))
    with pytest.raises(BoardRejected) as info:
        board.set_calibration(bad)
    assert info.value.code == "OUT_OF_RANGE"


def test_hand_prompt_turns_the_board():
    """A prompted turn shows up in the gyro: its z rate integrates to the turn angle."""
    board = SimulatedBoard(seed=4, rate=100)
    board.hand.prompt("hold_still")
    board.start_stream()
    read_n(board, 50)
    board.hand.prompt("turn", degrees=360, rate_dps=45)
    assert board.hand.busy
    samples = []
    while board.hand.busy or len(samples) < 200:
        samples += board.read_samples()
    samples += read_n(board, 100)
    gz = np.array([s.gyro[2] for s in samples])
    # integrated yaw rate (gyro bias included: 0.2 deg/s spread, over ~10 s)
    turned = np.degrees(gz.sum() * 0.01)
    assert 350 < turned < 370
    with pytest.raises(DeviceError, match="knows the prompts"):
        board.hand.prompt("dance")
