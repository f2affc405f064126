"""The Board base class: what every driver gets from it once (closing, streams, selectors, captures)."""

import json

import pytest

from devices.board import Board, BoardInfo, Capability
from devices.capture import CaptureWriter, capture_board
from devices.clock import SystemClock, VirtualClock
from devices.errors import DeviceDisconnected, DeviceError
from devices.registry import open_board


class CountingBoard(Board):
    """Records which `_`-methods the base class calls."""

    def __init__(self, stop_fails=False):
        self.info = BoardInfo(name="counting board", kind="test")
        self.calls = []
        self.stop_fails = stop_fails

    def identify(self):
        return self.info

    def _start_stream(self, rate_hz):
        self.calls.append(("start", rate_hz))

    def _stop_stream(self):
        self.calls.append("stop")
        if self.stop_fails:
            raise DeviceDisconnected("the counting board went away")

    def _read_samples(self, timeout):
        self.calls.append(("read", timeout))
        return []

    def _get_calibration(self, which):
        self.calls.append(("get", which))
        return None

    def set_calibration(self, record):
        pass

    def commit(self):
        pass

    def revert(self):
        pass

    def _close(self):
        self.calls.append("close")


class Sink:
    closed = 0

    def close(self):
        self.closed += 1


def test_closing_stops_a_running_stream_releases_once_and_finishes_the_capture():
    board, sink = CountingBoard(), Sink()
    board.attach_capture(sink)
    board.start_stream(50)
    assert board.streaming
    board.close()
    board.close()
    assert board.calls == [("start", 50), "stop", "close"] and sink.closed == 1


def test_a_link_lost_while_closing_still_releases_the_transport():
    board, sink = CountingBoard(stop_fails=True), Sink()
    board.attach_capture(sink)
    with board:
        board.start_stream()
    assert board.calls[-2:] == ["stop", "close"] and sink.closed == 1 and not board.streaming


def test_a_board_not_streaming_is_closed_without_a_stop():
    board = CountingBoard()
    board.close()
    assert board.calls == ["close"]


def test_the_calibration_selector_is_checked_before_the_driver_is_asked():
    board = CountingBoard()
    assert board.get_calibration() is None and board.get_calibration("stored") is None
    with pytest.raises(DeviceError, match="A calibration selector is active, staged or stored, not 'flash'"):
        board.get_calibration("flash")
    assert board.calls == [("get", "active"), ("get", "stored")]


def test_a_negative_read_timeout_does_not_wait():
    board = CountingBoard()
    assert board.read_samples(-1.0) == [] and board.calls == [("read", 0.0)]


def test_capabilities_compare_and_serialise_as_their_names():
    caps = (Capability.NO_STAGING, Capability.STREAM)
    assert "no_staging" in caps and Capability("no_dip") is Capability.NO_DIP
    assert json.dumps(list(caps)) == '["no_staging", "stream"]' and f"{Capability.STREAM}" == "stream"


def test_every_driver_says_its_capabilities_with_the_enum():
    with open_board("sim://?seed=1") as board:
        assert all(isinstance(c, Capability) for c in board.info.capabilities)
        assert Capability.FACTORY_RESET in board.info.capabilities


def test_a_sim_capture_is_finished_when_the_board_closes(tmp_path):
    path = tmp_path / "sim.jsonl"
    board = open_board("sim://?seed=2", capture=path)
    assert isinstance(board.capture_writer, CaptureWriter)
    board.start_stream()
    board.read_samples(0.2)
    board.close()
    lines = path.read_text().splitlines()
    assert json.loads(lines[0])["transport"] == "serial"   # the in-memory link replays as a serial byte stream
    assert len(lines) > 3 and board.capture_writer._file.closed
    assert any('"out"' in line for line in lines) and any('"in"' in line for line in lines)


def test_a_board_without_a_byte_transport_cannot_be_captured(tmp_path):
    with pytest.raises(DeviceError, match="cannot be captured"):
        capture_board(CountingBoard(), tmp_path / "x.jsonl")


def test_the_two_clocks():
    virtual = VirtualClock(5.0)
    virtual.sleep(0.25)
    virtual.advance(-1.0)                       # time never runs backwards
    assert virtual.monotonic() == 5.25 and virtual.virtual
    real = SystemClock()
    before = real.monotonic()
    real.sleep(0.0)
    assert real.monotonic() >= before and not real.virtual
