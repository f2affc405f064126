"""What is plugged in: serial ports (with USB VID:PID), HID devices and I2C buses, and which known board each is.

Every source is optional: a machine without hidapi or without I2C buses still lists its serial ports, and says why a
section is empty. Nothing here opens a serial port or writes to a device; I2C buses are scanned with the read-only
probe of devices.i2c.scan.
"""

from __future__ import annotations

import glob
import os
from dataclasses import asdict, dataclass, field

# USB ids of boards people calibrate with (vendor, product or None for any product of the vendor).
KNOWN_USB = {
    (0x1209, 0x4D43): "magcal board (magcal firmware)",
    (0x16C0, 0x0483): "PJRC Teensy, USB serial (MotionCal sketches, magcal firmware)",
    (0x16C0, 0x0486): "PJRC Teensy, raw HID",
    (0x16C0, 0x0487): "PJRC Teensy, serial + HID",
    (0x239A, None): "Adafruit board (Adafruit_AHRS calibration sketch)",
    (0x2341, None): "Arduino board",
    (0x2E8A, None): "Raspberry Pi RP2040 board",
    (0x303A, None): "Espressif ESP32 board",
    (0x10C4, 0xEA60): "USB-UART bridge CP210x (many ESP32 boards)",
    (0x1A86, 0x7523): "USB-UART bridge CH340",
    (0x0403, 0x6001): "USB-UART bridge FTDI FT232",
}


def known_board(vid: int | None, pid: int | None) -> str:
    if vid is None:
        return ""
    return KNOWN_USB.get((vid, pid)) or KNOWN_USB.get((vid, None)) or ""


@dataclass
class Found:
    kind: str                 # "serial", "hid", "i2c"
    address: str              # what to pass to magcal (docs/design.md, "Device addresses")
    description: str = ""
    vid_pid: str = ""         # "16c0:0483"
    serial_number: str = ""
    known_board: str = ""
    details: list = field(default_factory=list)  # i2c: the chips that answered

    def as_dict(self) -> dict:
        return asdict(self)


def serial_ports(list_ports=None) -> list[Found]:
    if list_ports is None:
        from serial.tools import list_ports as lp

        list_ports = lp.comports
    found = []
    for port in sorted(list_ports(), key=lambda p: p.device):
        vid, pid = getattr(port, "vid", None), getattr(port, "pid", None)
        found.append(Found(
            kind="serial", address=port.device, description=port.description or "",
            vid_pid=f"{vid:04x}:{pid:04x}" if vid is not None and pid is not None else "",
            serial_number=getattr(port, "serial_number", None) or "", known_board=known_board(vid, pid),
        ))
    return found


def hid_devices(hid_module=None) -> tuple[list[Found], str]:
    """(devices, note); the note says why the list may be incomplete (no hidapi)."""
    if hid_module is None:
        from devices.errors import DeviceError
        from devices.transports.hid import import_hid

        try:
            hid_module = import_hid()
        except DeviceError as exc:
            return [], str(exc)
    try:
        infos = hid_module.enumerate()
    except OSError as exc:
        return [], f"HID devices cannot be listed ({exc})."
    found = []
    # One entry per interface, not per device: a Teensy in Raw HID mode has a RawHID and a serial-emulation
    # interface under the same ids (PJRC teensy4/usb_desc.h), and only one of them speaks to a sketch's RawHID.
    for info in sorted(infos, key=lambda i: (i.get("vendor_id") or 0, i.get("product_id") or 0,
                                             i.get("serial_number") or "", i.get("interface_number") or 0)):
        vid, pid = info.get("vendor_id"), info.get("product_id")
        serial = info.get("serial_number") or ""
        page = info.get("usage_page") or 0
        query = "&".join(filter(None, (f"serial={serial}" if serial else "", f"usage_page={page:04x}" if page else "")))
        address = f"hid://{vid:04x}:{pid:04x}" + (f"?{query}" if query else "")
        product = " ".join(filter(None, (info.get("manufacturer_string"), info.get("product_string"))))
        where = f"interface {info.get('interface_number', 0)}" + (f", usage page 0x{page:04x}" if page else "")
        board = known_board(vid, pid)
        if page == 0xFFC9:
            board = "Teensy serial emulation (Serial.print), not the RawHID interface"
        elif page == 0xFFAB:
            board = (board + ": " if board else "") + "RawHID interface"
        found.append(Found(kind="hid", address=address, description=f"{product} ({where})".strip(),
                           vid_pid=f"{vid:04x}:{pid:04x}", serial_number=serial, known_board=board))
    return found, ""


def i2c_buses(paths=None, scan=None) -> tuple[list[Found], str]:
    """Each /dev/i2c-N with the chips that answer (devices.i2c.scan); a bus that cannot be opened says why."""
    paths = sorted(glob.glob("/dev/i2c-*")) if paths is None else list(paths)
    if not paths:
        return [], "No I2C buses (/dev/i2c-*) on this machine."
    if scan is None:
        try:
            from devices.i2c import scan  # noqa: PLC0415 - optional layer
        except ImportError as exc:
            return [Found(kind="i2c", address=f"i2c://{p.rsplit('-', 1)[-1]}") for p in paths], \
                f"I2C chips are not probed: {exc}."
    found = []
    for path in paths:
        number = path.rsplit("-", 1)[-1]
        entry = Found(kind="i2c", address=f"i2c://{number}", description=path)
        try:
            answers = scan(int(number) if number.isdigit() else path)
        except Exception as exc:  # noqa: BLE001 - a bus we may not open is reported, not fatal
            entry.description = f"{path}: cannot scan ({exc})"
            if isinstance(exc, PermissionError) or "ermission" in str(exc):
                entry.description += "; add yourself to the i2c group"
        else:
            entry.details = [_describe_chip(a) for a in answers]
            entry.known_board = ", ".join(d for d in entry.details if not d.startswith("0x") or " " in d)
        found.append(entry)
    return found, ""


def _describe_chip(answer) -> str:
    """devices.i2c.scan entries may be an address, (address, name) or an object with address/name."""
    if isinstance(answer, int):
        return f"0x{answer:02x}"
    if isinstance(answer, (tuple, list)) and answer:
        address, *rest = answer
        return f"0x{int(address):02x}" + (f" {rest[0]}" if rest and rest[0] else "")
    address = getattr(answer, "address", None)
    name = getattr(answer, "chip", None) or getattr(answer, "name", None)
    if address is not None:
        return f"0x{int(address):02x}" + (f" {name}" if name else "")
    return str(answer)


def discover(list_ports=None, hid_module=None, i2c_paths=None, i2c_scan=None) -> dict:
    """Everything found, as {"serial": [...], "hid": [...], "i2c": [...], "notes": [...]}."""
    notes = []
    serial = serial_ports(list_ports)
    hid, note = hid_devices(hid_module)
    if note:
        notes.append(note)
    i2c, note = i2c_buses(i2c_paths, i2c_scan)
    if note:
        notes.append(note)
    if os.name == "posix" and not serial:
        notes.append("No serial ports found; a board on USB shows up as /dev/ttyACM* or /dev/ttyUSB*.")
    return {"serial": serial, "hid": hid, "i2c": i2c, "notes": notes}
