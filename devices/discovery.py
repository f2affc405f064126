"""What is plugged in: every backend lists what it could open (Backend.detect_available), as python-can's
detect_available_configs asks each interface.

Every source is optional: a machine without hidapi or without I2C buses still lists its serial ports, and says why a
section is empty. Nothing here opens a serial port or writes to a device; I2C buses are scanned with the read-only
probe of devices.i2c.scan.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from devices.board import Detected, Found
from devices.errors import DeviceError
from devices.registry import available_schemes, backend

__all__ = ["Found", "discover"]

LISTED = ("serial", "hid", "i2c")  # always in the result, empty or not (the `magcal devices` sections)


def discover(list_ports: Callable[[], Iterable[Any]] | None = None, hid_module: Any = None,
             i2c_paths: Iterable[str] | None = None,
             i2c_scan: Callable[[Any], Iterable[Any]] | None = None) -> dict[str, Any]:
    """Everything found, as {"serial": [...], "hid": [...], "i2c": [...], (other backends' schemes), "notes": [...]}.

    The arguments stand in for the operating system's lists (tests); other backends are asked as they are."""
    probes: dict[str, dict[str, Any]] = {"serial": {"list_ports": list_ports}, "hid": {"hid_module": hid_module},
                                         "i2c": {"paths": i2c_paths, "scanner": i2c_scan}}
    result: dict[str, Any] = {scheme: [] for scheme in LISTED}
    notes: list[str] = []
    for scheme in available_schemes():
        detected = _ask(scheme, probes.get(scheme, {}))
        if detected.found or scheme in LISTED:
            result[scheme] = detected.found
        if detected.note:
            notes.append(detected.note)
    notes.sort(key=lambda note: note.startswith("No serial ports"))  # the hint about USB ports comes last
    result["notes"] = notes
    return result


def _ask(scheme: str, probes: dict[str, Any]) -> Detected:
    try:
        return backend(scheme).detect_available(**probes)
    except DeviceError as exc:  # a backend whose library is missing here says so instead of listing
        return Detected([], str(exc))
