"""`hid://VID:PID`: a magcal-protocol board in 64-byte USB-HID reports, and the HID interfaces plugged in."""

from __future__ import annotations

from typing import Any

from devices.board import Backend, Board, Detected, Found
from devices.drivers.protocol import ProtocolBoard
from devices.errors import DeviceError
from devices.transports.hid import HidTransport, import_hid, page_of, parse_vid_pid
from devices.usb_ids import known_board

FORM = "hid://VID:PID[?serial=...&usage_page=ffab&interface=0] with hex ids, like hid://16c0:0486"
TEENSY_SEREMU_PAGE, RAWHID_PAGE = 0xFFC9, 0xFFAB


def open_hid(target: str, serial: str | None = None, timeout: float | None = None, hid_module: Any = None,
             usage_page: int | None = None, interface: int | None = None) -> Board:
    vid, pid = parse_vid_pid(target)
    transport = HidTransport.open(vid, pid, serial or None, hid_module=hid_module, usage_page=usage_page,
                                  interface=interface)
    try:
        return ProtocolBoard(transport, request_timeout=timeout) if timeout else ProtocolBoard(transport)
    except BaseException:
        transport.close()
        raise


def hid_devices(hid_module: Any = None) -> Detected:
    """The HID interfaces hidapi lists; the note says why the list may be incomplete (no hidapi)."""
    if hid_module is None:
        try:
            hid_module = import_hid()
        except DeviceError as exc:
            return Detected([], str(exc))
    try:
        infos = hid_module.enumerate()
    except OSError as exc:
        return Detected([], f"HID devices cannot be listed ({exc}).")
    found = []
    # One entry per interface, not per device: a Teensy in Raw HID mode has a RawHID and a serial-emulation
    # interface under the same ids (PJRC teensy4/usb_desc.h), and only one of them speaks to a sketch's RawHID.
    for info in sorted(infos, key=lambda i: (i.get("vendor_id") or 0, i.get("product_id") or 0,
                                             i.get("serial_number") or "", i.get("interface_number") or 0)):
        vid, pid = info.get("vendor_id"), info.get("product_id")
        serial = info.get("serial_number") or ""
        reported = info.get("usage_page") or 0
        page = page_of(info)   # where hidapi reports 0 (libusb): from the interface number of a known board
        number = info.get("interface_number", 0)
        # with no usage page, the interface number is what tells two interfaces of one device apart
        choose = f"usage_page={reported:04x}" if reported else f"interface={number}"
        query = "&".join(filter(None, (f"serial={serial}" if serial else "", choose)))
        address = f"hid://{vid:04x}:{pid:04x}?{query}"
        product = " ".join(filter(None, (info.get("manufacturer_string"), info.get("product_string"))))
        where = f"interface {number}" + (f", usage page 0x{page:04x}" if page else "")
        board = known_board(vid, pid)
        if page == TEENSY_SEREMU_PAGE:
            board = "Teensy serial emulation (Serial.print), not the RawHID interface"
        elif page == RAWHID_PAGE:
            board = (board + ": " if board else "") + "RawHID interface"
        found.append(Found(kind="hid", address=address, description=f"{product} ({where})".strip(),
                           vid_pid=f"{vid:04x}:{pid:04x}", serial_number=serial, known_board=board))
    return Detected(found, "")


class HidBackend(Backend):
    scheme = "hid"
    form = FORM
    options = {"serial": str, "timeout": float, "usage_page": lambda v: int(v, 16), "interface": int}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_hid(target, **options)

    @classmethod
    def detect_available(cls, hid_module: Any = None) -> Detected:
        return hid_devices(hid_module)
