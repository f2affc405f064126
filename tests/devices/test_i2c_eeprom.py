"""The calibration record in a 24Cxx EEPROM: page writes, acknowledge polling, two-slot commits, torn writes."""

import pytest

from devices.errors import BoardRejected, DeviceError
from devices.i2c.bus import I2CBus
from devices.i2c.eeprom import Eeprom24C
from devices.registry import backend, convert_options, parse_address
from firmware_protocol import storage
from firmware_protocol.errors import ErrorCode
from firmware_protocol.record import CalibrationRecord
from tests.doubles.i2c_chips import FakeClock, FakeEeprom24C, FakeI2CBus, fake_board

A = CalibrationRecord(method=4, hard_iron_uT=(12.5, -7.25, 30.0), soft_iron=(1.02, 0.01, 0, 0.01, 0.98, 0, 0, 0, 1.0),
                      deviation_deg=(0.5, -1.0, 0.25, 0, 0), field_uT=48.0, dip_deg=61.0, quality_deg=0.8,
                      timestamp=1_700_000_000)  # fmt: skip
B = CalibrationRecord(method=5, hard_iron_uT=(-3.0, 4.5, 11.0), field_uT=50.5, dip_deg=58.0, quality_deg=0.4,
                      timestamp=1_700_000_600)  # fmt: skip
C = CalibrationRecord(method=2, hard_iron_uT=(1.0, 2.0, 3.0), timestamp=1_700_001_000)


def _same(a, b):
    return a is not None and b is not None and a.pack() == b.pack()   # stored floats are binary32


def test_fake_eeprom_wraps_inside_a_page_and_naks_while_writing():
    clock = FakeClock()
    bus = FakeI2CBus(clock)
    rom = bus.attach(FakeEeprom24C())
    bus.write_i2c_block_data(0x50, 4, list(range(1, 11)))      # 10 bytes from 4 in an 8-byte page: 5.. wrap to 0
    with pytest.raises(OSError):
        bus.read_byte_data(0x50, 0)                             # write cycle: no acknowledge
    clock.sleep(0.005)
    assert list(rom.memory[:8]) == [5, 6, 7, 8, 9, 10, 3, 4] and rom.memory[8] == 0xFF   # 9, 10 overwrote 1, 2
    assert bus.read_i2c_block_data(0x50, 254, 4) == [0xFF, 0xFF, 5, 6]   # sequential reads roll over the array


def test_driver_splits_at_page_boundaries_and_polls_until_ready():
    clock = FakeClock()
    bus = FakeI2CBus(clock)
    rom = bus.attach(FakeEeprom24C())
    eeprom = Eeprom24C(I2CBus(bus, "test bus"), clock=clock.monotonic, sleep=clock.sleep)
    data = bytes(range(100, 120))
    eeprom.write(5, data)                                      # pages: 5-7, 8-15, 16-23, 24
    assert rom.write_cycles == 4 and bytes(rom.memory[5:25]) == data
    assert clock.t >= 4 * 0.005                                # every write cycle was waited out
    assert eeprom.read(5, 20) == data


def test_24c32_two_byte_addresses():
    clock = FakeClock()
    bus = FakeI2CBus(clock)
    rom = bus.attach(FakeEeprom24C(size=4096, page_size=32, address_bytes=2))
    eeprom = Eeprom24C(I2CBus(bus, "test bus"), kind="24c32", clock=clock.monotonic, sleep=clock.sleep)
    eeprom.write(120, bytes(range(40)))
    assert bytes(rom.memory[120:160]) == bytes(range(40)) and rom.write_cycles == 2
    assert eeprom.read(128, 4) == bytes([8, 9, 10, 11])


def test_two_slot_commit_boot_and_alternation():
    rig = fake_board("mpu9250")
    with rig.open() as board:
        assert board.info.can_store
        assert board.get_calibration("stored") is None
        assert board.get_calibration() == CalibrationRecord.identity()
        board.set_calibration(A)
        assert board.get_calibration() == CalibrationRecord.identity()   # staging changes nothing in force
        board.commit()
        board.set_calibration(B)
        board.commit()
    memory = bytes(rig.eeprom.memory)
    slot0, slot1 = memory[0:100], memory[128:228]
    assert storage.parse_slot(slot0)[0] == 1 and _same(storage.parse_slot(slot0)[1], A)
    assert storage.parse_slot(slot1)[0] == 2 and _same(storage.parse_slot(slot1)[1], B)
    with rig.open() as board:                                            # "power cycle": boot from the EEPROM
        assert _same(board.get_calibration(), B) and _same(board.get_calibration("stored"), B)
        board.set_calibration(C)
        board.commit()                                                   # overwrites the older slot (0)
    assert storage.parse_slot(bytes(rig.eeprom.memory[0:100]))[0] == 3
    with rig.open() as board:
        assert _same(board.get_calibration(), C)


def test_revert_drops_the_staged_record():
    rig = fake_board("lsm6dsox+lis3mdl")
    with rig.open() as board:
        board.set_calibration(A)
        board.commit()
        board.set_calibration(B)
        board.revert()
        assert board.get_calibration("staged") is None and _same(board.get_calibration(), A)
        with pytest.raises(BoardRejected):
            board.commit()


@pytest.mark.parametrize("bytes_before_power_loss", [0, 1, 7, 8, 50, 96, 99])
def test_torn_write_leaves_the_previous_record_in_force(bytes_before_power_loss):
    rig = fake_board("mpu9250")
    with rig.open() as board:
        board.set_calibration(A)
        board.commit()
        board.set_calibration(B)
        board.commit()                                  # slots: A (gen 1) at 0, B (gen 2) at 128
        board.set_calibration(C)
        rig.eeprom.cut_power_after(bytes_before_power_loss)
        with pytest.raises(BoardRejected, match="previously stored calibration stays in force") as err:
            board.commit()                              # targets slot 0, which held A
        assert err.value.code == ErrorCode.STORAGE_FAILURE
    rig.eeprom.power_on()
    with rig.open() as board:
        assert _same(board.get_calibration(), B)        # the untouched slot wins
        board.set_calibration(C)
        board.commit()                                  # and the torn slot is reused
    with rig.open() as board:
        assert _same(board.get_calibration(), C)


def test_factory_reset_erases_both_slots():
    rig = fake_board("icm20948")
    with rig.open() as board:
        board.set_calibration(A)
        board.commit()
        board.factory_reset()
        assert board.get_calibration() == CalibrationRecord.identity()
    assert bytes(rig.eeprom.memory[0:100]) == storage.ERASED_SLOT
    assert bytes(rig.eeprom.memory[128:228]) == storage.ERASED_SLOT
    with rig.open() as board:
        assert board.get_calibration("stored") is None


def test_eeprom_is_used_only_when_its_type_is_named():
    """Linux drivers/misc/eeprom/at24.c: 24C32 and up take 2-byte word addresses and a wrong width "will overwrite
    data"; no read tells the width. A blank 24C32 must not be taken for a 24C02 and written with 1-byte
    addresses: without eeprom=TYPE nothing is written."""
    rom = FakeEeprom24C(size=4096, page_size=32, address_bytes=2)
    rom.memory[0x234:0x240] = b"user's data!"
    rig = fake_board("mpu9250", eeprom=rom)
    before = bytes(rom.memory)
    with rig.open(eeprom=True) as board:
        assert not board.info.can_store
        with pytest.raises(DeviceError, match="name its type, like eeprom=24c02"):
            board.set_calibration(A)
    assert bytes(rom.memory) == before and rom.write_cycles == 0
    with pytest.raises(DeviceError, match="Name the EEPROM's type as well as its address"):
        rig.open(eeprom=0x50)
    with rig.open(eeprom="24c32") as board:
        board.set_calibration(A)
        board.commit()
        assert _same(board.get_calibration("stored"), A)
    assert bytes(rom.memory[0x234:0x240]) == b"user's data!"
    with pytest.raises(DeviceError, match="No EEPROM answers at 0x51"):
        rig.open(eeprom="24c32@0x51")
    with pytest.raises(DeviceError, match="Unknown EEPROM type"):
        rig.open(eeprom="24c99")


def test_a_write_protected_eeprom_is_named_as_such():
    """Microchip 24xx02 datasheet: with WP high the part acknowledges address and data but starts no write cycle."""
    rom = FakeEeprom24C(write_protected=True)
    rig = fake_board("mpu9250", eeprom=rom)
    with rig.open() as board:
        board.set_calibration(A)
        with pytest.raises(BoardRejected, match="acknowledged the write but kept its old bytes: it is write-protected"):
            board.commit()
        assert board.get_calibration("stored") is None


def test_the_i2c_address_takes_the_eeprom_type():
    scheme, target, options = parse_address("i2c://1?chip=mpu9250&eeprom=24c32@0x51")
    assert convert_options(backend(scheme), options) == {"chip": "mpu9250", "eeprom": "24c32@0x51"}


def test_offset_board_with_eeprom_restores_the_registers_at_open():
    rig = fake_board("lsm6dsox+lis2mdl")
    with rig.open() as board:
        board.set_calibration(A)              # a full record: the EEPROM keeps it all, the chip the hard iron
        board.commit()
    chip = rig.chips["lis2mdl"]
    chip.reset()                              # the magnetometer lost power: its offset registers are zero again
    assert chip.offsets() == (0, 0, 0)
    with rig.open() as board:
        assert _same(board.get_calibration(), A)
    assert chip.offsets() == tuple(round(v / 0.15) for v in (12.5, -7.25, -30.0))


def test_factory_reset_cut_between_the_erases_never_brings_back_an_older_record():
    """SPEC.md §11 "Factory reset": the slot not in force is erased first. A, B, C leave C (newest) in slot 0."""
    for budget in (50, 100, 150):  # inside the first erase, right after it, inside the second
        rig = fake_board("mpu9250")
        with rig.open() as board:
            for rec in (A, B, C):
                board.set_calibration(rec)
                board.commit()
            rig.eeprom.cut_power_after(budget)
            with pytest.raises(DeviceError):
                board.factory_reset()
        rig.eeprom.power_on()
        with rig.open(eeprom="24c02@0x50") as board:  # a half-erased pair no longer looks like ours
            got = board.get_calibration("stored")
            assert got is None or _same(got, C), f"power cut after {budget} bytes brought back {got}"


def test_a_commit_refused_after_the_eeprom_write_never_comes_back(monkeypatch):
    """SPEC.md §11 step 5: when the offset registers do not take the calibration, COMMIT is refused, and the
    EEPROM slot already written for it is invalidated so the next boot keeps the previous record."""
    rig = fake_board("lsm6dsox+lis2mdl")
    with rig.open() as board:
        board.set_calibration(CalibrationRecord(method=1, hard_iron_uT=(1.0, 2.0, 3.0), field_uT=48.0))
        board.commit()
        before = board.get_calibration("stored")
        monkeypatch.setattr(board._offsets, "read_offsets", lambda: ((0.0, 0.0, 0.0), None))
        board.set_calibration(CalibrationRecord(method=1, hard_iron_uT=(9.0, 8.0, 7.0), field_uT=48.0))
        with pytest.raises(BoardRejected) as err:
            board.commit()
        assert err.value.code == ErrorCode.STORAGE_FAILURE
    with rig.open() as board:
        assert _same(board.get_calibration("stored"), before)
