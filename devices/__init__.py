"""Transports, board drivers and the simulated board. Knows bytes and boards, not calibration maths.

This layer may import `firmware_protocol`, never `magcal`. Importing it loads no transport library: each address
scheme's backend is imported when an address uses it (devices.registry).
"""

from devices.board import Board, BoardInfo, Capability, Sample
from devices.errors import AddressError, DeviceError
from devices.registry import open_board

__all__ = ["AddressError", "Board", "BoardInfo", "Capability", "DeviceError", "Sample", "open_board"]
