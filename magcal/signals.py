"""SIGTERM and SIGHUP end a write or a session exactly as Ctrl-C does.

Python turns SIGINT into KeyboardInterrupt, which is what the write-back reverts on; SIGTERM (a service manager,
`kill`, a CI timeout) and SIGHUP (the terminal or SSH session closed) would otherwise end the process at once,
between two parameter writes. `interrupt_on_signals()` makes them raise `Interrupted` (a KeyboardInterrupt, so
every handler of Ctrl-C also handles them, and the command ends with exit 130 as the README's table says) for the
duration of a block, and puts the previous handlers back after it. `shielded()` holds a signal back while a revert
runs, so a second Ctrl-C cannot cut the revert itself short; the signal is raised once the block ends.

SIGKILL cannot be caught: what it leaves behind is the write journal's to repair (magcal.journal).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

# The signals a user or a system sends to stop a program; SIGINT is among them so that shielded() covers Ctrl-C.
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; `signal_name` says which (SIGINT, SIGTERM, SIGHUP)."""

    def __init__(self, signum: int):
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


_state = threading.local()


def _shielded_now() -> bool:
    return bool(getattr(_state, "depth", 0))


def _raise_interrupted(signum, frame):  # noqa: ARG001 - the signal module's handler signature
    if _shielded_now():
        _state.pending = signum   # raised when the shield drops
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def interrupt_on_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise Interrupted inside the block; the previous handlers come back after it.

    Only the main thread may install handlers; elsewhere (a library caller's worker thread) the block runs with the
    handlers as they are. A signal already ignored stays ignored, as Python itself leaves an ignored SIGINT alone:
    `nohup magcal calibrate ...` must survive its terminal closing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    try:
        for signum in STOP_SIGNALS:
            if signal.getsignal(signum) == signal.SIG_IGN:
                continue   # ignored by whoever started us (`nohup` ignores SIGHUP, a background job SIGINT): keep it
            previous[signum] = signal.signal(signum, _raise_interrupted)
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Hold stop signals back for the block (a revert that must finish); one that came is raised after it."""
    _state.depth = getattr(_state, "depth", 0) + 1
    try:
        yield
    finally:
        _state.depth -= 1
        pending = getattr(_state, "pending", None)
        if not _state.depth and pending is not None:
            _state.pending = None
            raise Interrupted(pending)


def ignore_stop_signals() -> None:
    """For a process that has finished its work and only exits: a stop signal now changes nothing, so it must not
    turn the command's exit code into a kill's."""
    if threading.current_thread() is threading.main_thread():
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
