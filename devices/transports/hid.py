"""USB-HID transport: the protocol's byte stream carried in 64-byte reports (firmware_protocol.hid).

`hidapi` is imported only when a device is opened, so a machine without the native library can still use every
other transport; opening a HID device there gives one clear DeviceError.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from firmware_protocol.hid import REPORT_SIZE, ReportReassembler, for_hidapi_write, to_reports

from devices.errors import AddressError, DeviceDisconnected, DeviceError
from devices.transports import Transport

MAX_REPORTS_PER_READ = 256  # drain at most this many queued reports per read() so a flood cannot starve the caller
# A Teensy in Raw HID mode has two HID interfaces (PJRC teensy4/usb_desc.h, USB_RAWHID): RawHID (usage page 0xFFAB,
# usage 0x0200, interface 0) and serial emulation for Serial.print (0xFFC9, interface 1). hidapi's open(vid, pid)
# takes the first match, which may be the wrong one, so interfaces are chosen by usage page and opened by path.
RAWHID_USAGE_PAGES = (0xFFAB,)
SEREMU_USAGE_PAGE = 0xFFC9
# The default hidapi wheel talks to libusb, not hidraw (cython-hidapi setup.py), so access needs a rule on the USB
# device itself, not only on /dev/hidraw* (libusb/hidapi udev/69-hid.rules).
UDEV_ADVICE = ('on Linux give yourself access with a udev rule such as SUBSYSTEM=="usb", '
               'ATTRS{{idVendor}}=="{vid:04x}", ATTRS{{idProduct}}=="{pid:04x}", MODE="0660", TAG+="uaccess" '
               '(plus KERNEL=="hidraw*" for hidraw builds of hidapi), then replug the board')


# Where hidapi reports no usage page (its libusb backend, the default `hid` module on Linux, gives 0), a known
# board's interfaces are told apart by number: PJRC teensy4/usb_desc.h, USB_RAWHID: RAWHID_INTERFACE 0 (0xFFAB),
# SEREMU_INTERFACE 1 (0xFFC9).
INTERFACE_OF_PAGE: dict[tuple[int, int], dict[int, int]] = {(0x16C0, 0x0486): {0xFFAB: 0, SEREMU_USAGE_PAGE: 1}}


def page_of(info: dict[str, Any]) -> int:
    """An interface's usage page, from its number where hidapi reports 0 and the board is known."""
    page = info.get("usage_page") or 0
    if page:
        return page
    known = INTERFACE_OF_PAGE.get((info.get("vendor_id") or 0, info.get("product_id") or 0), {})
    return next((p for p, number in known.items() if number == info.get("interface_number")), 0)


def choose_interface(infos: list[dict[str, Any]], usage_page: int | None = None,
                     interface: int | None = None) -> dict[str, Any] | None:
    """The enumerate() entry to open: the interface number asked for; the usage page asked for (from the interface
    number where hidapi reports page 0 and the board is known); else a Raw HID page; else a vendor-defined page
    other than the serial emulation; else the lowest interface number."""
    if interface is not None:
        return next((i for i in infos if i.get("interface_number") == interface), None)
    if usage_page is not None:
        return next((i for i in infos if page_of(i) == usage_page), None)
    chosen = _choose_by_page([{**i, "usage_page": page_of(i)} for i in infos])
    return None if chosen is None else infos[chosen]


def _choose_by_page(infos: list[dict[str, Any]]) -> int | None:
    """Index of the interface to open when none was asked for (see choose_interface)."""
    infos = [{**i, "_index": n} for n, i in enumerate(infos)]
    pages = [i for i in infos if i.get("usage_page") != SEREMU_USAGE_PAGE]
    for wanted in (lambda page: page in RAWHID_USAGE_PAGES, lambda page: 0xFF00 <= page <= 0xFFFF):
        found = [i for i in pages if wanted(i.get("usage_page") or 0)]
        if found:
            return found[0]["_index"]
    best = min(pages or infos, key=lambda i: i.get("interface_number", 0), default=None)
    return None if best is None else best["_index"]


def import_hid() -> ModuleType:
    """The hidapi module, or a DeviceError that says how to install it."""
    try:
        import hid  # noqa: PLC0415 - deliberately lazy: the native library may be missing
    except (ImportError, OSError) as exc:
        raise DeviceError(f"USB-HID needs the hidapi library, which cannot be loaded here ({exc}); install it with "
                          "`pip install hidapi` (on Linux also `apt install libhidapi-hidraw0`).") from None
    if not hasattr(hid, "device"):
        raise DeviceError("The installed `hid` module is not hidapi's (it has no hid.device); install it with "
                          "`pip install hidapi`.")
    return hid


def parse_vid_pid(text: str) -> tuple[int, int]:
    """'16c0:0486' -> (0x16C0, 0x0486); hex digits, as lsusb prints them."""
    vid, sep, pid = text.partition(":")
    try:
        if not sep:
            raise ValueError
        values = int(vid, 16), int(pid, 16)
    except ValueError:
        raise AddressError(f"A HID address is hid://VID:PID with hex numbers (like hid://16c0:0486), not "
                           f"hid://{text}.") from None
    if not all(0 <= v <= 0xFFFF for v in values):
        raise AddressError(f"HID vendor and product ids are 16-bit hex numbers, not {text}.")
    return values


class HidTransport(Transport):
    """Wraps an object with hidapi's `hid.device` methods (open already done): write(), read(max, timeout_ms)."""

    kind = "hid"

    def __init__(self, device: Any, name: str = "HID device"):
        super().__init__()
        self.device = device
        self.name = name
        self.reassembler = ReportReassembler()
        # cython-hidapi's read(n, 0) is hidapi's hid_read, which blocks until a report comes unless the device is
        # non-blocking (hid.pyx; hidapi.h). Draining what is queued needs it to return at once; waits with a
        # timeout use hid_read_timeout, which waits whatever this flag says.
        set_nonblocking = getattr(device, "set_nonblocking", None)
        if set_nonblocking is not None:
            set_nonblocking(1)

    @classmethod
    def open(cls, vid: int, pid: int, serial: str | None = None, hid_module: ModuleType | Any = None,
             usage_page: int | None = None, interface: int | None = None) -> "HidTransport":
        """Open one HID interface of a device by vendor/product id (and serial number), chosen by usage page
        (choose_interface) and opened by its path; `hid_module` replaces `import hid` (tests pass a fake)."""
        hid = hid_module or import_hid()
        name = f"hid://{vid:04x}:{pid:04x}" + (f"?serial={serial}" if serial else "")
        try:
            infos = [i for i in hid.enumerate(vid, pid) if serial in (None, i.get("serial_number"))]
        except (OSError, IOError, ValueError) as exc:
            raise DeviceError(f"HID devices cannot be listed ({exc}).") from None
        if not infos:
            raise DeviceError(f"Cannot open HID device {vid:04x}:{pid:04x}: it is not plugged in or not visible to "
                              f"you; check the cable (`magcal devices` lists HID interfaces) and, "
                              f"{UDEV_ADVICE.format(vid=vid, pid=pid)}.")
        info = choose_interface(infos, usage_page, interface)
        if info is None:
            have = ", ".join(f"interface {i.get('interface_number', 0)} (usage page 0x{i.get('usage_page') or 0:04x})"
                             for i in infos)
            wanted = f"number {interface}" if interface is not None else f"usage page 0x{usage_page:04x}"
            zero = " (hidapi's libusb backend reports usage page 0: choose by ?interface=N)" \
                if usage_page is not None and not any(i.get("usage_page") for i in infos) else ""
            raise DeviceError(f"HID device {vid:04x}:{pid:04x} has no interface with {wanted}; it has {have}{zero}; "
                              "`magcal devices` lists its interfaces.")
        device = hid.device()
        try:
            device.open_path(info["path"])
        except (OSError, IOError, ValueError) as exc:
            raise DeviceError(f"Cannot open HID device {vid:04x}:{pid:04x} ({exc}); "
                              f"{UDEV_ADVICE.format(vid=vid, pid=pid)}.") from None
        page = info.get("usage_page")
        sep = "&" if serial else "?"
        if page:
            name += f"{sep}usage_page={page:04x}"
        elif len(infos) > 1:
            name += f"{sep}interface={info.get('interface_number', 0)}"
        return cls(device, name=name)

    @property
    def ignored_reports(self) -> int:
        """Reports whose length byte was 0 or above 63 (dropped)."""
        return self.reassembler.ignored

    def _read_report(self, timeout_ms: int) -> bytes:
        try:
            report = self.device.read(REPORT_SIZE, timeout_ms)
        except (OSError, IOError, ValueError) as exc:
            raise DeviceDisconnected(f"{self.name} went away while reading ({exc}); check the cable.") from None
        if report is None:
            return b""
        return bytes(report)

    def _read(self, timeout: float) -> bytes:
        report = self._read_report(max(0, int(round(timeout * 1000))))
        if not report:
            return b""
        chunks = []
        for _ in range(MAX_REPORTS_PER_READ):
            self._tap("in", report)
            chunks.append(self.reassembler.feed(report))
            try:
                report = self._read_report(0)  # drain what is already queued without waiting
            except DeviceDisconnected:
                break  # hand out what came first; the next read reports the loss
            if not report:
                break
        return b"".join(chunks)

    def _write(self, data: bytes) -> None:
        for report in to_reports(data):
            try:
                written = self.device.write(for_hidapi_write(report))
            except (OSError, IOError, ValueError) as exc:
                raise DeviceDisconnected(f"{self.name} went away while writing ({exc}); check the cable.") from None
            if written is not None and written < 0:
                raise DeviceDisconnected(f"{self.name} refused a report; is it still plugged in?")
            self._tap("out", report)

    def _close(self) -> None:
        try:
            self.device.close()
        except Exception:  # noqa: BLE001 - closing a device that already vanished is not an error
            pass
