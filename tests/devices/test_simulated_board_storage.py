"""The sim:// board's firmware on the protocol's storage and capability corner cases (SPEC.md §6, §9, §11)."""

import dataclasses

import pytest

from devices.errors import BoardRejected
from devices.simulated.board import FirmwareIdentity, PowerCut, SimulatedBoard
from firmware_protocol import messages as m
from firmware_protocol.record import CalibrationRecord


def record(n):
    return CalibrationRecord(method=4, hard_iron_uT=(float(n), -2.0, 3.0), field_uT=48.0, timestamp=n)


def commit(board, rec):
    board.set_calibration(rec)
    board.commit()


def test_factory_reset_erases_the_slot_not_in_force_first():
    """SPEC.md §11 "Factory reset": a power cut between the two erases leaves the record that was in force
    (or nothing), never an older one. Three commits put the newest record in slot 0 and an older one in slot 1."""
    board = SimulatedBoard(seed=2)
    for n in (1, 2, 3):
        commit(board, record(n))
    flash = board.firmware.flash
    assert board.firmware.stored_record() == record(3) and bytes(flash[0][:4]) == (3).to_bytes(4, "little")
    for cut in (1, 2):  # during the first erase, during the second
        trial = [bytearray(slot) for slot in flash]
        board = SimulatedBoard(seed=2, flash=trial)
        board.firmware.power_cut_at = cut
        with pytest.raises(PowerCut):
            board.firmware.receive(m.encode_message(m.FactoryReset(), 0))
        rebooted = SimulatedBoard(seed=2, flash=trial)
        assert rebooted.get_calibration("active") in (record(3), CalibrationRecord.identity()), f"cut {cut}"


def test_a_power_cut_in_a_commit_keeps_the_record_in_force():
    board = SimulatedBoard(seed=2)
    commit(board, record(1))
    for cut in (1, 2):  # during the erase of the target, during its write
        trial = [bytearray(slot) for slot in board.firmware.flash]
        other = SimulatedBoard(seed=2, flash=trial)
        other.set_calibration(record(2))
        other.firmware.power_cut_at = other.firmware.flash_steps + cut
        with pytest.raises(PowerCut):
            other.firmware.receive(m.encode_message(m.Commit(), 0))
        assert SimulatedBoard(seed=2, flash=trial).get_calibration("active") == record(1)


@pytest.mark.parametrize("missing, call, code", [
    (m.Capability.CAN_STREAM, lambda b: b.start_stream(), "UNKNOWN_TYPE"),
    (m.Capability.FACTORY_RESET, lambda b: b.factory_reset(), "UNKNOWN_TYPE"),
    (m.Capability.CAN_STORE, lambda b: commit(b, record(1)), "STORAGE_FAILURE"),
])
def test_a_capability_not_announced_is_refused(missing, call, code):
    """SPEC.md §6: the board answers a request for a capability it does not announce with a NAK."""
    board = SimulatedBoard(seed=2)
    caps = board.firmware.identity.capabilities & ~missing
    board.firmware.identity = dataclasses.replace(board.firmware.identity, capabilities=caps)
    with pytest.raises(BoardRejected) as info:
        call(board)
    assert info.value.code == code
    assert board.get_calibration("active") == CalibrationRecord.identity()


def test_the_simulated_board_refuses_records_outside_the_physical_bounds():
    """SPEC.md §9: hard iron beyond 180 µT, an ill-conditioned soft iron or a field outside 15..95 µT."""
    board = SimulatedBoard(seed=2)
    for bad in (dataclasses.replace(record(1), hard_iron_uT=(900.0, -900.0, 900.0)),
                dataclasses.replace(record(1), soft_iron=(5.0, 0, 0, 0, 0.25, 0, 0, 0, 0.25)),
                dataclasses.replace(record(1), field_uT=120.0)):
        with pytest.raises(BoardRejected) as info:
            board.set_calibration(bad)
        assert info.value.code == "OUT_OF_RANGE"
    assert board.get_calibration("staged") is None
    assert FirmwareIdentity().capabilities & m.Capability.CAN_STORE
