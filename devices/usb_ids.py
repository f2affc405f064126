"""USB vendor and product ids of the boards people calibrate with, to name what `magcal devices` finds."""

from __future__ import annotations

# (vendor, product or None for any product of the vendor) -> what it is
KNOWN_USB: dict[tuple[int, int | None], str] = {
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
    """What the ids belong to, or "" when they are not a board magcal knows."""
    if vid is None:
        return ""
    return KNOWN_USB.get((vid, pid)) or KNOWN_USB.get((vid, None)) or ""
