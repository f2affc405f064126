"""Transports, board drivers and the simulated board. Knows bytes and boards, not calibration maths.

This layer may import `firmware_protocol`, never `magcal`.
"""


def open_board(address, **options):
    """Open the board named by a device address (docs/design.md, "Device addresses"); see devices.registry.

    The registry is imported here, on first use, so importing `devices` loads no transport library.
    """
    from devices.registry import open_board as _open

    return _open(address, **options)
