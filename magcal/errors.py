"""Errors that end a command, each with its code from the exit-code contract (magcal.exit_codes).

The CLI prints the message as one sentence and exits with `exit_code`; only `--debug` shows a traceback.
"""

from magcal.exit_codes import ExitCode


class MagcalError(Exception):
    """Base class: a problem the user can act on. The message says what happened and what to do."""

    exit_code = ExitCode.CALIBRATION_REFUSED


class CalibrationRefused(MagcalError):
    """The data cannot give a trustworthy calibration (too little rotation, disturbed field, fit out of bounds)."""

    exit_code = ExitCode.CALIBRATION_REFUSED


class UsageError(MagcalError):
    """Bad input from the user: a malformed file, an impossible option."""

    exit_code = ExitCode.USAGE


class OutputError(UsageError):
    """An output path that magcal refuses or cannot write; whatever was at the path is left as it was."""


class ConfirmationUnavailable(UsageError):
    """A write needs a yes, and there is no one to ask (end of input, or CI): the user must pass --yes."""


class Declined(MagcalError):
    """The user answered no when asked to confirm a write; nothing was written."""

    exit_code = ExitCode.DECLINED


class DeviceError(MagcalError):
    """The board or its transport failed: no such port, no answer, cable pulled."""

    exit_code = ExitCode.DEVICE


class RecordingError(UsageError):
    """A recording file breaks the format; names the file, the line and the problem."""

    def __init__(self, source, line, problem):
        self.source = str(source)
        self.line = line
        self.problem = problem
        where = f"{self.source} line {line}" if line else self.source
        super().__init__(f"{where}: {problem}")
