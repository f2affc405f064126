"""HID on Linux with the default `hid` module (hidapi's libusb backend, cython-hidapi setup.py): enumerate() reports
usage page 0 for every interface, so a Teensy's RawHID and serial-emulation interfaces (PJRC teensy4/usb_desc.h,
USB_RAWHID: interface 0 and 1) are listed and chosen by interface number."""

import pytest

from devices.discovery import discover
from devices.errors import DeviceError
from devices.registry import open_board
from tests.devices.test_hid import firmware_with_ramp
from tests.doubles.hid_device import FakeHidModule, teensy_rawhid


def libusb_teensy(firmware):
    seremu, rawhid = teensy_rawhid(firmware)
    seremu.usage_page = rawhid.usage_page = 0   # what the libusb backend reports
    return seremu, rawhid


def test_both_interfaces_are_listed_under_their_own_addresses():
    found = discover(list_ports=lambda: [], hid_module=FakeHidModule(*libusb_teensy(None)), i2c_paths=[])
    hid = {f.address: f for f in found["hid"]}
    assert set(hid) == {"hid://16c0:0486?serial=1234560&interface=0", "hid://16c0:0486?serial=1234560&interface=1"}
    assert "serial emulation" in hid["hid://16c0:0486?serial=1234560&interface=1"].known_board
    assert "RawHID" in hid["hid://16c0:0486?serial=1234560&interface=0"].known_board


@pytest.mark.parametrize("query", ["usage_page=ffab", "interface=0", ""])
def test_the_rawhid_interface_is_opened_by_page_or_number(query):
    firmware, _ = firmware_with_ramp()
    seremu, rawhid = libusb_teensy(firmware)
    board = open_board(f"hid://16c0:0486?timeout=0.5&{query}".rstrip("&"), hid_module=FakeHidModule(seremu, rawhid))
    try:
        assert rawhid._open and not seremu._open
        assert board.transport.name == "hid://16c0:0486?interface=0"
    finally:
        board.close()


def test_an_interface_that_is_not_there_names_the_ones_that_are():
    seremu, rawhid = libusb_teensy(None)
    with pytest.raises(DeviceError, match=r"no interface with number 4; it has interface 1 \(usage page 0x0000\), "
                                          r"interface 0"):
        open_board("hid://16c0:0486?interface=4", hid_module=FakeHidModule(seremu, rawhid))
