"""Device addresses -> boards (docs/design.md, "Device addresses"), in the manner of pyserial's serial_for_url.

    /dev/ttyACM0                                  a serial port; protocol detected (magcal IDENTIFY, else Raw: lines)
    serial:///dev/ttyACM0?baud=115200&protocol=magcal|motioncal[&profile=adafruit|nxp&axes=x,-y,-z]
    serial://loop:// , serial://socket://host:port   any pyserial URL after serial://
    hid://16c0:0486[?serial=ABC&usage_page=ffab]  USB-HID, magcal protocol in 64-byte reports
    i2c://1[?chip=mpu9250&profile=...]            chips on an I2C bus (devices.i2c)
    sim://[?place=B&seed=3&rate=100&time=virtual|real&script=still:3,turn:360]
    replay://fixtures/serial/sim_A.jsonl[?timing=fast|real]
    mavlink:///dev/ttyACM0?baud=115200 , mavlink://udp:0.0.0.0:14550 , mavlink://tcp:HOST:5760 [&compass=1|2|3]

Each scheme is a devices.board.Backend found in the `magcal.devices` entry-point group, as python-can finds its
interfaces, so another package can add a board. A backend's module is imported only when its scheme is used, so a
missing optional library (hidapi, pymavlink) only matters to the address that needs it. Each backend declares its
options; an unknown one is an AddressError.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, unquote, urlsplit

from devices.board import Backend, Board
from devices.capture import capture_board
from devices.errors import AddressError, DeviceError

GROUP = "magcal.devices"
# The built-in backends, as pyproject.toml declares them in the entry-point group: this table serves a source tree
# that was never installed (no package metadata); tests check the two agree.
BUILT_IN = {
    "serial": "devices.drivers.serial_board:SerialBackend",
    "hid": "devices.drivers.hid_board:HidBackend",
    "i2c": "devices.i2c.board:I2CBackend",
    "sim": "devices.simulated.board:SimBackend",
    "replay": "devices.replay:ReplayBackend",
    "mavlink": "devices.mavlink.board:MavlinkBackend",
}
PYSERIAL_URLS = ("loop://", "spy://", "socket://", "rfc2217://", "hwgrep://", "alt://")  # a pyserial URL on its own


def available_schemes() -> dict[str, importlib.metadata.EntryPoint]:
    """Every scheme with the entry point of its backend, built-ins first (an installed one may replace them)."""
    schemes = {name: importlib.metadata.EntryPoint(name, value, GROUP) for name, value in BUILT_IN.items()}
    for entry in importlib.metadata.entry_points(group=GROUP):
        schemes[entry.name.lower()] = entry
    return schemes


def backend(scheme: str) -> type[Backend]:
    """The backend of a known scheme, loaded now; a backend that cannot be loaded here is a DeviceError."""
    entry = available_schemes()[scheme]
    try:
        loaded = entry.load()
    except ImportError as exc:
        raise DeviceError(f"{scheme}:// boards cannot be used here: {entry.value} does not load ({exc}); install "
                          "what it needs.") from None
    if not (isinstance(loaded, type) and issubclass(loaded, Backend)):
        raise DeviceError(f"The {GROUP} entry point {scheme} names {entry.value}, which is not a devices.board "
                          "Backend.")
    return loaded


def _unknown_scheme(scheme: str, address: str) -> AddressError:
    known = ", ".join(f"{s}://" for s in available_schemes())
    return AddressError(f"Unknown device address scheme {scheme}:// in {address!r}; use one of {known} or a "
                        "serial port path.")


def parse_address(address: str) -> tuple[str, str, dict[str, str]]:
    """(scheme, target, options as strings) of an address; a bare path is a serial port."""
    address = str(address).strip()
    if not address:
        raise AddressError(f"An empty device address names no board; use e.g. {backend('serial').form}.")
    if "://" not in address:
        return "serial", address, {}
    scheme, rest = address.split("://", 1)
    scheme = scheme.lower()
    if scheme not in available_schemes():
        if address.startswith(PYSERIAL_URLS):
            return "serial", address, {}
        raise _unknown_scheme(scheme, address)
    if scheme == "serial" and "://" in rest:
        # serial://loop://?... : everything after serial:// is a pyserial URL; our options are split off it.
        target, _, query = rest.partition("?")
        ours, theirs = _split_query(query, backend("serial").options)
        return scheme, target + (("?" + theirs) if theirs else ""), ours
    parts = urlsplit(f"{scheme}://{rest}")
    target = unquote(parts.netloc + parts.path)
    return scheme, target, dict(parse_qsl(parts.query, keep_blank_values=True))


def _split_query(query: str, known: Mapping[str, Any]) -> tuple[dict[str, str], str]:
    pairs = parse_qsl(query, keep_blank_values=True)
    ours = {k: v for k, v in pairs if k in known}
    theirs = "&".join(f"{k}={v}" for k, v in pairs if k not in known)
    return ours, theirs


def convert_options(chosen: type[Backend], options: Mapping[str, str]) -> dict[str, Any]:
    """The address's ?key=value options converted by the backend's declared converters."""
    out = {}
    for key, value in options.items():
        if key not in chosen.options:
            raise AddressError(f"{chosen.scheme}:// has no option {key!r}; the form is {chosen.form}.")
        try:
            out[key] = chosen.options[key](value)
        except (TypeError, ValueError):
            raise AddressError(f"{chosen.scheme}:// option {key}={value!r} is not valid; the form is "
                               f"{chosen.form}.") from None
    return out


def open_board(address: str, *, capture: str | Path | None = None, **options: Any) -> Board:
    """Open the board at `address`. Keyword options override the address's own (?key=value) options.

    `capture`: a path; the session's raw traffic is written there as a replay:// capture (after detection).
    """
    scheme, target, url_options = parse_address(address)
    chosen = backend(scheme)
    opts = convert_options(chosen, url_options)
    opts.update(options)
    if not chosen.takes_target and target not in ("", "/"):
        raise AddressError(f"{scheme}:// takes options only, not a path ({target!r}); the form is {chosen.form}.")
    if capture and chosen.records_itself:
        return chosen.open(target, capture=capture, **opts)
    board = chosen.open(target, **opts)
    if capture:
        try:
            capture_board(board, capture)
        except BaseException:
            board.close()
            raise
    return board
