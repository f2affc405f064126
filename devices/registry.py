"""Device addresses -> boards (docs/design.md, "Device addresses"), in the manner of pyserial's serial_for_url.

    /dev/ttyACM0                                  a serial port; protocol detected (magcal IDENTIFY, else Raw: lines)
    serial:///dev/ttyACM0?baud=115200&protocol=magcal|motioncal[&profile=adafruit|nxp&axes=x,-y,-z]
    serial://loop:// , serial://socket://host:port   any pyserial URL after serial://
    hid://16c0:0486[?serial=ABC&usage_page=ffab]  USB-HID, magcal protocol in 64-byte reports
    i2c://1[?chip=mpu9250&profile=...]            chips on an I2C bus (devices.i2c)
    sim://[?place=B&seed=3&rate=100&time=virtual|real&script=still:3,turn:360]
    replay://fixtures/serial/sim_A.jsonl[?timing=fast|real]
    mavlink:///dev/ttyACM0?baud=115200 , mavlink://udp:0.0.0.0:14550 , mavlink://tcp:HOST:5760 [&compass=1|2|3]

Openers are looked up by scheme and imported only when used, so a missing optional library (hidapi, smbus2) only
matters to the address that needs it. Each scheme declares its options; an unknown one is an AddressError.
"""

from __future__ import annotations

import importlib
import time
from urllib.parse import parse_qsl, unquote, urlsplit

from firmware_protocol import messages as m
from firmware_protocol.framing import FrameDecoder

from devices.errors import AddressError, DeviceError

FORMS = {
    "serial": "serial:///dev/ttyACM0?baud=115200&protocol=magcal|motioncal&reset=no (or just /dev/ttyACM0)",
    "hid": "hid://VID:PID[?serial=...&usage_page=ffab] with hex ids, like hid://16c0:0486",
    "i2c": "i2c://BUS[?chip=mpu9250&profile=...&eeprom=24c02|24c32@0x51], like i2c://1",
    "sim": "sim://[?place=A|B|C&seed=N&rate=HZ&mag_rate=HZ&time=virtual|real&script=still:3,turn:360]",
    "replay": "replay://path/to/capture.jsonl[?timing=fast|real]",
    "mavlink": "mavlink:///dev/ttyACM0?baud=115200, mavlink://udp:0.0.0.0:14550 or mavlink://tcp:HOST:5760 "
               "[?compass=1|2|3]",
}

# Each scheme: opener ("module:function"), then its URL options with converters.
SCHEMES = {
    "serial": ("devices.registry:open_serial", {"baud": int, "protocol": str, "profile": str, "axes": str,
                                                 "timeout": float, "reset": str}),
    "hid": ("devices.registry:open_hid", {"serial": str, "timeout": float, "usage_page": lambda v: int(v, 16)}),
    "i2c": ("devices.registry:open_i2c", {"chip": str, "profile": str, "axes": str, "rate": float,
                                           "address": lambda v: int(v, 0), "eeprom": str}),
    "sim": ("devices.simulated.board:open_sim_board", {"place": str, "seed": int, "rate": float, "mag_rate": float,
                                                        "time": str, "script": str, "distortion": float,
                                                        "heading": float, "drop_every": int, "t0_us": int}),
    "replay": ("devices.replay:open_replay_board", {"timing": str}),
    "mavlink": ("devices.mavlink.board:open_mavlink", {"baud": int, "compass": int, "timeout": float}),
}

PROTOCOLS = ("magcal", "motioncal")


def parse_address(address: str) -> tuple[str, str, dict]:
    """(scheme, target, options as strings) of an address; a bare path is a serial port."""
    address = str(address).strip()
    if not address:
        raise AddressError(f"An empty device address names no board; use e.g. {FORMS['serial']}.")
    if "://" not in address:
        return "serial", address, {}
    scheme, rest = address.split("://", 1)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        if address.startswith(("loop://", "spy://", "socket://", "rfc2217://", "hwgrep://", "alt://")):
            return "serial", address, {}  # a pyserial URL on its own
        known = ", ".join(f"{s}://" for s in SCHEMES)
        raise AddressError(f"Unknown device address scheme {scheme}:// in {address!r}; use one of {known} or a "
                           "serial port path.")
    if scheme == "serial" and "://" in rest:
        # serial://loop://?... : everything after serial:// is a pyserial URL; our options are split off it.
        target, _, query = rest.partition("?")
        ours, theirs = _split_query(query, SCHEMES["serial"][1])
        return scheme, target + (("?" + theirs) if theirs else ""), ours
    parts = urlsplit(f"{scheme}://{rest}")
    target = unquote(parts.netloc + parts.path)
    return scheme, target, dict(parse_qsl(parts.query, keep_blank_values=True))


def _split_query(query: str, known: dict) -> tuple[dict, str]:
    pairs = parse_qsl(query, keep_blank_values=True)
    ours = {k: v for k, v in pairs if k in known}
    theirs = "&".join(f"{k}={v}" for k, v in pairs if k not in known)
    return ours, theirs


def _convert(scheme: str, options: dict) -> dict:
    allowed = SCHEMES[scheme][1]
    out = {}
    for key, value in options.items():
        if key not in allowed:
            raise AddressError(f"{scheme}:// has no option {key!r}; the form is {FORMS[scheme]}.")
        try:
            out[key] = allowed[key](value)
        except (TypeError, ValueError):
            raise AddressError(f"{scheme}:// option {key}={value!r} is not valid; the form is "
                               f"{FORMS[scheme]}.") from None
    return out


def _opener(scheme: str):
    module, _, func = SCHEMES[scheme][0].partition(":")
    return getattr(importlib.import_module(module), func)


def open_board(address: str, *, capture=None, **options):
    """Open the board at `address`. Keyword options override the address's own (?key=value) options.

    `capture`: a path; the session's raw traffic is written there as a replay:// capture (after detection).
    """
    scheme, target, url_options = parse_address(address)
    opts = _convert(scheme, url_options)
    opts.update(options)
    opener = _opener(scheme)
    if scheme == "sim":
        if target not in ("", "/"):
            raise AddressError(f"sim:// takes options only, not a path ({target!r}); the form is {FORMS['sim']}.")
        board = opener(**opts)
    elif scheme == "serial" and capture:
        board = opener(target, capture=capture, **opts)
    else:
        board = opener(target, **opts)
    if capture and scheme != "serial":
        _attach_capture(board, capture, scheme)
    return board


def _attach_capture(board, path, transport_kind, extra=None):
    from devices.replay import CaptureWriter

    transport = getattr(board, "transport", None)
    if transport is None:
        raise DeviceError("This board cannot be captured (it has no byte transport).")
    clock = None
    firmware = getattr(board, "firmware", None)
    if firmware is not None and getattr(firmware.clock, "virtual", False):
        clock = firmware.clock.now
    kind = "hid" if transport.kind == "hid" else "serial"
    header = {"transport": kind, "board": "motioncal" if board.info.kind == "motioncal" else "magcal-protocol",
              "protocol": "motioncal" if board.info.kind == "motioncal" else "magcal", "name": board.info.name,
              **(extra or {})}
    writer = CaptureWriter(path, header, clock=clock)
    transport.tap = writer.tap
    board.capture_writer = writer
    original_close = board.close

    def close_and_finish():
        try:
            original_close()
        finally:
            writer.close()

    board.close = close_and_finish
    return writer


# --- serial -------------------------------------------------------------------------------------------------------


DETECT_TIMEOUT_S = 4.5   # a board reset by the open: bootloader (up to ~2 s on older AVR ones), banner, then the sketch
IDENTIFY_EVERY_S = 0.4   # what the bootloader swallowed is asked again


class TextLines:
    """Splits plain text lines (a sketch's banner, an ESP32's boot log) off the byte stream while looking for frames.

    A line counts as text when it starts at a frame boundary (the stream's start or after a 0x00 delimiter) and
    holds only printable ASCII up to its LF; those bytes are kept out of the frame decoder, where they would spoil
    the first frame after them. Everything else passes through unchanged."""

    MAX_LINE = 512

    def __init__(self):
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


def detect_protocol(transport, timeout: float = DETECT_TIMEOUT_S, interval: float = IDENTIFY_EVERY_S) -> str:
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


def serial_board_on(transport, protocol: str | None = None, profile: str | None = None, axes: str | None = None,
                    timeout: float | None = None, capture=None, wait_for_boot: bool = True,
                    discard_backlog: bool = True):
    """The board driver for an open serial transport (detecting the protocol when not given).

    wait_for_boot=False trusts a given protocol at once (a replay, whose capture starts after detection).
    discard_backlog: a MotionCal board drops the lines buffered before it was opened (not for a replay).
    """
    if protocol is not None and protocol not in PROTOCOLS:
        raise AddressError(f"serial:// protocol must be magcal or motioncal, not {protocol!r}; the form is "
                           f"{FORMS['serial']}.")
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
            from devices.replay import CaptureWriter

            header = {"transport": "serial", "board": "motioncal" if detected == "motioncal" else "magcal-protocol",
                      "protocol": detected, "profile": profile, "axes": axes, "name": transport.name}
            writer = CaptureWriter(capture, header)
            transport.tap = writer.tap
        else:
            writer = None
        if detected == "magcal":
            from devices.drivers.protocol import ProtocolBoard

            board = ProtocolBoard(transport, **({"request_timeout": timeout} if timeout else {}))
        else:
            from devices.drivers.motioncal import MotionCalBoard
            from devices.drivers.profiles import motioncal_profile

            board = MotionCalBoard(transport, motioncal_profile(profile, axes),  # Raw: lines come after any boot
                                   open_timeout=timeout or (DETECT_TIMEOUT_S if wait_for_boot else 3.0),
                                   discard=discard_backlog)
    except BaseException:
        transport.close()
        raise
    if writer is not None:
        board.capture_writer = writer
        original_close = board.close

        def close_and_finish():
            try:
                original_close()
            finally:
                writer.close()

        board.close = close_and_finish
    return board


def open_serial(port: str, baud: int = 115200, protocol: str | None = None, profile: str | None = None,
                axes: str | None = None, timeout: float | None = None, capture=None, reset="yes"):
    """reset=no opens with DTR and RTS low (devices.transports.serial), so boards that reset on DTR keep running."""
    from devices.transports.serial import SerialTransport

    if protocol is not None and protocol not in PROTOCOLS:
        raise AddressError(f"serial:// protocol must be magcal or motioncal, not {protocol!r}; the form is "
                           f"{FORMS['serial']}.")
    if isinstance(reset, str):
        if reset.lower() not in ("yes", "no"):
            raise AddressError(f"serial:// reset must be yes or no, not {reset!r}; the form is {FORMS['serial']}.")
        reset = reset.lower() == "yes"
    transport = SerialTransport.open(port, baud=baud, reset=bool(reset))
    return serial_board_on(transport, protocol=protocol, profile=profile, axes=axes, timeout=timeout,
                           capture=capture)


# --- HID and I2C ----------------------------------------------------------------------------------------------------


def open_hid(target: str, serial: str | None = None, timeout: float | None = None, hid_module=None,
             usage_page: int | None = None):
    from devices.drivers.protocol import ProtocolBoard
    from devices.transports.hid import HidTransport, parse_vid_pid

    vid, pid = parse_vid_pid(target)
    transport = HidTransport.open(vid, pid, serial or None, hid_module=hid_module, usage_page=usage_page)
    try:
        return ProtocolBoard(transport, **({"request_timeout": timeout} if timeout else {}))
    except BaseException:
        transport.close()
        raise


def open_i2c(bus, **options):
    """i2c://BUS: hands over to devices.i2c (bus number, path or an smbus2-style object)."""
    if isinstance(bus, str):
        if not bus.strip("/").isdigit():
            raise AddressError(f"An I2C address names a bus number, like i2c://1, not i2c://{bus}.")
        bus = int(bus.strip("/"))
    axes = options.get("axes")
    if isinstance(axes, str) and ":" not in axes:  # one map, in the one axes= syntax (per-sensor maps: the driver)
        from devices.axes import parse_axes

        options["axes"] = tuple(tuple(row) for row in parse_axes(axes).tolist())
    try:
        i2c = importlib.import_module("devices.i2c")
    except ImportError as exc:
        raise DeviceError(f"I2C boards need smbus2 and magcal's I2C drivers, which cannot be loaded here "
                          f"({exc}); install smbus2 with `pip install smbus2`.") from None
    return i2c.open_i2c_board(bus, **options)
