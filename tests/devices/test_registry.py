"""Address parsing and the registry's errors: each bad address gets an AddressError naming the expected form."""

import subprocess
import sys

import pytest

from devices.drivers import serial_board
from devices.errors import AddressError, DeviceError
from devices.registry import open_board, parse_address
from devices.transports.serial import open_error


@pytest.mark.parametrize("address, expected", [
    ("/dev/ttyACM0", ("serial", "/dev/ttyACM0", {})),
    ("serial:///dev/ttyACM0?baud=9600&protocol=motioncal", ("serial", "/dev/ttyACM0",
                                                              {"baud": "9600", "protocol": "motioncal"})),
    ("serial://loop://?protocol=magcal", ("serial", "loop://", {"protocol": "magcal"})),
    ("loop://", ("serial", "loop://", {})),
    ("hid://16c0:0486?serial=A1", ("hid", "16c0:0486", {"serial": "A1"})),
    ("i2c://1?chip=mpu9250", ("i2c", "1", {"chip": "mpu9250"})),
    ("sim://?place=B&seed=3", ("sim", "", {"place": "B", "seed": "3"})),
    ("replay://fixtures/serial/x.jsonl?timing=real", ("replay", "fixtures/serial/x.jsonl", {"timing": "real"})),
])
def test_parse_address(address, expected):
    assert parse_address(address) == expected


@pytest.mark.parametrize("address, fragment", [
    ("foo://x", "Unknown device address scheme foo://"),
    ("sim://?bogus=1", "sim:// has no option 'bogus'; the form is sim://"),
    ("sim://?seed=abc", "seed='abc' is not valid"),
    ("sim://somewhere", "sim:// takes options only"),
    ("hid://zz", "hid://VID:PID with hex numbers"),
    ("serial://loop://?protocol=x", "protocol must be magcal or motioncal"),
    ("i2c://one", "names a bus number"),
    ("", "empty device address"),
])
def test_bad_addresses_name_the_form(address, fragment):
    with pytest.raises(AddressError) as info:
        open_board(address)
    assert fragment in str(info.value)


def test_missing_port_says_so_in_one_sentence():
    with pytest.raises(DeviceError) as info:
        open_board("/dev/ttyNOSUCHPORT7")
    message = str(info.value)
    assert "There is no serial port /dev/ttyNOSUCHPORT7" in message and message.count(". ") == 0


def test_permission_denied_says_how_to_fix_it():
    message = str(open_error("/dev/ttyACM0", PermissionError(13, "Permission denied")))
    assert "dialout" in message and "udev rule" in message


def test_silent_serial_port_is_neither_protocol(monkeypatch):
    monkeypatch.setattr(serial_board, "DETECT_TIMEOUT_S", 1.0)   # the real boot window is 4.5 s
    with pytest.raises(DeviceError, match="answers neither the magcal protocol"):
        open_board("serial://loop://")  # loop:// echoes our IDENTIFY back: no IDENTITY, no Raw: lines


def test_devices_layer_imports_no_optional_library():
    code = ("import sys, devices.registry, devices.replay, devices.drivers.protocol, devices.simulated.board;"
            "print(sorted(m for m in ('hid', 'smbus2', 'magcal') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_missing_hidapi_is_a_clear_device_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "hid", None)  # makes `import hid` raise ImportError
    with pytest.raises(DeviceError, match="USB-HID needs the hidapi library"):
        open_board("hid://1209:4d43")
