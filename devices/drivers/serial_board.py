"""`serial://` and bare port paths: find out which protocol the board on a serial port speaks, and open its driver.

A port carries either the magcal protocol (it answers IDENTIFY) or a MotionCal sketch (it prints Raw: lines);
`?protocol=` skips the guess. Listing the ports (detect_available) only reads what the OS reports, never opens one.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from firmware_protocol import messages as m
from firmware_protocol.framing import FrameDecoder
from serial.tools import list_ports as pyserial_list_ports

from devices.board import Backend, Board, Detected, Found
from devices.capture import CaptureWriter
from devices.drivers.motioncal import MotionCalBoard
from devices.drivers.profiles import motioncal_profile
from devices.drivers.protocol import ProtocolBoard
from devices.errors import AddressError, DeviceError
from devices.transports import Transport
from devices.transports.serial import SerialTransport
from devices.usb_ids import known_board

FORM = "serial:///dev/ttyACM0?baud=115200&protocol=magcal|motioncal&reset=no (or just /dev/ttyACM0)"
PROTOCOLS = ("magcal", "motioncal")

DETECT_TIMEOUT_S = 4.5   # a board reset by the open: bootloader (up to ~2 s on older AVR ones), banner, then the sketch
IDENTIFY_EVERY_S = 0.4   # what the bootloader swallowed is asked again


class TextLines:
    """Splits plain text lines (a sketch's banner, an ESP32's boot log) off the byte stream while looking for frames.

    A line counts as text when it starts at a frame boundary (the stream's start or after a 0x00 delimiter) and
    holds only printable ASCII up to its LF; those bytes are kept out of the frame decoder, where they would spoil
    the first frame after them. Everything else passes through unchanged."""

    MAX_LINE = 512

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._at_boundary = True
        self._candidate = bytearray()

    def feed(self, data: bytes) -> bytes:
        out = bytearray()
        for byte in data:
            if self._at_boundary and (32 <= byte < 127 or byte in (9, 13)) and len(self._candidate) < self.MAX_LINE:
                self._candidate.append(byte)
                continue
            if self._at_boundary and byte == 10:
                text = self._candidate.decode("ascii").strip()
                if text and len(self.lines) < 20:
                    self.lines.append(text)
                self._candidate.clear()
                continue
            out += self._candidate
            self._candidate.clear()
            out.append(byte)
            self._at_boundary = byte == 0
        return bytes(out)


def detect_protocol(transport: Transport, timeout: float = DETECT_TIMEOUT_S, interval: float = IDENTIFY_EVERY_S) -> str:
    """'magcal' when the board answers IDENTIFY, 'motioncal' when it prints Raw: lines; bytes read are pushed back.

    IDENTIFY goes out every `interval` s through the whole `timeout`, because opening the port may have reset the
    board: its bootloader swallows what comes in the first second or two, and the sketch prints a banner first."""
    decoder = FrameDecoder()
    text = TextLines()
    seen = bytearray()
    found = None
    deadline = time.monotonic() + timeout
    next_try = 0.0
    seq = 0
    while found is None:
        now = time.monotonic()
        if now >= deadline:
            break
        if now >= next_try:
            transport.write(m.encode_message(m.Identify(1, 1), seq & 0xFFFF))
            seq += 1
            next_try = now + interval
        data = transport.read(max(0.0, min(deadline, next_try) - time.monotonic()))
        if not data:
            continue
        seen += data
        if any(frame.type == m.Identity.TYPE for frame in decoder.feed(text.feed(data))):
            found = "magcal"
        elif b"Raw:" in seen and b"\r" in seen[seen.find(b"Raw:"):]:
            found = "motioncal"
    if seen:
        transport.unread(bytes(seen))
    if found is None:
        printed = f" (it printed {text.lines[0]!r})" if text.lines else ""
        raise DeviceError(f"{transport.name} answers neither the magcal protocol (no reply to IDENTIFY) nor a "
                          f"MotionCal sketch (no Raw: lines) within {timeout:g} s{printed}; check the baud rate and "
                          "that the board runs one of them (or give ?protocol=).")
    return found


def serial_board_on(transport: Transport, protocol: str | None = None, profile: str | None = None,
                    axes: str | None = None, timeout: float | None = None, capture: str | Path | None = None,
                    wait_for_boot: bool = True, discard_backlog: bool = True) -> Board:
    """The board driver for an open serial transport (detecting the protocol when not given).

    wait_for_boot=False trusts a given protocol at once (a replay, whose capture starts after detection).
    discard_backlog: a MotionCal board drops the lines buffered before it was opened (not for a replay).
    """
    if protocol is not None and protocol not in PROTOCOLS:
        raise AddressError(f"serial:// protocol must be magcal or motioncal, not {protocol!r}; the form is "
                           f"{FORM}.")
    try:
        # Even with the protocol given, wait for the board: opening the port may have reset it (boot window).
        if protocol and (protocol == "motioncal" or not wait_for_boot):
            detected = protocol
        else:
            detected = detect_protocol(transport, timeout=DETECT_TIMEOUT_S)
        if protocol == "magcal" and detected != "magcal":
            raise DeviceError(f"{transport.name} prints MotionCal Raw: lines, not the magcal protocol asked for "
                              "with protocol=magcal; use protocol=motioncal or leave it out.")
        if detected == "magcal":
            transport.discard_pushed_back()  # only the detection's IDENTITY replies; the driver asks again
        if capture:  # start recording after detection, so a replay needs no detection
            header = {"transport": "serial", "board": "motioncal" if detected == "motioncal" else "magcal-protocol",
                      "protocol": detected, "profile": profile, "axes": axes, "name": transport.name}
            writer = CaptureWriter(capture, header)
            transport.tap = writer.tap
        else:
            writer = None
        board: Board
        if detected == "magcal":
            board = ProtocolBoard(transport, request_timeout=timeout) if timeout else ProtocolBoard(transport)
        else:
            board = MotionCalBoard(transport, motioncal_profile(profile, axes),  # Raw: lines come after any boot
                                   open_timeout=timeout or (DETECT_TIMEOUT_S if wait_for_boot else 3.0),
                                   discard=discard_backlog)
    except BaseException:
        transport.close()
        raise
    if writer is not None:
        board.attach_capture(writer)
    return board


def open_serial(port: str, baud: int = 115200, protocol: str | None = None, profile: str | None = None,
                axes: str | None = None, timeout: float | None = None, capture: str | Path | None = None,
                reset: str | bool = "yes") -> Board:
    """reset=no keeps DTR and RTS asserted and clears HUPCL (devices.transports.serial): a board that resets on a
    DTR edge is not reset by later opens, and a native-USB sketch waiting for DTR runs."""
    if protocol is not None and protocol not in PROTOCOLS:
        raise AddressError(f"serial:// protocol must be magcal or motioncal, not {protocol!r}; the form is "
                           f"{FORM}.")
    if isinstance(reset, str):
        if reset.lower() not in ("yes", "no"):
            raise AddressError(f"serial:// reset must be yes or no, not {reset!r}; the form is {FORM}.")
        reset = reset.lower() == "yes"
    transport = SerialTransport.open(port, baud=baud, reset=bool(reset))
    return serial_board_on(transport, protocol=protocol, profile=profile, axes=axes, timeout=timeout,
                           capture=capture)


def serial_ports(list_ports: Callable[[], Iterable[Any]] | None = None) -> list[Found]:
    """The serial ports the OS reports (pyserial's comports), with their USB ids and the known board they are."""
    found = []
    for port in sorted((list_ports or pyserial_list_ports.comports)(), key=lambda p: p.device):
        vid, pid = getattr(port, "vid", None), getattr(port, "pid", None)
        found.append(Found(
            kind="serial", address=port.device, description=port.description or "",
            vid_pid=f"{vid:04x}:{pid:04x}" if vid is not None and pid is not None else "",
            serial_number=getattr(port, "serial_number", None) or "", known_board=known_board(vid, pid),
        ))
    return found


class SerialBackend(Backend):
    """serial:// (and a bare port path): a protocol board or a MotionCal sketch on a serial port."""

    scheme = "serial"
    form = FORM
    records_itself = True  # from after the protocol detection, so a replay needs none
    options = {"baud": int, "protocol": str, "profile": str, "axes": str, "timeout": float, "reset": str}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_serial(target, **options)

    @classmethod
    def detect_available(cls, list_ports: Callable[[], Iterable[Any]] | None = None) -> Detected:
        ports = serial_ports(list_ports)
        note = "" if ports or os.name != "posix" else \
            "No serial ports found; a board on USB shows up as /dev/ttyACM* or /dev/ttyUSB*."
        return Detected(ports, note)
