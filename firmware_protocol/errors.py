"""Error codes carried in NAK replies and the exceptions raised when bytes do not make a valid message."""

from enum import IntEnum


class ErrorCode(IntEnum):
    """The error_code byte of a NAK (SPEC.md, "Error codes")."""

    BAD_CRC = 1
    BAD_LENGTH = 2
    UNKNOWN_TYPE = 3
    OUT_OF_RANGE = 4
    NOTHING_STAGED = 5
    STORAGE_FAILURE = 6
    BUSY = 7
    UNSUPPORTED_VERSION = 8


class ProtocolError(Exception):
    """Base class of every error this package raises for bad bytes or bad field values.

    `error_code` is the NAK code a board would answer with for this problem (None when no code fits),
    so a board emulator can turn any decode failure straight into a NAK.
    """

    error_code: ErrorCode | None = None


class FrameError(ProtocolError):
    """A frame cannot be built (payload too long, a header field outside 0..255)."""

    error_code = ErrorCode.BAD_LENGTH


class CobsError(ProtocolError):
    """Bytes that are not valid COBS (a length code points past the end, or a zero byte inside)."""


class BadLengthError(ProtocolError):
    """A payload is shorter than its message needs (or a record is not exactly 92 bytes)."""

    error_code = ErrorCode.BAD_LENGTH


class UnknownTypeError(ProtocolError):
    """A frame carries a message type this package does not know."""

    error_code = ErrorCode.UNKNOWN_TYPE


class UnsupportedVersionError(ProtocolError):
    """A frame's protocol version byte is not one this package speaks."""

    error_code = ErrorCode.UNSUPPORTED_VERSION


class OutOfRangeError(ProtocolError):
    """A field value is outside what its message allows (or does not fit its wire type)."""

    error_code = ErrorCode.OUT_OF_RANGE


class StorageError(ProtocolError):
    """The two-slot storage cannot take another commit (generation counter exhausted)."""

    error_code = ErrorCode.STORAGE_FAILURE


class HidReportError(ProtocolError):
    """A HID report whose length byte is 0, above 63 or beyond the report's end."""
