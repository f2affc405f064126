"""Errors of the devices layer. The application maps every DeviceError to exit code 3."""


class DeviceError(Exception):
    """A board or transport failed; the message is one sentence that says what happened and what to do."""


class AddressError(DeviceError):
    """A device address string that names no known scheme or has a bad option."""


class DeviceTimeout(DeviceError):
    """The board did not answer in time."""


class DeviceDisconnected(DeviceError):
    """The board went away (cable pulled, port closed, stream stopped)."""


class BoardRejected(DeviceError):
    """The board refused a request (a NAK with an error code)."""

    def __init__(self, message: str, code: str | int | None = None):
        super().__init__(message)
        self.code = code


class EndOfCapture(DeviceDisconnected):
    """The replayed capture has no more data: the normal end of a replay (replay://)."""
