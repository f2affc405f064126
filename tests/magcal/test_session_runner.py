"""The whole guided session against sim:// boards: the virtual hand follows the prompts, in virtual time."""

import numpy as np
import pytest

from devices import open_board
from devices.errors import DeviceDisconnected
from firmware_protocol import messages as m
from firmware_protocol.record import CalibrationRecord
from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.ekf import track_attitude
from magcal.fit.common import heading_tilt
from magcal.recording import read_recording
from magcal.session import GuidedSession, Progress, Prompt, SessionOptions, virtual_hand_for
from magcal.writeback import read_calibration


def session(board, tmp_path, turns=None, listener=None, **options):
    options.setdefault("yes", True)
    options.setdefault("plot", False)
    return GuidedSession(board, SessionOptions(out_dir=tmp_path, **options), listener=listener,
                         hand=virtual_hand_for(board, turns))


def set_calibration_requests(board):
    return [t for t, _ in board.firmware.requests if t == m.SetCal.TYPE]


def stream_a_turn(board):
    """After the session: the board turns once more and streams; the samples and the true motion at each."""
    first_row = board.simulator.sensors.rows_done  # the stream's t = 0 is this simulator row
    board.start_stream()
    board.hand.prompt("turn", degrees=360, rate_dps=20)
    samples = []
    while len(samples) < 100 or board.hand.busy:
        samples += board.read_samples(0.5)
    board.stop_stream()
    t = np.array([s.t for s in samples])
    truth = board.simulator.script.sample(t + first_row / board.simulator.sensors.rate_hz)
    return samples, truth


@pytest.mark.slow
@pytest.mark.parametrize("place, seed", [("A", 0), ("B", 1)])
def test_the_calibration_written_to_the_board_corrects_its_heading_afterwards(tmp_path, place, seed):
    board = open_board(f"sim://?place={place}&seed={seed}")
    result = session(board, tmp_path).run()
    assert result.exit_code == 0, result.message
    assert result.written and result.write["committed"] and result.write["verified"]
    held = read_calibration(board)
    assert held.method == result.fit.method
    assert np.allclose(held.hard_iron, result.fit.calibration.hard_iron, atol=1e-4)
    assert board.firmware.stored_record() is not None  # committed to the (simulated) flash

    samples, truth = stream_a_turn(board)
    t = np.array([s.t for s in samples])
    accel, gyro = np.array([s.accel for s in samples]), np.array([s.gyro for s in samples])
    mag = np.array([s.mag for s in samples], dtype=float)
    track = track_attitude(t, accel, gyro, gyro_bias=np.zeros(3))  # the heading needs only its roll and pitch
    heading = held.heading(mag, track.roll, track.pitch) if held.heading_mode == "tilt" else held.heading(mag)
    true_heading = np.degrees(truth.yaw) % 360.0
    rms = lambda h: float(np.sqrt(np.mean(wrap_180(h - true_heading) ** 2)))  # noqa: E731
    oracle = rms(heading_tilt(board.true_calibration.apply(mag), truth.roll, truth.pitch))
    raw = rms(heading_tilt(mag, truth.roll, truth.pitch))
    assert rms(heading) <= 1.3 * oracle + 0.5   # the fits' accuracy target (magcal.evaluate.check_targets)
    assert rms(heading) < 0.8 * raw
    board.close()


@pytest.mark.slow
def test_every_file_is_kept_and_the_recording_holds_every_step(tmp_path):
    board = open_board("sim://?seed=4")
    result = session(board, tmp_path).run()
    assert result.exit_code == 0
    rec = read_recording(result.recording_path)
    steps = set(np.unique(rec.extra["step"]).astype(int))
    assert steps == {2, 3, 4, 8}
    assert np.all(np.diff(rec.t) > 0) and rec.metadata["sim_place"] == "A"
    saved = Calibration.load(result.calibration_path)
    assert saved.method == result.fit.method and saved.device["uid"] == board.info.uid
    backup = Calibration.load(result.write["backup"])
    assert backup.method == "identity"  # what the board held before
    verify = result.verify
    assert verify["calibration"] == "board" and verify["readings"] > 300
    assert abs(verify["turned_deg"] - 90.0) < 10.0            # the virtual hand turned a quarter for the check
    assert verify["heading_vs_gyro_rms_deg"] < 5.0            # and the corrected heading followed the gyro
    assert abs(wrap_180(verify["heading_end_deg"] - verify["heading_start_deg"] - verify["turned_deg"])) < 10.0
    board.close()


@pytest.mark.parametrize("bad, word", [
    ({"rate_dps": 150.0}, "too fast"),
    ({"roll": 25.0}, "too tilted"),
    ({"degrees": 200.0}, "incomplete"),
])
@pytest.mark.slow
def test_a_bad_turn_gets_guidance_and_a_retry_then_succeeds(tmp_path, bad, word):
    board = open_board("sim://?seed=2")
    prompts = []
    result = session(board, tmp_path, turns=[bad, {}],
                     listener=lambda e: prompts.append(e) if isinstance(e, Prompt) else None).run()
    assert result.exit_code == 0, result.message
    assert [r["attempt"] for r in result.retries] == [1] and word in result.retries[0]["reason"]
    assert result.fit.attempt == 2 and [p.attempt for p in prompts if p.action == "turn"] == [1, 2]
    assert len(set_calibration_requests(board)) == 1
    board.close()


def test_three_bad_turns_refuse_the_calibration_and_write_nothing(tmp_path):
    board = open_board("sim://?seed=2")
    result = session(board, tmp_path, turns=[{"rate_dps": 150.0}] * 3).run()
    assert result.exit_code == 1 and result.fit is None and not result.written
    assert "too fast" in result.message and len(result.retries) == 3
    assert not set_calibration_requests(board) and board.firmware.stored_record() is None
    assert read_recording(result.recording_path).t.size > 1000  # the recording is kept
    board.close()


class PulledCable:
    """A board whose cable is pulled after `reads` reads of samples."""

    def __init__(self, board, reads):
        self.board, self.reads_left = board, reads

    def __getattr__(self, name):
        return getattr(self.board, name)

    def read_samples(self, timeout=0.5):
        self.reads_left -= 1
        if self.reads_left < 0:
            raise DeviceDisconnected(f"{self.board.info.name} closed the port")
        return self.board.read_samples(timeout)


def test_a_cable_pulled_mid_turn_gives_one_sentence_exit_3_and_keeps_the_recording(tmp_path):
    sim = open_board("sim://?seed=5")
    board = PulledCable(sim, reads=90)  # 0.1 s of board time per read: 9 s in, well inside the turn
    result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False),
                           hand=virtual_hand_for(sim)).run()
    assert result.exit_code == 3
    assert "went away in the middle of the session" in result.message
    assert str(result.recording_path) in result.message and result.message.count(". ") == 0
    assert "hold_still" in result.steps and "turn" not in result.steps
    rec = read_recording(result.recording_path)
    assert 850 <= len(rec) <= 910 and set(np.unique(rec.extra["step"]).astype(int)) == {2, 3}
    assert not set_calibration_requests(sim) and sim.firmware.stored_record() is None
    sim.close()


class SilentBoard(PulledCable):
    def read_samples(self, timeout=0.5):
        self.reads_left -= 1
        return [] if self.reads_left < 0 else self.board.read_samples(timeout)


def test_a_board_that_stops_streaming_is_a_device_error(tmp_path):
    sim = open_board("sim://?seed=5")
    result = GuidedSession(SilentBoard(sim, reads=20), SessionOptions(out_dir=tmp_path, yes=True, no_data_s=0.3,
                                                                       poll_s=0.05)).run()
    assert result.exit_code == 3 and "stopped sending samples" in result.message
    assert read_recording(result.recording_path).t.size == 100  # 20 reads of 0.05 s at 100 Hz, all kept
    sim.close()


def test_ctrl_c_during_the_turn_keeps_the_recording_and_writes_nothing(tmp_path):
    board = open_board("sim://?seed=6")

    def press_ctrl_c(event):
        if isinstance(event, Progress) and event.step == "turn" and event.yaw_deg > 90:
            raise KeyboardInterrupt

    result = session(board, tmp_path, listener=press_ctrl_c).run()
    assert result.exit_code == 130 and result.interrupted
    assert read_recording(result.recording_path).t.size > 300
    assert not set_calibration_requests(board)
    board.close()


class CtrlCInCommit(PulledCable):
    def commit(self):
        raise KeyboardInterrupt


@pytest.mark.slow
def test_ctrl_c_during_the_write_reverts_so_nothing_half_written_stays(tmp_path):
    sim = open_board("sim://?seed=6")
    before = sim.firmware.active
    result = GuidedSession(CtrlCInCommit(sim, reads=10**6), SessionOptions(out_dir=tmp_path, yes=True, plot=False),
                           hand=virtual_hand_for(sim)).run()
    assert result.exit_code == 130
    assert len(set_calibration_requests(sim)) == 1       # it was staged ...
    assert sim.firmware.staged is None                     # ... and reverted
    assert sim.firmware.active == before and sim.firmware.stored_record() is None
    assert result.calibration_path.exists()                # the fit is kept on the host
    sim.close()


@pytest.mark.slow
def test_dry_run_writes_nothing_to_the_board(tmp_path):
    board = open_board("sim://?seed=7")
    result = session(board, tmp_path, dry_run=True).run()
    assert result.exit_code == 0 and not result.written and result.write == {"written": False, "why": "dry run"}
    assert not set_calibration_requests(board) and board.firmware.active == CalibrationRecord.identity()
    assert result.verify["calibration"] == "host (not written)" and result.calibration_path.exists()
    assert "not written to the board (dry run)" in result.message
    board.close()


@pytest.mark.slow
def test_no_commit_stages_without_storing(tmp_path):
    board = open_board("sim://?seed=7")
    result = session(board, tmp_path, commit=False).run()
    assert result.exit_code == 0 and result.written and not result.write["committed"]
    assert board.firmware.staged is not None and board.firmware.stored_record() is None
    board.close()


@pytest.mark.slow
def test_declining_the_confirmation_writes_nothing(tmp_path):
    board = open_board("sim://?seed=8")
    asked = []
    result = GuidedSession(board, SessionOptions(out_dir=tmp_path, plot=False), hand=virtual_hand_for(board),
                           confirm=lambda fit: asked.append(fit.method) or False).run()
    assert result.exit_code == 0 and asked == [result.fit.method] and not result.written
    assert not set_calibration_requests(board)
    board.close()
