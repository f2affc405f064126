"""An in-memory stand-in for hidapi's `hid.device`, with a magcal-protocol board behind it.

Same method names and return types as hidapi (the `hidapi` package's Cython module): open(vendor_id, product_id,
serial_number=None), open_path(path), write(buf) -> bytes written (buf starts with the report-ID byte 0x00),
read(max_length, timeout_ms=0) -> list of ints (empty on timeout), set_nonblocking(), close(), and the
get_*_string() calls. `FakeHidModule` stands in for the module itself (enumerate() and device()).

read() waits as cython-hidapi's does (hid.pyx; hidapi.h hid_read / hid_read_timeout): timeout_ms > 0 waits at
most that long; timeout_ms <= 0 calls the blocking hid_read, which returns at once only after set_nonblocking(1)
and otherwise waits for the next report however long that takes. A blocking read that the board would never
answer raises HidReadBlocked here, where the real call would hang the program.
"""

from __future__ import annotations

import collections

from firmware_protocol.hid import REPORT_SIZE, ReportReassembler, to_reports

BLOCKING_WAIT_S = 30.0   # board time a blocking read waits for the firmware before the fake calls it a hang


class HidReadBlocked(RuntimeError):
    """A blocking hid_read() with no report coming: on a real device the call would never return."""


class FakeHidDevice:
    """One HID interface of a USB device (hidapi enumerates interfaces: a composite device is several of these)."""

    def __init__(self, firmware=None, vendor_id=0x1209, product_id=0x4D43, serial="SIM0001",
                 product="magcal HID board", manufacturer="magcal", usage_page=0xFF00, usage=0x0001,
                 interface_number=0):
        self.firmware = firmware          # board side: receive(bytes) / transmit(timeout) -> bytes
        self.usage_page, self.usage, self.interface_number = usage_page, usage, interface_number
        self.vendor_id, self.product_id = vendor_id, product_id
        self.serial, self.product, self.manufacturer = serial, product, manufacturer
        self.reports_written = []         # every 64-byte report the host sent
        self._queue = collections.deque()
        self._reassembler = ReportReassembler()
        self._open = False
        self.nonblocking = False

    # --- hidapi's interface -------------------------------------------------------------------------------

    def open(self, vendor_id=0, product_id=0, serial_number=None):
        if (vendor_id, product_id) != (self.vendor_id, self.product_id) or (
                serial_number not in (None, self.serial)):
            raise OSError("open failed")
        self._open = True

    def open_path(self, path):
        if bytes(path) != self.path:
            raise OSError("open failed")
        self._open = True

    @property
    def path(self) -> bytes:
        return f"fake:{self.vendor_id:04x}:{self.product_id:04x}:{self.interface_number}".encode()

    def set_nonblocking(self, value):
        self.nonblocking = bool(value)
        return 0

    def write(self, buf):
        self._check_open()
        buf = bytes(buf)
        if not buf or buf[0] != 0x00:
            raise ValueError("hidapi write() needs the report ID (0x00 for boards without report IDs) first")
        report = buf[1:1 + REPORT_SIZE].ljust(REPORT_SIZE, b"\x00")
        self.reports_written.append(report)
        stream = self._reassembler.feed(report)
        if stream and self.firmware is not None:
            self.firmware.receive(stream)
        return len(buf)

    def read(self, max_length, timeout_ms=0):
        self._check_open()
        blocking = not timeout_ms > 0 and not self.nonblocking
        if not self._queue and self.firmware is not None:
            wait = timeout_ms / 1000.0 if timeout_ms > 0 else (BLOCKING_WAIT_S if blocking else 0.0)
            self._queue.extend(to_reports(self.firmware.transmit(wait)))
        if not self._queue:
            if blocking:
                raise HidReadBlocked("hid_read() without set_nonblocking(1) and nothing to read: a real device "
                                     "would block here forever")
            return []
        return list(self._queue.popleft()[:max_length])

    def close(self):
        self._open = False

    def get_product_string(self):
        return self.product

    def get_manufacturer_string(self):
        return self.manufacturer

    def get_serial_number_string(self):
        return self.serial

    def error(self):
        return ""

    def _check_open(self):
        if not self._open:
            raise ValueError("not open")

    def info(self) -> dict:
        """The dict hid.enumerate() gives for this device."""
        return {"vendor_id": self.vendor_id, "product_id": self.product_id, "serial_number": self.serial,
                "product_string": self.product, "manufacturer_string": self.manufacturer,
                "path": self.path, "usage_page": self.usage_page, "usage": self.usage,
                "interface_number": self.interface_number}


def teensy_rawhid(firmware, serial="1234560"):
    """A Teensy in Raw HID mode (PJRC teensy4/usb_desc.h, USB_RAWHID: 16c0:0486): the serial-emulation interface
    (usage page 0xFFC9, interface 1), listed first here as hidapi may list it, and the RawHID interface (0xFFAB,
    usage 0x0200, interface 0) where the sketch's RawHID.recv()/send() talk."""
    common = {"vendor_id": 0x16C0, "product_id": 0x0486, "serial": serial, "product": "Teensyduino RawHID",
              "manufacturer": "Teensyduino"}
    return [FakeHidDevice(None, usage_page=0xFFC9, usage=0x0004, interface_number=1, **common),
            FakeHidDevice(firmware, usage_page=0xFFAB, usage=0x0200, interface_number=0, **common)]


class FakeHidModule:
    """Stands in for `import hid`: enumerate() lists the fake interfaces; device() hands them out in turn."""

    def __init__(self, *devices: FakeHidDevice):
        self.devices = list(devices)

    def enumerate(self, vendor_id=0, product_id=0):
        return [d.info() for d in self.devices
                if vendor_id in (0, d.vendor_id) and product_id in (0, d.product_id)]

    def device(self):
        return _Proxy(self)


class _Proxy:
    """What FakeHidModule.device() returns: forwards to the fake device that open() matched."""

    def __init__(self, module):
        self._module = module
        self._dev = None

    def open(self, vendor_id=0, product_id=0, serial_number=None):
        """hidapi's hid_open: the first enumerated interface that matches, whichever it is."""
        for dev in self._module.devices:
            try:
                dev.open(vendor_id, product_id, serial_number)
            except OSError:
                continue
            self._dev = dev
            return
        raise OSError("open failed")

    def open_path(self, path):
        for dev in self._module.devices:
            if dev.path == bytes(path):
                dev.open_path(path)
                self._dev = dev
                return
        raise OSError("open failed")

    def __getattr__(self, name):
        if self._dev is None:
            raise ValueError("not open")
        return getattr(self._dev, name)
