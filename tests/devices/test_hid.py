"""USB-HID: the transport over the fake hidapi device, with the protocol firmware behind it."""

import numpy as np

from firmware_protocol.hid import REPORT_SIZE
from firmware_protocol.record import CalibrationRecord

from devices.discovery import discover
from tests.doubles.hid_device import FakeHidDevice, FakeHidModule
from devices.registry import open_board
from devices.clock import VirtualClock
from devices.simulated.board import ProtocolFirmware, RecordingSource

import pytest

from devices.errors import DeviceError


def firmware_with_ramp():
    t = np.arange(300) / 100.0
    ramp = np.linspace(-20, 20, 300)
    columns = {"t": t, "ax": np.zeros(300), "ay": np.zeros(300), "az": np.full(300, -9.81), "gx": ramp / 100,
               "gy": np.zeros(300), "gz": np.zeros(300), "mx": ramp, "my": -ramp, "mz": np.full(300, 40.0)}
    return ProtocolFirmware(RecordingSource(columns), VirtualClock()), ramp


def test_session_over_hid_reports():
    firmware, ramp = firmware_with_ramp()
    device = FakeHidDevice(firmware)
    board = open_board("hid://1209:4d43", hid_module=FakeHidModule(device))
    assert board.info.name == "magcal sim"
    board.start_stream()
    samples = []
    while len(samples) < 300:
        samples += board.read_samples(timeout=1.0)
    mx = np.array([s.mag[0] for s in samples])
    assert np.abs(mx - ramp).max() <= 0.025 + 1e-6
    record = CalibrationRecord.unpack(CalibrationRecord(method=2, hard_iron_uT=(1.5, 2.5, -3.5)).pack())
    board.set_calibration(record)
    board.commit()
    assert board.get_calibration("stored") == record
    board.close()
    assert all(len(r) == REPORT_SIZE and 1 <= r[0] <= 63 for r in device.reports_written)


def test_wrong_ids_and_bad_reports():
    device = FakeHidDevice(None)
    with pytest.raises(DeviceError, match="Cannot open HID device 1234:0001"):
        open_board("hid://1234:0001", hid_module=FakeHidModule(device))

    from devices.transports.hid import HidTransport

    class Junk:  # reports with a bad length byte are ignored and counted, good ones pass
        reports = [bytes([0]) + bytes(63), bytes([64]) + bytes(63), bytes([3, 1, 2, 3]) + bytes(60)]

        def read(self, n, timeout_ms=0):
            return list(self.reports.pop(0)) if self.reports else []

    transport = HidTransport(Junk(), "junk")
    assert transport.read(0.1) == bytes([1, 2, 3]) and transport.ignored_reports == 2


def test_discovery_lists_hid_and_serial_with_known_boards():
    class Port:
        def __init__(self, device, vid, pid, description):
            self.device, self.vid, self.pid, self.description, self.serial_number = device, vid, pid, description, "X1"

    ports = [Port("/dev/ttyACM0", 0x16C0, 0x0483, "USB Serial"), Port("/dev/ttyS0", None, None, "n/a")]
    found = discover(list_ports=lambda: ports, hid_module=FakeHidModule(FakeHidDevice(None)),
                     i2c_paths=["/dev/i2c-1"], i2c_scan=lambda bus: [(0x68, "mpu9250"), 0x0C])
    serial = {f.address: f for f in found["serial"]}
    assert serial["/dev/ttyACM0"].vid_pid == "16c0:0483" and "Teensy" in serial["/dev/ttyACM0"].known_board
    assert found["hid"][0].address == "hid://1209:4d43?serial=SIM0001&usage_page=ff00"
    assert "magcal" in found["hid"][0].known_board
    assert found["i2c"][0].address == "i2c://1" and found["i2c"][0].details == ["0x68 mpu9250", "0x0c"]


def test_draining_queued_reports_never_calls_the_blocking_hid_read():
    """cython-hidapi hid.pyx: read(n, 0) is hidapi's blocking hid_read unless set_nonblocking(1) was called
    (hidapi.h). After a reply nothing more is queued: the drain must return at once, not hang."""
    from devices.transports.hid import HidTransport

    firmware, _ = firmware_with_ramp()
    device = FakeHidDevice(firmware)
    device.open(0x1209, 0x4D43)
    transport = HidTransport(device, "fake")
    assert device.nonblocking
    from firmware_protocol import messages as m

    transport.write(m.encode_message(m.Identify(1, 1), 1))
    assert transport.read(1.0)          # the reply, then a drain that finds nothing queued
    assert transport.read(0.0) == b""   # a zero wait is a non-blocking look, not a hang


def test_a_teensy_in_raw_hid_mode_is_opened_on_its_rawhid_interface():
    """PJRC teensy4/usb_desc.h (USB_RAWHID): RawHID on usage page 0xFFAB and serial emulation on 0xFFC9 under one
    VID:PID. hidapi's open(vid, pid) takes the first matching interface (here the serial emulation, which never
    answers the protocol); the transport enumerates, chooses the RawHID usage page and opens that path."""
    from tests.doubles.hid_device import teensy_rawhid

    firmware, _ = firmware_with_ramp()
    seremu, rawhid = teensy_rawhid(firmware)
    board = open_board("hid://16c0:0486?timeout=0.5", hid_module=FakeHidModule(seremu, rawhid))
    try:
        assert board.info.name == "magcal sim" and rawhid._open and not seremu._open
        assert board.transport.name == "hid://16c0:0486?usage_page=ffab"
    finally:
        board.close()
    with pytest.raises(DeviceError, match="has no interface with usage page 0x1234"):
        open_board("hid://16c0:0486?usage_page=1234", hid_module=FakeHidModule(seremu, rawhid))


def test_magcal_devices_lists_each_interface():
    from tests.doubles.hid_device import teensy_rawhid

    found = discover(list_ports=lambda: [], hid_module=FakeHidModule(*teensy_rawhid(None)), i2c_paths=[])
    hid = {f.address: f for f in found["hid"]}
    assert set(hid) == {"hid://16c0:0486?serial=1234560&usage_page=ffab",
                        "hid://16c0:0486?serial=1234560&usage_page=ffc9"}
    assert "serial emulation" in hid["hid://16c0:0486?serial=1234560&usage_page=ffc9"].known_board
    assert "interface 0, usage page 0xffab" in hid["hid://16c0:0486?serial=1234560&usage_page=ffab"].description


def test_a_missing_device_gets_the_udev_rule_libusb_needs():
    """cython-hidapi setup.py: the default wheel uses libusb, so a rule on /dev/hidraw* is not enough; libusb/hidapi
    udev/69-hid.rules gives the SUBSYSTEM=="usb" form."""
    with pytest.raises(DeviceError, match='SUBSYSTEM=="usb", ATTRS{idVendor}=="16c0", ATTRS{idProduct}=="0486"'):
        open_board("hid://16c0:0486", hid_module=FakeHidModule())
