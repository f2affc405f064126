"""A write as one transaction: stop signals (SIGTERM and SIGHUP as Ctrl-C), the write journal, and the repair of a
write that SIGKILL or a dying vehicle cut short, against sim:// boards, the ArduPilot vehicle fake (wrapped here
into one that dies mid-write) and the MotionCal sketch fake."""

import json
import os
import signal
import time

import numpy as np
import pytest
from click.testing import CliRunner

from devices.simulated.board import SimulatedBoard

from magcal import journal
from magcal.cli import cli
from magcal.errors import ConfirmationUnavailable
from magcal.paths import default_journal_dir
from magcal.repair import assess, check_board
from magcal.signals import Interrupted, interrupt_on_signals, shielded
from magcal.writeback import WriteBackError, WriteInterrupted, calibration_to_record, write_calibration
from tests.magcal.test_writeback import assert_holds, cal_a, cal_b


def run(*args, input=None):
    return CliRunner().invoke(cli, [str(a) for a in args], input=input, prog_name="magcal", env={"CI": None})


# --- signals ---------------------------------------------------------------------------------------------------


@pytest.fixture(autouse=True)
def as_in_a_terminal():
    """The stop signals as a foreground job gets them, however the tests were started (`nohup` or `&` hand them
    down ignored, and an ignored signal is left ignored on purpose)."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_a_stop_signal_raises_interrupted_inside_the_block_and_the_old_handler_comes_back(name):
    signum = getattr(signal, name)
    inherited = signal.signal(signum, signal.default_int_handler)   # not ignored, whoever started the tests
    try:
        with pytest.raises(KeyboardInterrupt) as caught:
            with interrupt_on_signals():
                os.kill(os.getpid(), signum)
                time.sleep(1.0)  # the handler runs at the next bytecode; never reached
        assert isinstance(caught.value, Interrupted) and caught.value.signal_name == name
        assert signal.getsignal(signum) is signal.default_int_handler
    finally:
        signal.signal(signum, inherited)


def test_a_signal_the_parent_ignored_stays_ignored_as_under_nohup():
    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with interrupt_on_signals():
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)   # the terminal closed: `nohup magcal ...` goes on
            time.sleep(0.02)
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_a_signal_during_a_shielded_block_is_raised_once_it_ends():
    done = []
    with pytest.raises(Interrupted):
        with interrupt_on_signals():
            with shielded():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                done.append("the revert finished")
    assert done == ["the revert finished"]


class SignalledBoard:
    """A sim board that receives `signum` (a real signal, to this process) in the middle of set_calibration."""

    def __init__(self, board, signum, after="set"):
        self.board, self.signum, self.after = board, signum, after
        self.calls = []

    def __getattr__(self, name):
        return getattr(self.board, name)

    def set_calibration(self, record):
        self.calls.append("set")
        self.board.set_calibration(record)
        if self.after == "set":
            os.kill(os.getpid(), self.signum)

    def commit(self):
        self.calls.append("commit")
        self.board.commit()
        if self.after == "commit":
            os.kill(os.getpid(), self.signum)

    def revert(self):
        self.calls.append("revert")
        self.board.revert()


@pytest.fixture
def board_on_a(tmp_path):
    board = SimulatedBoard(seed=3, flash=[bytearray(b"\xff" * 256), bytearray(b"\xff" * 256)])
    write_calibration(board, cal_a(), backup_dir=tmp_path / "first")
    return board


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_revert_a_write_as_ctrl_c_does(board_on_a, tmp_path, name):
    handler = signal.getsignal(signal.SIGTERM)
    board = SignalledBoard(board_on_a, getattr(signal, name))
    with pytest.raises(WriteInterrupted) as caught:
        write_calibration(board, cal_b(), backup_dir=tmp_path / "b")
    assert caught.value.signal_name == name and "commit" not in board.calls and "revert" in board.calls
    assert "keeps its previous calibration" in caught.value.report and str(caught.value.backup_path) in \
        caught.value.report
    assert_holds(board_on_a.get_calibration("active"), cal_a())
    assert board_on_a.get_calibration("staged") is None
    assert signal.getsignal(signal.SIGTERM) is handler   # the handlers of before the write are back
    assert journal.pending({"uid": board_on_a.info.uid}) == []   # settled: old, and said so


def test_a_signal_right_after_the_commit_says_the_new_calibration_is_in_force(board_on_a, tmp_path):
    board = SignalledBoard(board_on_a, signal.SIGTERM, after="commit")
    with pytest.raises(WriteInterrupted) as caught:
        write_calibration(board, cal_b(), backup_dir=tmp_path / "b")
    report = caught.value.report
    # the signal came inside commit(), after the board took it: read back, it is the new one, and said so
    assert caught.value.committed and "the new calibration" in report and "in force" in report
    assert str(caught.value.backup_path) in report and "magcal restore" in report
    assert_holds(board_on_a.get_calibration("active"), cal_b())


# --- the journal -----------------------------------------------------------------------------------------------


def test_the_journal_is_on_disk_before_the_first_value_and_gone_after_the_verify(board_on_a, tmp_path):
    seen = []

    class Watching(SignalledBoard):
        def set_calibration(self, record):
            seen.append([p.name for p in default_journal_dir().glob("journal-*")])
            self.board.set_calibration(record)

    write_calibration(Watching(board_on_a, None, after=None), cal_b(), backup_dir=tmp_path / "b",
                      address="sim://?seed=3")
    assert len(seen[0]) == 2   # the journal and its copy of the new calibration, before anything was sent
    assert not list(default_journal_dir().glob("journal-*"))


def test_a_torn_or_foreign_journal_is_ignored(tmp_path):
    (tmp_path / "journal-x.json").write_text('{"format": "magcal-write-journal", "format_ver')
    (tmp_path / "journal-y.json").write_text(json.dumps({"format": "something else"}))
    assert journal.pending({"uid": "abc"}, directory=tmp_path) == []


# --- a vehicle that dies mid-write -----------------------------------------------------------------------------

pytest.importorskip("pymavlink")

from devices.mavlink.board import ArduPilotBoard, open_mavlink, wait_heartbeat  # noqa: E402
from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle  # noqa: E402


class DyingVehicle(FakeArduPilotVehicle):
    """The fake vehicle, which stops answering anything (no heartbeat, no echo) after taking `die_after`
    PARAM_SETs, until revive(): a flight controller whose power or link went in the middle of the write."""

    def __init__(self, *args, die_after=4, **kwargs):
        self.die_after = die_after
        self.dead = False
        super().__init__(*args, **kwargs)

    def _param_set(self, name, value):
        if self.dead:
            return
        super()._param_set(name, value)
        if len(self.param_sets) >= self.die_after:
            self.dead = True

    def _handle(self, msg):
        if not self.dead:
            super()._handle(msg)

    def _heartbeat(self):
        if not self.dead:
            super()._heartbeat()

    def revive(self):
        with self._lock:
            self.dead = False
            self.die_after = 10 ** 9


def compass_values(params):
    return {k: v for k, v in params.items() if k.startswith(("COMPASS_OFS_", "COMPASS_DIA_", "COMPASS_ODI_"))}


def vehicle_cal():
    cal = cal_b()
    cal.deviation = np.zeros(5)
    cal.soft_iron = np.array([[0.95, 0.02, 0.01], [0.02, 1.05, 0.0], [0.01, 0.0, 0.99]])
    return cal


@pytest.fixture
def half_written(tmp_path):
    """A vehicle left with 4 of its 9 calibration parameters new by a write it died in (put-back impossible)."""
    vehicle = DyingVehicle(link="pty", die_after=4)
    start = dict(vehicle.params)
    address = f"mavlink://{vehicle.address}"
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(vehicle.address, baud=115200, source_system=255, source_component=190,
                                      autoreconnect=False)
    board = ArduPilotBoard(link, address, wait_heartbeat(link, address, 5.0), reply_timeout=0.15, retries=2)
    with pytest.raises(WriteBackError) as failed:
        write_calibration(board, vehicle_cal(), backup_dir=tmp_path / "backups", address=address, command="flash")
    board.close()
    assert f"`magcal read {address}`" in str(failed.value) and "offers to finish or revert" in str(failed.value)
    vehicle.revive()
    now = compass_values(vehicle.params)
    changed = [k for k in now if now[k] != start[k]]
    assert 0 < len(changed) < 9, changed   # a mix: the fake really was left half-written
    yield vehicle, start, address, tmp_path
    vehicle.close()


@pytest.mark.slow
def test_read_finds_the_half_written_vehicle_says_so_and_prints_the_two_commands(half_written):
    vehicle, start, address, _ = half_written
    result = run("read", address)
    assert result.exit_code == 0, result.output
    message = result.stderr
    assert "was cut short" in message and "`magcal flash" in message and "holds neither" in message
    assert "values differ from the previous calibration" in message
    assert "magcal restore " in message and f"{address} --yes" in message
    assert "Nothing was written now" in message
    assert compass_values(vehicle.params) != compass_values(start)   # read wrote nothing
    assert "cut short" in run("read", address).stderr   # and the journal stays for the next run


@pytest.mark.slow
def test_the_printed_restore_reverts_it_exactly_and_clears_the_journal(half_written):
    vehicle, start, address, _ = half_written
    message = run("read", address).stderr
    command = message.split("`magcal restore ")[1].split("`")[0].split()
    result = run("restore", *command)
    assert result.exit_code == 0, result.output
    assert "This write replaces it with a whole calibration" in result.stderr
    assert compass_values(vehicle.params) == compass_values(start)
    again = run("read", address)
    assert "cut short" not in again.stderr   # settled: no journal is left


@pytest.mark.slow
def test_the_printed_flash_finishes_it(half_written):
    vehicle, start, address, _ = half_written
    message = run("read", address).stderr
    command = message.split("`magcal flash ")[1].split("`")[0].split()
    result = run("flash", *command)
    assert result.exit_code == 0, result.output
    from devices.mavlink.compass import as_hard_soft

    hard, soft = as_hard_soft(vehicle.params)
    assert np.allclose(hard, vehicle_cal().hard_iron, atol=1e-3) and np.allclose(soft, vehicle_cal().soft_iron,
                                                                               atol=1e-5)
    assert "cut short" not in run("read", address).stderr


@pytest.mark.slow
def test_before_calibrating_with_yes_and_no_terminal_it_reverts_and_without_yes_it_refuses(half_written):
    vehicle, start, address, _ = half_written
    board = open_mavlink(vehicle.address)
    try:
        entry = journal.pending({**_identity(board), "address": address})[0]
        assert assess(board, entry).state == "mixed"
        with pytest.raises(ConfirmationUnavailable) as refused:
            check_board(board, address=address, purpose="calibrate", yes=False)
        text = str(refused.value)
        assert "`magcal restore" in text and "`magcal flash" in text and "--yes" in text
        check_board(board, address=address, purpose="calibrate", yes=True)   # the documented default: revert
    finally:
        board.close()
    assert compass_values(vehicle.params) == compass_values(start)
    assert "cut short" not in run("read", address).stderr


def _identity(board):
    from magcal.writeback import board_identity

    return board_identity(board)


# --- a MotionCal sketch: one packet, stored on receipt ---------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("packet_landed", [True, False])
def test_a_motioncal_write_killed_around_its_packet_is_told_at_the_next_run(tmp_path, packet_landed):
    """SIGKILL cannot be caught: the journal written before the packet tells the next run whether the packet had
    landed (the new calibration is in force) or not (the previous one is)."""
    from devices.registry import open_board
    from devices.simulated.board import RecordingSource
    from devices.simulated.simulate import simulate
    from magcal.writeback import _backup, _begin_journal
    from tests.doubles.motioncal_board import FakeMotionCalBoard

    sim = simulate("A", seed=3, still_s=20.0, turn_s=None)
    columns = {k: sim.columns[k] for k in ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")}
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0, echo_on_receipt=True) as fake:
        address = f"serial://{fake.port}?protocol=motioncal"
        board = open_board(address)
        cal = vehicle_cal()
        backup, previous = _backup(board, tmp_path)
        _begin_journal(board, address, "calibrate", backup, previous, calibration_to_record(cal), cal, None)
        if packet_landed:   # what the killed process had done before it died
            board.set_calibration(calibration_to_record(cal))
        board.close()
        result = run("read", address)
    assert result.exit_code == 0, result.output
    expected = "is in force" if packet_landed else "still holds its previous calibration"
    assert "was cut short" in result.stderr and expected in result.stderr
    assert not list(default_journal_dir().glob("journal-*"))   # old or new: nothing left to settle
