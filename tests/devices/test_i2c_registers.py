"""Register descriptors and axis maps: the data-driven plumbing under every I2C driver."""

import pytest

from devices.i2c.axes import AxisMapError, apply, format_axis_map, parse_axis_map
from devices.i2c.bus import I2CBus, I2CError
from devices.i2c.icm20948 import ICM20948
from devices.i2c.registers import (
    BankSelect,
    ChipMismatch,
    RegisterDevice,
    ROUnaryStruct,
    ROVector,
    RWBit,
    RWBits,
    RWVector,
)
from tests.doubles.i2c_chips import FakeAK09916, FakeI2CBus, FakeICM20948, RegisterChip


class _Chip(RegisterChip):
    NAME = "test chip"
    ADDRESS = 0x40
    POWER_ON = {0x10: 0b1010_0101, 0x0F: 0x33, 0x20: 0x34, 0x21: 0x12, 0x22: 0xFE, 0x23: 0xFF}
    READ_ONLY = {0x0F}


class _Driver(RegisterDevice):
    NAME = "test chip"
    WHO_AM_I = (0x0F, 0x33)
    who = ROUnaryStruct(0x0F, "B")
    odr = RWBits(4, 0x10, 4)
    flag = RWBit(0x10, 1)
    little = ROVector(0x20, "<2h")
    big = ROVector(0x20, ">2h")
    words = RWVector(0x30, "<3h")


@pytest.fixture
def driver():
    bus = FakeI2CBus()
    chip = bus.attach(_Chip())
    return _Driver(I2CBus(bus, "test bus"), 0x40), chip


def test_bit_fields_read_modify_write_only_their_bits(driver):
    dev, chip = driver
    assert dev.odr == 0b1010
    dev.odr = 0b0011
    assert chip.reg(0x10) == 0b0011_0101
    assert dev.flag is False
    dev.flag = True
    assert chip.reg(0x10) == 0b0011_0111
    with pytest.raises(ValueError):
        dev.odr = 16


def test_read_only_descriptor_refuses_and_chip_ignores_writes(driver):
    dev, chip = driver
    with pytest.raises(AttributeError):
        dev.who = 1
    dev.write_registers(0x0F, b"\x99")  # the chip's register is read-only: the write is ignored
    assert dev.who == 0x33


def test_vectors_respect_byte_order(driver):
    dev, _ = driver
    assert dev.little == (0x1234, -2)     # 34 12 | FE FF
    assert dev.big == (0x3412, -257)      # 34 12 -> 0x3412, FE FF -> 0xFEFF
    dev.words = (1, -1, 300)
    assert dev.read_registers(0x30, 6) == bytes([1, 0, 0xFF, 0xFF, 0x2C, 0x01])


def test_identity_check_names_chip_address_expected_and_read(driver):
    dev, chip = driver
    dev.check_identity()
    chip.set_reg(0x0F, 0x55)
    with pytest.raises(ChipMismatch) as err:
        dev.check_identity()
    message = str(err.value)
    assert "test chip" in message and "0x40" in message and "0x55" in message and "0x33" in message


def test_a_banked_chip_writes_its_bank_register_only_when_the_bank_changes():
    fake = FakeI2CBus()
    icm = fake.attach(FakeICM20948())
    bus = I2CBus(fake, "test bus")
    writes = []
    real_write = bus.write
    bus.write = lambda address, register, data: (writes.append((register, bytes(data))), real_write(address,
                                                                                                 register, data))
    chip = ICM20948(bus, 0x68, lambda s: None)
    chip.check_identity()
    assert writes == []                               # the identity is read without selecting a bank
    chip.gyro_smplrt_div = 9                          # bank 2
    chip.accel_smplrt_div = 9                         # bank 2 again: no second selection
    chip.raw_rdy_en = True                            # bank 0
    assert [w for w in writes if w[0] == 0x7F] == [(0x7F, bytes([0x20])), (0x7F, bytes([0x00]))]
    assert icm.reg(0x00, bank=2) == 9
    chip.forget_bank()
    chip.raw_rdy_en = True                            # after a reset the bank is selected again
    assert writes[-2] == (0x7F, bytes([0x00]))


def test_bank_select_reads_only_values_that_name_a_bank():
    select = BankSelect(0x7F, shift=4, count=4)
    assert select.encode(3) == bytes([0x30]) and select.decode(0x20) == 2 and select.decode(0x00) == 0
    assert select.decode(0x21) is None and select.decode(0x40) is None   # other bits: not a bank register


def test_the_bypass_probe_puts_both_bits_back():
    fake = FakeI2CBus()
    icm = fake.attach(FakeICM20948())
    fake.attach(FakeAK09916(icm))
    chip = ICM20948(I2CBus(fake, "test bus"), 0x68, lambda s: None)
    chip.i2c_mst_en = True
    with chip.bypass_for_a_moment():
        assert chip.bypass_en and not chip.i2c_mst_en
    assert chip.i2c_mst_en and not chip.bypass_en


def test_absent_address_raises_i2c_error_with_address():
    bus = I2CBus(FakeI2CBus(), "test bus")
    with pytest.raises(I2CError) as err:
        bus.read(0x33, 0x00, 1)
    assert err.value.address == 0x33 and "0x33" in str(err.value) and err.value.errno == 121


@pytest.mark.parametrize(
    "spec, chip, body",
    [
        ("x=x,y=y,z=z", (1, 2, 3), (1, 2, 3)),
        ("x=-y,y=x,z=z", (1, 2, 3), (-2, 1, 3)),
        ("x=x,y=-y,z=-z", (1, 2, 3), (1, -2, -3)),
        (" X = y , Y = -x , Z = z ", (1, 2, 3), (2, -1, 3)),
    ],
)
def test_axis_map_strings(spec, chip, body):
    assert apply(parse_axis_map(spec), chip) == body


def test_axis_map_matrix_and_formatting():
    m = parse_axis_map([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert format_axis_map(m) == "x=-y,y=x,z=z"
    assert apply(m, (1, 2, 3)) == (-2, 1, 3)


@pytest.mark.parametrize(
    "bad",
    ["x=y,y=x,z=z", "x=x,y=y", "x=x,y=y,z=w", "x=x,x=y,z=z", "forward", [[1, 0], [0, 1]],
     [[1, 0, 0], [0, 2, 0], [0, 0, 1]]],
)
def test_axis_map_refuses_mirrors_and_garbage(bad):
    with pytest.raises(AxisMapError):
        parse_axis_map(bad)
