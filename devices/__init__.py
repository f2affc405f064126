"""Transports, board drivers and the simulated board. Knows bytes and boards, not calibration maths.

This layer may import `firmware_protocol`, never `magcal`. Importing the package loads nothing else, so
`import devices.errors` (which the application does everywhere) stays free; each address scheme's backend is
imported only when an address uses it (devices.registry).
"""

from __future__ import annotations

import importlib
from typing import Any

# The public names, each from the module that owns it; loaded on first use (PEP 562), not with the package.
_EXPORTS = {
    "Board": "devices.board", "BoardInfo": "devices.board", "Sample": "devices.board",
    "Capability": "devices.capabilities", "AddressError": "devices.errors", "DeviceError": "devices.errors",
    "open_board": "devices.registry",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'devices' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
