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
from dataclasses import asdict, dataclass, field, replace
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from firmware_protocol.record import CalibrationRecord

from devices.capabilities import Capability
from devices.errors import DeviceError

if TYPE_CHECKING:
    import numpy as np  # at run time imported where a mount is turned: listing boards (`magcal devices`) needs none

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

    A driver implements identify, commit, revert and the `_`-methods: `_start_stream`, `_stop_stream`,
    `_read_samples`, `_get_calibration` (given a checked selector), `_set_calibration` and `_close` (release the
    transport; called once).

    Every feature the application uses is declared here with its default, so the application never probes a board
    for attributes nor compares its kind: the identity and capabilities (`info`, `has`), the calibration slots and
    limits (`calibration_slots`, `echo_decimals`), the IMU offsets (`imu_offsets`, `set_imu_offsets`), the axes
    (`axis_map`, `mount`, `set_mount`), what a vehicle keeps beside the record (`compass_parameters`,
    `backup_state`, `restore_parameters`) and what a simulator knows (`metadata`, `hand`).

    The mount (a quarter-turn the session finds from gravity: level body = mount @ the board's body) is applied
    here, once, for every board: samples are turned as they are handed out, and calibrations read and written are
    turned between the two frames (h' = R h, S' = R S R^T), so a board lying face down calibrates like one face up.
    """

    info: BoardInfo
    capture_writer: CaptureSink | None = None
    _streaming: bool = False
    _closed: bool = False
    _mount: np.ndarray | None = None
    hand: Any = None                          # the simulated board's virtual hand (None for real boards)
    echo_decimals: tuple[int, int] | None = None   # a board that echoes its calibration as text: its decimals

    # --- identity and capabilities --------------------------------------------------------------------------

    def has(self, capability: Capability) -> bool:
        return capability in self.info.capabilities

    def calibration_slots(self) -> tuple[str, ...]:
        """The calibrations the board tells apart: one that stores on receipt has only the one in force."""
        return ("active",) if self.has(Capability.NO_STAGING) else CALIBRATION_SELECTORS

    def metadata(self) -> dict[str, Any]:
        """What the board knows of itself beyond its identity (the simulated board: its true calibration)."""
        return {}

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
        samples = self._read_samples(max(0.0, float(timeout)))
        if self._mount is None or not samples:
            return samples
        import numpy as np

        r = self._mount
        turn = np.array([(*s.accel, *s.gyro) for s in samples], dtype=float).reshape(-1, 2, 3) @ r.T
        out = []
        for s, (a, g) in zip(samples, turn.tolist()):
            m = None if s.mag is None else tuple((r @ np.asarray(s.mag, dtype=float)).tolist())
            out.append(Sample(s.t, (a[0], a[1], a[2]), (g[0], g[1], g[2]), m))
        return out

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
        """The calibration the board holds: "active" (in force), "staged" or "stored"; None when it has none.
        In the mounted body frame (see set_mount)."""
        if which not in CALIBRATION_SELECTORS:
            raise DeviceError(f"A calibration selector is active, staged or stored, not {which!r}.")
        record = self._get_calibration(which)
        return record if record is None or self._mount is None else _turned(record, self._mount)

    @abc.abstractmethod
    def _get_calibration(self, which: str) -> CalibrationRecord | None: ...

    def set_calibration(self, record: CalibrationRecord) -> None:
        """Stage a calibration in the board's RAM (not yet persistent); given in the mounted body frame."""
        self._set_calibration(record if self._mount is None else _turned(record, self._mount.T))

    def _set_calibration(self, record: CalibrationRecord) -> None:
        raise DeviceError(f"{self.info.name} cannot take a calibration.")

    # --- IMU offsets ----------------------------------------------------------------------------------------

    def imu_offsets(self) -> dict[str, Any] | None:
        """The accelerometer and gyro offsets the board keeps beside the magnetometer calibration, as it keeps
        them ({"accel", "gyro", "accel_unit", "gyro_unit", "axes"}), or None when it keeps none."""
        return None

    def set_imu_offsets(self, accel: Any = None, gyro: Any = None) -> bool:
        """Measured accelerometer (m/s²) and gyro (rad/s) zero offsets in the (mounted) body frame, for the board
        to keep with the next calibration written; None keeps what it holds. False: the board keeps none."""
        import numpy as np

        back = None if self._mount is None else self._mount.T

        def turn(v: Any) -> Any:
            return v if v is None or back is None else back @ np.asarray(v, dtype=float).reshape(3)
        return self._set_imu_offsets(turn(accel), turn(gyro))

    def _set_imu_offsets(self, accel: Any, gyro: Any) -> bool:
        return False

    # --- axes -----------------------------------------------------------------------------------------------

    @property
    def mount(self) -> np.ndarray:
        """The quarter-turn applied to everything the board gives and takes (identity until set_mount)."""
        import numpy as np

        return np.eye(3) if self._mount is None else self._mount.copy()

    def set_mount(self, rotation: Any) -> None:
        """Turn the body frame by a quarter-turn map (level body = rotation @ the body so far). Samples handed
        out from now on, and calibrations read and written, are in the new frame."""
        import numpy as np

        r = np.asarray(rotation, dtype=float).reshape(3, 3)
        if not (np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)):
            raise DeviceError("A mount is a rotation (a proper orthogonal 3x3 matrix).")
        self._mount = r @ self.mount

    def _chip_axis_map(self) -> np.ndarray | None:
        """body = map @ chip for the IMU, as the driver's profile (the axes= option) has it; None when unknown."""
        return None

    @property
    def axis_map(self) -> np.ndarray | None:
        """body = axis_map @ chip for the accelerometer and gyro: the profile's map, then the mount; None when the
        driver does not know its chip axes."""
        chip = self._chip_axis_map()
        return None if chip is None else self.mount @ chip

    # --- what a vehicle keeps beside the record -------------------------------------------------------------

    def compass_parameters(self) -> dict[str, float] | None:
        """The board's own calibration parameters by name (a vehicle's COMPASS_* set), None when it has none."""
        return None

    def backup_state(self) -> dict[str, Any]:
        """What a backup keeps beside the record, to restore it exactly (a vehicle's COMPASS_* set)."""
        return {}

    @property
    def restores_parameters(self) -> bool:
        """True when restore_parameters puts back what backup_state saved."""
        return type(self).restore_parameters is not Board.restore_parameters

    def restore_parameters(self, saved: dict[str, Any]) -> list[str]:
        raise DeviceError(f"{self.info.name} keeps no parameters to restore.")

    def orientation_check(self) -> str | None:
        """After a turn: one sentence on how the magnetometer is mounted against the gyro, when the board can tell
        (a vehicle's COMPASS_ORIENT / CAL_MAGn_ROT, devices/mavlink/orientation.py); None where it cannot."""
        return None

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


def _turned(record: CalibrationRecord, r: np.ndarray) -> CalibrationRecord:
    """The record in a frame turned by r: corrected' = r corrected and raw' = r raw give h' = r h, S' = r S r^T.
    (Heading-deviation terms are kept as they are: they belong to the level heading, which the mount keeps.)"""
    import numpy as np

    hard = r @ np.asarray(record.hard_iron_uT, dtype=float)
    soft = r @ np.asarray(record.soft_iron, dtype=float).reshape(3, 3) @ r.T
    return replace(record, hard_iron_uT=tuple(float(v) for v in hard),
                   soft_iron=tuple(float(v) for v in soft.ravel()))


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
