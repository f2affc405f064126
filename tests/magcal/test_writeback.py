"""Write-back: backup, stage, read back, commit, read back, against sim:// boards, injected faults, an I2C rig
with an EEPROM, the MotionCal fake sketch on a real pty and the C board emulator on a real pty."""

import dataclasses
import json
import struct

import numpy as np
import pytest

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode
from firmware_protocol.record import CalibrationRecord

from devices.board import Board
from devices.errors import BoardRejected, DeviceTimeout
from devices.registry import open_board
from devices.simulated.board import RecordingSource, SimulatedBoard

from magcal.calibration import Calibration
from magcal.errors import BoardError, CalibrationRefused, UsageError
from magcal.writeback import (WriteBackError, backup_calibration, calibration_to_record, read_calibration,
                              record_differences, record_to_calibration, restore_calibration, write_calibration)


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def cal_a(**changes):
    values = dict(hard_iron=[12.3, -4.56, 7.8], soft_iron=[[1.02, 0.01, 0.0], [0.01, 0.98, -0.02], [0.0, -0.02, 1.01]],
                  deviation=[0.5, 0.1, -0.2, 0.0, 0.0], heading_mode="tilt", field_uT=48.5, dip_deg=62.0,
                  method="ellipsoid", quality={"est_heading_rms_deg": 0.8}, created="2025-03-01T10:00:00Z")
    values.update(changes)
    return Calibration(**values)


def cal_b():
    return cal_a(hard_iron=[-20.25, 3.5, -1.125], soft_iron=[[0.95, 0.0, 0.03], [0.0, 1.05, 0.0], [0.03, 0.0, 0.99]],
                 deviation=[0.0] * 5, method="joint", dip_deg=58.0, created="2025-04-02T11:00:00Z")


def assert_holds(cal_or_record, expected: Calibration):
    """Within float32 of what `expected` sends (the board stores binary32)."""
    record = cal_or_record if isinstance(cal_or_record, CalibrationRecord) else calibration_to_record(cal_or_record)
    assert record_differences(calibration_to_record(expected), record) == []


def sim_board(flash=None):
    return SimulatedBoard(seed=3, flash=flash)


@pytest.fixture
def flash():
    """The sim board's two-slot flash, shared by the boards made from it (a power cycle keeps it)."""
    return [bytearray(b"\xff" * 256), bytearray(b"\xff" * 256)]


@pytest.fixture
def board_on_a(flash, tmp_path):
    """A sim board that already holds calibration A, committed."""
    board = sim_board(flash)
    write_calibration(board, cal_a(), backup_dir=tmp_path / "first")
    return board


# --- conversions and backup -----------------------------------------------------------------------------------


def test_record_round_trip_within_float32():
    record = calibration_to_record(cal_a())
    assert record.method == 4 and record.timestamp == 1740823200
    stored = CalibrationRecord.unpack(record.pack())
    back = record_to_calibration(stored)
    assert np.allclose(back.hard_iron, [12.3, -4.56, 7.8], rtol=1e-7, atol=0)
    assert back.method == "ellipsoid" and back.heading_mode == "tilt" and back.created == "2025-03-01T10:00:00Z"
    assert record_differences(record, stored) == []
    moved = dataclasses.replace(stored, hard_iron_uT=(12.3 + 2e-5, -4.56, 7.8))  # above float32 at 12.3 (~1e-6)
    assert record_differences(record, moved) == ["hard_iron_uT[0] wrote 12.3, read 12.30002"]


def test_a_calibration_no_board_accepts_is_refused():
    with pytest.raises(CalibrationRefused, match="cannot be written to a board.*hard-iron component 2000"):
        calibration_to_record(cal_a(hard_iron=[2000.0, 0, 0]))
    with pytest.raises(CalibrationRefused, match="deviation coefficient 50"):
        calibration_to_record(cal_a(deviation=[50.0, 0, 0, 0, 0]))


def test_backup_holds_what_the_board_has_named_by_uid_and_time(board_on_a, tmp_path):
    first = backup_calibration(board_on_a, tmp_path / "b")
    second = backup_calibration(board_on_a, tmp_path / "b")
    assert first != second  # the same second does not overwrite
    assert first.name.startswith("backup-53494d3030303033-20") and first.name.endswith("Z.json")
    saved = Calibration.load(first)
    assert_holds(saved, cal_a())
    assert saved.device["uid"] == "53494d3030303033" and saved.device["name"] == "magcal sim"
    assert json.loads(first.read_text())["device"]["which"] == "active"


# --- the good path --------------------------------------------------------------------------------------------


def test_write_verifies_commits_and_survives_a_power_cycle(board_on_a, flash, tmp_path):
    result = write_calibration(board_on_a, cal_b(), backup_dir=tmp_path)
    assert (result.attempts, result.verified, result.committed) == (1, True, True)
    assert_holds(result.record, cal_b())
    assert_holds(Calibration.load(result.backup_path), cal_a())  # the backup is the old one
    assert result.backup_path.parent == tmp_path
    rebooted = sim_board(flash)
    for which in ("active", "stored"):
        assert_holds(read_calibration(rebooted, which), cal_b())
    assert read_calibration(rebooted, "staged") is None


def test_no_commit_stages_only(board_on_a, flash, tmp_path):
    result = write_calibration(board_on_a, cal_b(), backup_dir=tmp_path, commit=False)
    assert result.verified and not result.committed
    assert_holds(read_calibration(board_on_a, "staged"), cal_b())
    assert_holds(read_calibration(board_on_a, "active"), cal_a())
    assert_holds(read_calibration(sim_board(flash), "active"), cal_a())


def test_restore_brings_back_the_backup(board_on_a, tmp_path):
    backup = write_calibration(board_on_a, cal_b(), backup_dir=tmp_path).backup_path
    result = restore_calibration(board_on_a, backup)
    assert result.committed
    assert_holds(read_calibration(board_on_a, "stored"), cal_a())
    assert_holds(Calibration.load(result.backup_path), cal_b())  # restoring backed up B first, beside the file
    assert result.backup_path.parent == backup.parent


def test_restore_refuses_another_boards_backup(board_on_a, tmp_path):
    backup = backup_calibration(board_on_a, tmp_path)
    other = SimulatedBoard(seed=4)
    with pytest.raises(UsageError, match="uid 53494d3030303033, but magcal sim has uid 53494d3030303034"):
        restore_calibration(other, backup)


# --- NAK and timeout on SET_CAL (the real protocol path: the sim firmware answers NAK or stays silent) ------------


def fail_set_cal(board, faults):
    """The next len(faults) SET_CAL requests get a NAK with that code name, or no answer ("silent")."""
    firmware = board.firmware
    original = firmware._on_setcal
    seen = []

    def on_setcal(frame, msg):
        seen.append(frame.seq)
        if faults:
            kind = faults.pop(0)
            return b"" if kind == "silent" else firmware._nak(frame, ErrorCode[kind])
        return original(frame, msg)

    firmware._on_setcal = on_setcal
    board.request_timeout = 0.01  # silence is noticed quickly (the driver itself tries 1 + retries times)
    return seen


def test_nak_and_timeout_are_retried(board_on_a, tmp_path):
    seen = fail_set_cal(board_on_a, ["BUSY"] + ["silent"] * (1 + board_on_a.retries))
    result = write_calibration(board_on_a, cal_b(), backup_dir=tmp_path)
    assert result.attempts == 3 and result.committed
    assert len(seen) == 1 + (1 + board_on_a.retries) + 1
    assert_holds(read_calibration(board_on_a, "stored"), cal_b())


@pytest.mark.parametrize("faults", [["BUSY"] * 3, ["BAD_CRC", "silent", "silent", "silent", "silent", "BUSY"]])
def test_three_failed_writes_stop_with_the_previous_calibration(board_on_a, flash, tmp_path, faults):
    fail_set_cal(board_on_a, faults)
    with pytest.raises(WriteBackError) as caught:
        write_calibration(board_on_a, cal_b(), backup_dir=tmp_path)
    message = str(caught.value)
    assert "was not taken in 3 attempts" in message and "the board keeps its previous calibration" in message
    assert caught.value.exit_code == 3 and str(caught.value.backup_path) in message
    assert message.endswith(").") and ". " not in message  # one sentence
    assert_holds(read_calibration(board_on_a, "active"), cal_a())
    assert read_calibration(board_on_a, "staged") is None
    assert_holds(read_calibration(sim_board(flash), "active"), cal_a())


def test_a_refusal_no_retry_can_cure_stops_at_once(board_on_a, tmp_path):
    seen = fail_set_cal(board_on_a, ["OUT_OF_RANGE"] * 3)
    with pytest.raises(WriteBackError, match="the board refused it .*OUT_OF_RANGE.*keeps its previous"):
        write_calibration(board_on_a, cal_b(), backup_dir=tmp_path)
    assert len(seen) == 1
    assert_holds(read_calibration(board_on_a, "active"), cal_a())


# --- faults at the Board interface ------------------------------------------------------------------------------


class FaultyBoard(Board):
    """A real sim board behind the Board interface, with faults injected where a test asks for them."""

    def __init__(self, inner, *, corrupt_echo=False, interrupt=None, commit_fault=None):
        self.inner = inner
        self.info = inner.info
        self.corrupt_echo = corrupt_echo    # the staged read-back comes back with hard_iron[1] off by 0.01 µT
        self.interrupt = interrupt          # "set" (after the board staged) or "read_back": raise KeyboardInterrupt
        self.commit_fault = commit_fault    # "refused" (nothing stored) or "answer_lost" (stored, reply lost)
        self.calls = []

    def identify(self):
        return self.inner.identify()

    def _start_stream(self, rate_hz):
        self.inner.start_stream(rate_hz)

    def _read_samples(self, timeout):
        return self.inner.read_samples(timeout)

    def _stop_stream(self):
        self.inner.stop_stream()

    def _get_calibration(self, which):
        self.calls.append(f"get_{which}")
        record = self.inner.get_calibration(which)
        if which == "staged" and self.interrupt == "read_back":
            raise KeyboardInterrupt
        if which == "staged" and self.corrupt_echo and record is not None:
            hard = list(record.hard_iron_uT)
            hard[1] += 0.01
            record = dataclasses.replace(record, hard_iron_uT=tuple(hard))
        return record

    def set_calibration(self, record):
        self.calls.append("set")
        self.inner.set_calibration(record)
        if self.interrupt == "set":
            raise KeyboardInterrupt

    def commit(self):
        self.calls.append("commit")
        if self.commit_fault == "refused":
            raise BoardRejected("magcal sim refused COMMIT (STORAGE_FAILURE): the board could not read or write "
                                "its storage.", code="STORAGE_FAILURE")
        self.inner.commit()
        if self.commit_fault == "answer_lost":
            raise DeviceTimeout("magcal sim did not answer COMMIT after 4 tries.")

    def revert(self):
        self.calls.append("revert")
        self.inner.revert()

    def _close(self):
        self.inner.close()


def test_a_read_back_that_differs_is_not_committed(board_on_a, flash, tmp_path):
    board = FaultyBoard(board_on_a, corrupt_echo=True)
    with pytest.raises(WriteBackError) as caught:
        write_calibration(board, cal_b(), backup_dir=tmp_path)
    message = str(caught.value)
    assert "read back from magcal sim differs from what was written" in message
    assert "hard_iron_uT[1] wrote 3.5, read 3.51" in message and "so it was not committed" in message
    assert "the board keeps its previous calibration" in message
    assert "commit" not in board.calls and "revert" in board.calls
    assert_holds(read_calibration(sim_board(flash), "stored"), cal_a())


@pytest.mark.parametrize("where", ["set", "read_back"])
def test_ctrl_c_reverts_and_commits_nothing(board_on_a, flash, tmp_path, where):
    board = FaultyBoard(board_on_a, interrupt=where)
    with pytest.raises(KeyboardInterrupt) as caught:
        write_calibration(board, cal_b(), backup_dir=tmp_path)
    # reverted, then read back to say truthfully where the board stands
    assert "commit" not in board.calls and board.calls[-2:] == ["revert", "get_active"]
    assert "keeps its previous calibration" in caught.value.report
    assert board_on_a.get_calibration("staged") is None  # the half-written record is gone
    assert_holds(read_calibration(board_on_a, "active"), cal_a())
    assert_holds(read_calibration(sim_board(flash), "stored"), cal_a())
    assert len(list(tmp_path.glob("backup-*.json"))) == 1  # the backup was made before the write


def test_a_refused_commit_leaves_the_previous_calibration(board_on_a, tmp_path):
    board = FaultyBoard(board_on_a, commit_fault="refused")
    with pytest.raises(WriteBackError, match="the commit failed .*STORAGE_FAILURE.*keeps its previous"):
        write_calibration(board, cal_b(), backup_dir=tmp_path)
    assert board.calls.count("commit") == 1 and board.calls[-2:] == ["revert", "get_active"]
    assert_holds(read_calibration(board_on_a, "stored"), cal_a())


def test_a_commit_whose_answer_was_lost_is_found_stored(board_on_a, tmp_path):
    board = FaultyBoard(board_on_a, commit_fault="answer_lost")
    result = write_calibration(board, cal_b(), backup_dir=tmp_path)
    assert result.committed and result.verified
    assert_holds(read_calibration(board_on_a, "stored"), cal_b())


# --- boards that cannot store ------------------------------------------------------------------------------------


def test_a_protocol_board_without_storage_is_told_host_only(tmp_path):
    board = sim_board()
    board.firmware.identity.capabilities &= ~m.Capability.CAN_STORE
    board.identify()
    assert not board.info.can_store
    with pytest.raises(WriteBackError, match="cannot store a calibration .*saved on the host only"):
        write_calibration(board, cal_a(), backup_dir=tmp_path)
    assert not tmp_path.exists() or not any(tmp_path.iterdir())
    assert board.firmware.staged is None


def test_an_i2c_board_without_eeprom_is_told_host_only(tmp_path):
    from tests.doubles.i2c_chips import fake_board

    with fake_board("mpu9250", eeprom=False).open() as board:
        with pytest.raises(BoardError, match="saved on the host only"):
            write_calibration(board, cal_a(), backup_dir=tmp_path)


def test_an_i2c_board_with_an_eeprom_stores_and_verifies(tmp_path):
    from tests.doubles.i2c_chips import fake_board

    rig = fake_board("mpu9250")
    with rig.open() as board:
        result = write_calibration(board, cal_a(), backup_dir=tmp_path)
        assert result.committed
    with rig.open() as board:  # the EEPROM keeps it
        assert_holds(read_calibration(board, "stored"), cal_a())
        assert Calibration.load(result.backup_path).method == "identity"


# --- a MotionCal sketch on a real pty -------------------------------------------------------------------------


def crc16_modbus_table(data):
    """CRC-16/MODBUS written independently of the driver: table-driven, reflected 0x8005 (= 0xA001)."""
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0xA001 if c & 1 else c >> 1
        table.append(c)
    crc = 0xFFFF
    for byte in data:
        crc = (crc >> 8) ^ table[(crc ^ byte) & 0xFF]
    return crc


@pytest.fixture
def motioncal_board():
    from tests.doubles.motioncal_board import FakeMotionCalBoard

    class ListeningFake(FakeMotionCalBoard):
        def _take(self, byte):
            self.received.append(byte)
            super()._take(byte)

    t = np.arange(100) / 50.0
    columns = {"t": t, **{c: np.zeros(100) for c in ("ax", "ay", "gx", "gy", "gz", "mx", "my")},
               "az": np.full(100, -9.8), "mz": np.full(100, 40.0)}
    fake = ListeningFake(RecordingSource(columns), rate_hz=400.0, echo_on_receipt=True)
    fake.received = bytearray()
    fake.start()
    board = open_board(f"serial://{fake.port}?protocol=motioncal")
    yield fake, board
    board.close()
    fake.stop()


def test_motioncal_packet_byte_by_byte_then_restore(motioncal_board, tmp_path):
    fake, board = motioncal_board
    assert crc16_modbus_table(b"123456789") == 0x4B37
    cal = cal_a(deviation=[0.0] * 5)  # a sketch keeps no deviation terms
    result = write_calibration(board, cal, backup_dir=tmp_path)
    assert result.committed and result.attempts == 1 and fake.packets_received == 1
    packet = bytes(fake.received[:68])
    assert packet[0] == 117 and packet[1] == 84
    # Adafruit chip axes: x forward, y left, z up, so chip = (x, -y, -z) of the body frame.
    accel, gyro = (0.12, -0.05, 0.2), (0.004, -0.002, 0.001)  # the sketch's own offsets, kept
    hard = (12.3, 4.56, -7.8)
    soft = (1.02, 0.98, 1.01, -0.01, 0.0, -0.02)  # [0][0], [1][1], [2][2], [0][1], [0][2], [1][2] in chip axes
    floats = (*accel, *gyro, *hard, 48.5, *soft)
    for i, value in enumerate(floats):
        assert packet[2 + 4 * i:6 + 4 * i] == struct.pack("<f", value), f"float {i}"
    crc = crc16_modbus_table(packet[:66])
    assert packet[66] == crc & 0xFF and packet[67] == crc >> 8
    assert len(fake.received) == 68

    back = read_calibration(board)
    assert np.abs(back.hard_iron - cal.hard_iron).max() <= 5e-4 + 1e-5
    assert np.abs(back.soft_iron - cal.soft_iron).max() <= 5e-5 + 1e-6
    assert abs(back.field_uT - 48.5) <= 5e-4

    backup = Calibration.load(result.backup_path)
    assert np.allclose(backup.hard_iron, 0.0) and np.allclose(backup.soft_iron, np.eye(3)) and backup.field_uT == 50
    restore_calibration(board, result.backup_path)
    assert fake.packets_received == 2
    assert np.allclose(fake.cal["hard_iron"], 0.0) and np.allclose(fake.cal["soft_iron"], np.eye(3), atol=1e-7)
    assert np.allclose(fake.cal["accel"], accel, atol=1e-6)


def test_motioncal_cannot_stage(motioncal_board, tmp_path):
    _, board = motioncal_board
    with pytest.raises(UsageError, match="stores a calibration the moment it receives it"):
        write_calibration(board, cal_a(deviation=[0.0] * 5), backup_dir=tmp_path, commit=False)
    with pytest.raises(WriteBackError, match="cannot store heading-deviation terms.*keeps its previous"):
        write_calibration(board, cal_a(), backup_dir=tmp_path)


# --- the C board emulator on a real pty: power cut during the commit ----------------------------------------------


COMMIT_STEPS = 1 + 100 // 4  # the emulator's commit: one sector erase, then 25 word writes (generation last)


@pytest.mark.parametrize("step", [1, 2, 13, COMMIT_STEPS, COMMIT_STEPS + 1])
def test_power_cut_during_commit_leaves_old_or_new(emulator, tmp_path, step):
    from tests.doubles.emulator import EmulatorProcess

    flash_file = tmp_path / "flash.bin"
    with EmulatorProcess(emulator, flash=flash_file, fast=True) as emu:
        board = open_board(emu.port)
        write_calibration(board, cal_a(), backup_dir=tmp_path / "first")
        board.close()
    with EmulatorProcess(emulator, flash=flash_file, fast=True, args=["--die-in-commit", step]) as emu:
        board = open_board(emu.port)
        if step <= COMMIT_STEPS:
            with pytest.raises(WriteBackError, match="went away during the commit.*previous or the new") as caught:
                write_calibration(board, cal_b(), backup_dir=tmp_path)
            backup = caught.value.backup_path
            assert emu.process.wait(timeout=5) == 99
        else:
            backup = write_calibration(board, cal_b(), backup_dir=tmp_path).backup_path
        board.close()
    assert_holds(Calibration.load(backup), cal_a())
    with EmulatorProcess(emulator, flash=flash_file, fast=True) as emu:
        board = open_board(emu.port)
        stored = board.get_calibration("stored")
        assert stored == board.get_calibration("active")
        old, new = (not record_differences(calibration_to_record(c), stored) for c in (cal_a(), cal_b()))
        assert old or new
        if step > COMMIT_STEPS:
            assert new
        board.close()
