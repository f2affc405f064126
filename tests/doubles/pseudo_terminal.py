"""Pseudo-terminal plumbing the fake serial boards share."""

from __future__ import annotations

import os
import tty


def open_raw_pty() -> tuple[int, int]:
    """(master, slave) of a new pseudo-terminal in raw mode: no echo, no CR/LF translation, as a USB serial port."""
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave


def close_fds(*fds: int) -> None:
    """Close each descriptor, ignoring ones already closed (a fake stops however its host left the port)."""
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
