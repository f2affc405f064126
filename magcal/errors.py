"""Errors that end a command, each with its code from the exit-code contract (magcal.exit_codes), and the one
place where the lower layers' failures become them (`device_errors`).

The CLI prints the message as one sentence and exits with `exit_code`; only `--debug` shows a traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from devices import errors as dev
from firmware_protocol.errors import ProtocolError

from magcal.exit_codes import ExitCode


class MagcalError(Exception):
    """Base class: a problem the user can act on. The message says what happened and what to do."""

    exit_code = ExitCode.CALIBRATION_REFUSED


class CalibrationRefused(MagcalError):
    """The data cannot give a trustworthy calibration (too little rotation, disturbed field, fit out of bounds)."""

    exit_code = ExitCode.CALIBRATION_REFUSED


class InputDataError(MagcalError, ValueError):
    """Data handed to magcal is unusable: a malformed recording or calibration file, sample arrays of the wrong
    shape, a setting out of range. The library raises it (it is also a ValueError for library callers); the CLI
    reports it as a usage error."""

    exit_code = ExitCode.USAGE


class UsageError(MagcalError):
    """The command line asks for something impossible: a bad option, conflicting options."""

    exit_code = ExitCode.USAGE


class OutputError(UsageError):
    """An output path that magcal refuses or cannot write; whatever was at the path is left as it was."""


class ConfirmationUnavailable(UsageError):
    """A write needs a yes, and there is no one to ask (end of input, or CI): the user must pass --yes."""


class Declined(MagcalError):
    """The user answered no when asked to confirm a write; nothing was written."""

    exit_code = ExitCode.DECLINED


class BoardError(MagcalError):
    """The board or its transport failed: no such port, no answer, cable pulled."""

    exit_code = ExitCode.DEVICE


class RecordingError(InputDataError):
    """A recording file breaks the format; names the file, the line and the problem."""

    def __init__(self, source, line, problem):
        self.source = str(source)
        self.line = line
        self.problem = problem
        where = f"{self.source} line {line}" if line else self.source
        super().__init__(f"{where}: {problem}")


@contextlib.contextmanager
def reading(path, what: str = "a recording file") -> Iterator[None]:
    """Reading an input file: its OSErrors as one RecordingError each (missing, a folder, unreadable), the same
    sentence for every reader."""
    try:
        yield
    except FileNotFoundError:
        raise RecordingError(path, None, "no such file; check the path") from None
    except IsADirectoryError:
        raise RecordingError(path, None, f"is a directory, not {what}") from None
    except OSError as exc:
        raise RecordingError(path, None, f"cannot be read ({exc.strerror})") from None


# What the layers below raise when a board or its link fails: the devices layer's own family, a message the
# protocol cannot decode, and an OSError a transport let through (pyserial's SerialException is an OSError).
DEVICE_FAILURES: tuple[type[Exception], ...] = (dev.DeviceError, ProtocolError, OSError)


def device_failure_message(exc: BaseException) -> str:
    """The sentence a board failure is reported with: the devices layer's own message, else one that says where."""
    if isinstance(exc, dev.DeviceError):
        return str(exc)
    if isinstance(exc, ProtocolError):
        return f"The board sent a message magcal cannot decode ({str(exc).rstrip('.') or type(exc).__name__})."
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return f"The connection to the board failed ({reason}); check the cable and the port."


@contextlib.contextmanager
def device_errors() -> Iterator[None]:
    """Translate the devices layer's failures into magcal's family, the only place that does.

    A malformed address (devices.errors.AddressError) is the user's to fix: UsageError (exit 2). Every other
    DEVICE_FAILURES member becomes BoardError (exit 3), the devices layer's message unchanged. Keep the block
    to board calls: an OSError from writing a file inside it would be reported as the board's.
    """
    try:
        yield
    except dev.AddressError as exc:
        raise UsageError(str(exc)) from exc
    except DEVICE_FAILURES as exc:
        raise BoardError(device_failure_message(exc)) from exc
