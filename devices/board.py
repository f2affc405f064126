"""The board interface every driver implements (protocol boards, MotionCal sketches, I2C chips, the simulator),
and the backend interface through which an address scheme opens and lists boards.

The application asks for a board by address and uses only this interface, so a guided calibration works the same
over serial, HID, I2C and `sim://`. As in python-can's BusABC, the public methods live here once (closing twice,
stopping a stream before closing, finishing a capture, checking a calibration selector) and call the small
`_`-methods each driver implements.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Protocol

from firmware_protocol.record import CalibrationRecord

from devices.capabilities import Capability
from devices.errors import DeviceError

__all__ = ["Backend", "Board", "BoardInfo", "CaptureSink", "Capability", "Detected", "Found", "Sample"]


CALIBRATION_SELECTORS = ("active", "staged", "stored")


@dataclass
class BoardInfo:
    """What a board says about itself (the protocol's IDENTITY, or what a driver knows of a chip)."""

    name: str
    kind: str                      # "magcal-protocol", "motioncal", "i2c", "simulated", "ardupilot"
    firmware: str = ""
    protocol_version: int | None = None
    uid: str = ""
    sensors: tuple[str, ...] = ("accel", "gyro", "mag")
    rates_hz: dict[str, float] = field(default_factory=dict)
    can_store: bool = False        # a commit persists the calibration across power cycles
    capabilities: tuple[Capability, ...] = ()
    storage: str = ""              # where a committed calibration is kept, when the driver knows more than can_store


@dataclass
class Sample:
    """One IMU reading in SI units and the body frame (FRD). `mag` is None when there is no new magnetometer value."""

    t: float                       # seconds, monotonic (device clock, unwrapped), starting near 0
    accel: tuple[float, float, float]   # m/s², specific force
    gyro: tuple[float, float, float]    # rad/s
    mag: tuple[float, float, float] | None  # µT


class CaptureSink(Protocol):
    """What records a board's traffic for replay:// (devices.replay.CaptureWriter); finished when the board closes."""

    def close(self) -> None: ...


class Board(abc.ABC):
    """A connected board. Drivers raise devices.errors.DeviceError subclasses, never bare OSError.

    A driver implements identify, the calibration calls, and the `_`-methods: `_start_stream`, `_stop_stream`,
    `_read_samples`, `_get_calibration` (given a checked selector) and `_close` (release the transport; called once).
    """

    info: BoardInfo
    capture_writer: CaptureSink | None = None
    _streaming: bool = False
    _closed: bool = False

    @abc.abstractmethod
    def identify(self) -> BoardInfo:
        """Ask the board who it is (also done on open)."""

    # --- streaming ----------------------------------------------------------------------------------------

    def start_stream(self, rate_hz: float | None = None) -> None:
        """Start sending samples (native rate when None)."""
        self._start_stream(rate_hz)
        self._streaming = True

    def stop_stream(self) -> None:
        """Stop sending samples."""
        try:
            self._stop_stream()
        finally:
            self._streaming = False

    def read_samples(self, timeout: float = 0.5) -> list[Sample]:
        """Samples received since the last call; waits up to `timeout` for at least one. Raises DeviceDisconnected."""
        return self._read_samples(max(0.0, float(timeout)))

    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def dropped_samples(self) -> int:
        """Samples lost in transit so far (sequence/counter gaps); 0 where the transport cannot tell."""
        return 0

    @abc.abstractmethod
    def _start_stream(self, rate_hz: float | None) -> None: ...

    @abc.abstractmethod
    def _stop_stream(self) -> None: ...

    @abc.abstractmethod
    def _read_samples(self, timeout: float) -> list[Sample]: ...

    # --- calibration --------------------------------------------------------------------------------------

    def get_calibration(self, which: str = "active") -> CalibrationRecord | None:
        """The calibration the board holds: "active" (in force), "staged" or "stored"; None when it has none."""
        if which not in CALIBRATION_SELECTORS:
            raise DeviceError(f"A calibration selector is active, staged or stored, not {which!r}.")
        return self._get_calibration(which)

    @abc.abstractmethod
    def _get_calibration(self, which: str) -> CalibrationRecord | None: ...

    @abc.abstractmethod
    def set_calibration(self, record: CalibrationRecord) -> None:
        """Stage a calibration in the board's RAM (not yet persistent)."""

    @abc.abstractmethod
    def commit(self) -> None:
        """Persist the staged calibration (power-safe on boards that can store)."""

    @abc.abstractmethod
    def revert(self) -> None:
        """Drop the staged calibration; the stored one stays in force."""

    def factory_reset(self) -> None:
        raise DeviceError(f"{self.info.name} has no factory reset.")

    # --- capture and closing ------------------------------------------------------------------------------

    def attach_capture(self, writer: CaptureSink) -> None:
        """Keep `writer` (already tapping the transport) to finish it when the board closes."""
        self.capture_writer = writer

    def close(self) -> None:
        """Stop a running stream, release the transport and finish a capture. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._streaming:
                try:
                    self.stop_stream()
                except DeviceError:
                    pass  # the link may be gone already: closing must still release it
            self._close()
        finally:
            if self.capture_writer is not None:
                self.capture_writer.close()

    @abc.abstractmethod
    def _close(self) -> None: ...

    def __enter__(self) -> Board:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


# --- backends: what an address scheme opens and lists ---------------------------------------------------------


@dataclass
class Found:
    """Something plugged in that a backend can open."""

    kind: str                 # "serial", "hid", "i2c", or a third-party backend's scheme
    address: str              # what to pass to magcal (a device address)
    description: str = ""
    vid_pid: str = ""         # "16c0:0483"
    serial_number: str = ""
    known_board: str = ""
    details: list[str] = field(default_factory=list)  # i2c: the chips that answered

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Detected:
    """A backend's findings, and a note saying why the list may be incomplete ("" when it is not)."""

    found: list[Found] = field(default_factory=list)
    note: str = ""


Converter = Callable[[str], Any]


class Backend(abc.ABC):
    """One address scheme (`scheme://...`): its form, its options and how to open and list its boards.

    Backends are found through the `magcal.devices` entry-point group (devices.registry), so a package of its own
    can add a board: it declares `[project.entry-points."magcal.devices"] myboard = "mypackage.board:MyBackend"`.
    """

    scheme: ClassVar[str]
    form: ClassVar[str]                          # the address form, shown in errors
    options: ClassVar[Mapping[str, Converter]]   # each ?key=value option and what converts its text
    takes_target: ClassVar[bool] = True          # False: scheme://?options only (sim://)
    records_itself: ClassVar[bool] = False       # True: open() takes capture= and starts it where replay needs it

    @classmethod
    @abc.abstractmethod
    def open(cls, target: str, **options: Any) -> Board:
        """The board at `target` (the address after scheme://, without the options)."""

    @classmethod
    def detect_available(cls) -> Detected:
        """What is plugged in that this backend could open; reads only, never writes to a device."""
        return Detected()
