"""Every message of the protocol, declared once as a small class and registered by its type byte.

A class says its TYPE and its payload layout; `pack()` gives the payload bytes and `unpack(payload)`
builds the message back. `encode_message` / `decode_message` go between messages and frames.
Receivers ignore bytes after the fields they know (forward compatibility); too few bytes is BadLengthError.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, TypeVar

from .errors import (BadLengthError, ErrorCode, OutOfRangeError, UnknownTypeError,
                     UnsupportedVersionError)
from .framing import VERSION, Frame, encode_frame
from .record import RECORD_SIZE, CalibrationRecord

__all__ = [
    "ErrorCode", "Capability", "Sensor", "SampleFlag", "CalWhich", "LogLevel", "Message",
    "Identify", "Identity", "StreamStart", "StreamStop", "Sample", "GetCal", "Cal", "SetCal",
    "Commit", "Revert", "FactoryReset", "Ack", "Nak", "Log",
    "MESSAGE_TYPES", "message_class", "decode_message", "encode_message", "is_request", "is_reply",
]


class Capability(IntFlag):
    """IDENTITY.capabilities bits; unknown bits from newer firmware are kept, not dropped."""

    CAN_STREAM = 1 << 0
    CAN_STORE = 1 << 1
    FACTORY_RESET = 1 << 2
    RATE_CONTROL = 1 << 3
    APPLIES_CAL = 1 << 4


class Sensor(IntFlag):
    """IDENTITY.sensors bits."""

    ACCEL = 1 << 0
    GYRO = 1 << 1
    MAG = 1 << 2


class SampleFlag(IntFlag):
    """SAMPLE.flags bits."""

    NO_NEW_MAG = 1 << 0  # mag fields repeat the previous reading: ignore them


class CalWhich(IntEnum):
    """Which record GET_CAL asks for (and CAL reports)."""

    ACTIVE = 0
    STAGED = 1
    STORED = 2


class LogLevel(IntEnum):
    DEBUG = 0
    INFO = 1
    WARN = 2
    ERROR = 3


MESSAGE_TYPES: dict[int, type[Message]] = {}  # type byte -> message class
_M = TypeVar("_M", bound="Message")


def is_request(msg_type: int) -> bool:
    """True for host-to-board types (0x01..0x3F)."""
    return 0x01 <= msg_type <= 0x3F


def is_reply(msg_type: int) -> bool:
    """True for board-to-host types (0x80..0xBF)."""
    return 0x80 <= msg_type <= 0xBF


def _enum_or_int(enum: type[IntEnum], value: int) -> int:
    try:
        return enum(value)
    except ValueError:  # a code from a newer protocol revision: keep the number
        return value


@dataclass(frozen=True)
class Message:
    """Base class. Subclasses are frozen dataclasses with TYPE and LAYOUT (struct of the fixed fields).

    The default pack/unpack map the dataclass fields, in order, onto LAYOUT; messages with arrays,
    strings or records override `_values` / `_from_values` or pack/unpack.
    """

    TYPE: ClassVar[int]
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<")
    # For requests: the message class of the normal reply (a NAK is always possible).
    REPLY: ClassVar[type[Message] | None] = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "TYPE" in cls.__dict__:
            if cls.TYPE in MESSAGE_TYPES:
                raise TypeError(f"Message type 0x{cls.TYPE:02X} is declared twice.")
            MESSAGE_TYPES[cls.TYPE] = cls

    def _values(self) -> tuple[Any, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    @classmethod
    def _from_values(cls: type[_M], values: tuple[Any, ...]) -> _M:
        return cls(*values)

    def pack(self) -> bytes:
        """The payload bytes of this message."""
        try:
            return self.LAYOUT.pack(*self._values())
        except (struct.error, OverflowError, TypeError) as exc:
            raise OutOfRangeError(f"{type(self).__name__} field does not fit its wire type: {exc}.") from None

    @classmethod
    def _need(cls, payload: bytes, size: int) -> None:
        if len(payload) < size:
            raise BadLengthError(f"{cls.__name__} payload is {len(payload)} bytes; it needs at least {size}.")

    @classmethod
    def unpack(cls: type[_M], payload: bytes) -> _M:
        """Build the message from payload bytes (extra trailing bytes are ignored)."""
        payload = bytes(payload)
        cls._need(payload, cls.LAYOUT.size)
        return cls._from_values(cls.LAYOUT.unpack_from(payload))


def message_class(msg_type: int) -> type[Message]:
    """The class registered for a type byte; raises UnknownTypeError."""
    try:
        return MESSAGE_TYPES[msg_type]
    except KeyError:
        raise UnknownTypeError(f"Message type 0x{msg_type:02X} is not part of protocol version {VERSION}.") from None


def decode_message(frame: Frame) -> Message:
    """Turn a decoded Frame into its message object; raises a ProtocolError subclass on bad content."""
    if frame.version != VERSION:
        raise UnsupportedVersionError(f"Frame has protocol version {frame.version}; this host speaks {VERSION}.")
    return message_class(frame.type).unpack(frame.payload)


def encode_message(msg: Message, seq: int) -> bytes:
    """The wire bytes (COBS + delimiter) of `msg` sent with sequence number `seq`."""
    return encode_frame(msg.TYPE, seq, msg.pack())


# --- replies (declared first so requests can name them) -------------------------------------------------


@dataclass(frozen=True)
class Ack(Message):
    """The request `request_type` with sequence number `request_seq` was carried out."""

    TYPE: ClassVar[int] = 0x80
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<BB")
    request_seq: int
    request_type: int


@dataclass(frozen=True)
class Nak(Message):
    """The request was refused; `error_code` says why (an ErrorCode, or an int from a newer revision)."""

    TYPE: ClassVar[int] = 0x8F
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<BBB")
    request_seq: int
    request_type: int
    error_code: int

    @classmethod
    def _from_values(cls, values: tuple[Any, ...]) -> Nak:
        seq, msg_type, code = values
        return cls(seq, msg_type, _enum_or_int(ErrorCode, code))


@dataclass(frozen=True)
class Identity(Message):
    """The board's answer to IDENTIFY: versions, capabilities, rates, scales to SI, unique id and name."""

    TYPE: ClassVar[int] = 0x81
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<BBBBIBHHHfff8sB")  # name bytes follow
    MAX_NAME = 32
    protocol_version: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    capabilities: Capability
    sensors: Sensor
    accel_rate_hz: int
    gyro_rate_hz: int
    mag_rate_hz: int
    accel_scale: float  # m/s^2 per count
    gyro_scale: float  # rad/s per count
    mag_scale: float  # µT per count
    unique_id: bytes  # 8 bytes
    name: str

    def pack(self) -> bytes:
        name = self.name.encode("utf-8")
        if len(name) > self.MAX_NAME:
            raise OutOfRangeError(f"Identity name is {len(name)} UTF-8 bytes; the maximum is {self.MAX_NAME}.")
        if len(bytes(self.unique_id)) != 8:
            raise OutOfRangeError(f"Identity unique_id must be 8 bytes, got {len(bytes(self.unique_id))}.")
        values = self._values()[:-1] + (len(name),)
        try:
            return self.LAYOUT.pack(*values) + name
        except (struct.error, OverflowError, TypeError) as exc:
            raise OutOfRangeError(f"Identity field does not fit its wire type: {exc}.") from None

    @classmethod
    def unpack(cls, payload: bytes) -> Identity:
        payload = bytes(payload)
        cls._need(payload, cls.LAYOUT.size)
        values = cls.LAYOUT.unpack_from(payload)
        name_len = values[-1]
        if name_len > cls.MAX_NAME:
            raise OutOfRangeError(f"Identity name_len is {name_len}; the maximum is {cls.MAX_NAME}.")
        cls._need(payload, cls.LAYOUT.size + name_len)
        name = payload[cls.LAYOUT.size:cls.LAYOUT.size + name_len].decode("utf-8", errors="replace")
        v = list(values[:-1])
        v[4], v[5] = Capability(v[4]), Sensor(v[5])
        return cls._from_values((*v, name))


@dataclass(frozen=True)
class Sample(Message):
    """One IMU sample in raw counts, body FRD axes (SI = count * scale from IDENTITY).

    The payload is 27 bytes: the fields below (25 bytes) then a reserved u16 sent as 0. Receivers need
    only the first 25 bytes (see SPEC.md, SAMPLE).
    """

    TYPE: ClassVar[int] = 0x82
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<IHB9hH")  # last H: reserved, 0
    FIELDS_SIZE: ClassVar[int] = 25
    timestamp_us: int
    sample_counter: int
    flags: int
    accel: tuple
    gyro: tuple
    mag: tuple

    def __post_init__(self) -> None:
        for name in ("accel", "gyro", "mag"):
            value = tuple(getattr(self, name))
            if len(value) != 3:
                raise OutOfRangeError(f"Sample {name} needs 3 values, got {len(value)}.")
            object.__setattr__(self, name, value)

    @property
    def no_new_mag(self) -> bool:
        """True when the mag fields repeat the previous reading and must be ignored."""
        return bool(self.flags & SampleFlag.NO_NEW_MAG)

    def _values(self) -> tuple[Any, ...]:
        return (self.timestamp_us, self.sample_counter, self.flags, *self.accel, *self.gyro, *self.mag, 0)

    @classmethod
    def unpack(cls, payload: bytes) -> Sample:
        payload = bytes(payload)
        cls._need(payload, cls.FIELDS_SIZE)
        v = cls.LAYOUT.unpack_from(payload.ljust(cls.LAYOUT.size, b"\x00"))
        return cls(v[0], v[1], v[2], v[3:6], v[6:9], v[9:12])


@dataclass(frozen=True)
class Cal(Message):
    """A calibration record the host asked for with GET_CAL (`which` echoes the request)."""

    TYPE: ClassVar[int] = 0x84
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<BB")  # the 92-byte record follows
    request_seq: int
    which: CalWhich
    record: CalibrationRecord

    def pack(self) -> bytes:
        try:
            head = self.LAYOUT.pack(self.request_seq, self.which)
        except struct.error as exc:
            raise OutOfRangeError(f"Cal field does not fit its wire type: {exc}.") from None
        return head + self.record.pack()

    @classmethod
    def unpack(cls, payload: bytes) -> Cal:
        payload = bytes(payload)
        cls._need(payload, cls.LAYOUT.size + RECORD_SIZE)
        seq, which = cls.LAYOUT.unpack_from(payload)
        if which not in CalWhich.__members__.values():
            raise OutOfRangeError(f"Cal which is {which}; it must be 0 (active), 1 (staged) or 2 (stored).")
        record = CalibrationRecord.unpack(payload[2:2 + RECORD_SIZE], validate=False)
        return cls(seq, CalWhich(which), record)


@dataclass(frozen=True)
class Log(Message):
    """A line of text from the firmware; invalid UTF-8 shows as U+FFFD rather than failing."""

    TYPE: ClassVar[int] = 0x90
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<B")  # UTF-8 text follows
    MAX_TEXT = 244
    level: int
    text: str

    def pack(self) -> bytes:
        text = self.text.encode("utf-8")
        if len(text) > self.MAX_TEXT:
            raise OutOfRangeError(f"Log text is {len(text)} UTF-8 bytes; the maximum is {self.MAX_TEXT}.")
        try:
            return self.LAYOUT.pack(self.level) + text
        except struct.error as exc:
            raise OutOfRangeError(f"Log level does not fit its wire type: {exc}.") from None

    @classmethod
    def unpack(cls, payload: bytes) -> Log:
        payload = bytes(payload)
        cls._need(payload, 1)
        return cls(_enum_or_int(LogLevel, payload[0]), payload[1:].decode("utf-8", errors="replace"))


# --- requests --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Identify(Message):
    """Ask the board who it is; carries the protocol version range the host speaks."""

    TYPE: ClassVar[int] = 0x01
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<BB")
    REPLY: ClassVar[type] = Identity
    host_min_version: int = VERSION
    host_max_version: int = VERSION


@dataclass(frozen=True)
class StreamStart(Message):
    """Start SAMPLE streaming at `rate_hz` (0 = the board's native rate)."""

    TYPE: ClassVar[int] = 0x02
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<H")
    REPLY: ClassVar[type] = Ack
    rate_hz: int = 0


@dataclass(frozen=True)
class StreamStop(Message):
    TYPE: ClassVar[int] = 0x03
    REPLY: ClassVar[type] = Ack


@dataclass(frozen=True)
class GetCal(Message):
    """Ask for the active, staged or stored calibration record."""

    TYPE: ClassVar[int] = 0x04
    LAYOUT: ClassVar[struct.Struct] = struct.Struct("<B")
    REPLY: ClassVar[type] = Cal
    which: CalWhich = CalWhich.ACTIVE

    @classmethod
    def _from_values(cls, values: tuple[Any, ...]) -> GetCal:
        (which,) = values
        if which not in CalWhich.__members__.values():
            raise OutOfRangeError(f"GetCal which is {which}; it must be 0 (active), 1 (staged) or 2 (stored).")
        return cls(CalWhich(which))


@dataclass(frozen=True)
class SetCal(Message):
    """Stage a calibration record on the board. The payload is exactly the 92-byte record."""

    TYPE: ClassVar[int] = 0x05
    REPLY: ClassVar[type] = Ack
    record: CalibrationRecord

    def pack(self) -> bytes:
        return self.record.pack()

    @classmethod
    def unpack(cls, payload: bytes) -> SetCal:
        """Length and CRC are checked here (BAD_LENGTH / BAD_CRC); call record.validate() for ranges."""
        return cls(CalibrationRecord.unpack(payload, validate=False))


@dataclass(frozen=True)
class Commit(Message):
    TYPE: ClassVar[int] = 0x06
    REPLY: ClassVar[type] = Ack


@dataclass(frozen=True)
class Revert(Message):
    TYPE: ClassVar[int] = 0x07
    REPLY: ClassVar[type] = Ack


@dataclass(frozen=True)
class FactoryReset(Message):
    TYPE: ClassVar[int] = 0x08
    REPLY: ClassVar[type] = Ack
