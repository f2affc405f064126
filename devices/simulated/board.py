"""The `sim://` board: an in-process board that speaks the magcal protocol, driven by the simulator's physics.

Nothing is shortcut: `ProtocolFirmware` is a board-side implementation of the protocol (it decodes the host's frames
with the codec, answers each request, encodes SAMPLE frames from the physics and keeps its calibration in a two-slot
in-memory "flash"), and the host talks to it through `MemoryTransport` with the ordinary `ProtocolBoard` driver.

Time is either virtual (every read hands out the next slice of samples at once: as fast as possible, deterministic)
or real (samples appear at the wall-clock rate). The virtual hand holds still unless scripted or prompted:
`board.hand.prompt("turn")` is what a guided calibration calls when it tells the user to turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode, ProtocolError
from firmware_protocol.framing import VERSION, FrameDecoder, encode_frame
from firmware_protocol.record import CalibrationRecord, RecordError
from firmware_protocol.storage import ERASED_SLOT, factory_reset_order, plan_commit, read_slots

from devices.board import Backend, Board, BoardInfo
from devices.clock import Clock, SystemClock, VirtualClock
from devices.drivers.protocol import ProtocolBoard
from devices.errors import DeviceError
from devices.simulated.hand import HandScript, Segment, Still, Tilt, Turn
from devices.simulated.simulate import BoardSimulator
from devices.transports.memory import MemoryTransport

# Full-scale ranges of a typical 9-axis IMU: accel +-8 g, gyro +-500 deg/s, mag 0.05 µT per count.
ACCEL_SCALE = 8 * 9.80665 / 32768.0
GYRO_SCALE = math.radians(500.0) / 32768.0
MAG_SCALE = 0.05
VIRTUAL_SLICE_S = 0.1  # virtual time handed out per read while streaming
HAND_LEAD_S = 0.5      # the hand's script runs this far ahead of board time: a prompt starts within half a second


# --- the board's motion ---------------------------------------------------------------------------------------


class VirtualHand:
    """The hand holding the simulated board: holds still unless a script or a prompt says otherwise.

    Prompts (what a guided calibration asks the user to do):
      hold_still            stop after the current motion and hold still
      turn(degrees=360, rate_dps=15)   one turn on the spot, clockwise for positive degrees
      tilt(roll=0, pitch=0, seconds=2) tilt to a roll and pitch and stay there
      level(seconds=2)      back to level
    A prompt starts within HAND_LEAD_S of board time, after any motion still in progress.
    """

    PROMPTS = ("hold_still", "turn", "tilt", "level")

    def __init__(self, script: HandScript, now, planned=()):
        self.script = script
        self._now = now                 # callable: board time in seconds
        self._queue = list(planned)     # segments waiting to be appended
        self.busy_until = 0.0           # end of the last prompted or scripted (non-idle) motion
        self.prompts: list[tuple[float, str]] = []  # (board time, action) of every prompt, for tests and logs

    @property
    def busy(self) -> bool:
        """True while a prompted or scripted motion has not finished at the board's current time."""
        return bool(self._queue) or self._now() < self.busy_until

    def prompt(self, action: str, **params) -> None:
        self.prompts.append((self._now(), action))
        if action == "hold_still":
            self._queue.clear()
        elif action == "turn":
            self._queue.append(Turn(float(params.get("degrees", 360.0)),
                                    mean_rate_dps=float(params.get("rate_dps", 15.0))))
        elif action == "tilt":
            self._queue.append(Tilt(float(params.get("roll", 0.0)), float(params.get("pitch", 0.0)),
                                    float(params.get("seconds", 2.0))))
        elif action == "level":
            self._queue.append(Tilt(0.0, 0.0, float(params.get("seconds", 2.0))))
        else:
            raise DeviceError(f"The simulated hand knows the prompts {', '.join(self.PROMPTS)}, not {action!r}.")

    def ensure(self, t: float) -> None:
        """Extend the script so it covers board time t plus the lead."""
        while self.script.duration_s < t + HAND_LEAD_S:
            if self._queue:
                _, _, end = self.script.append(self._queue.pop(0))
                self.busy_until = end
            else:
                self.script.append(Still(HAND_LEAD_S))


def parse_script(text: str) -> list[Segment]:
    """'still:3,turn:360:20,still:3,tilt:10:-5:2' -> hand segments (turn:DEG[:RATE], tilt:ROLL:PITCH[:S])."""
    segments: list[Segment] = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, *args = item.split(":")
        try:
            values = [float(a) for a in args]
            if name == "still" and len(values) == 1:
                segments.append(Still(values[0]))
            elif name == "turn" and len(values) in (1, 2):
                segments.append(Turn(values[0], mean_rate_dps=values[1] if len(values) > 1 else 15.0))
            elif name == "tilt" and len(values) in (2, 3):
                segments.append(Tilt(values[0], values[1], values[2] if len(values) > 2 else 2.0))
            else:
                raise ValueError
        except (ValueError, ArithmeticError):
            raise DeviceError(f"A sim:// script item is still:S, turn:DEG[:RATE] or tilt:ROLL:PITCH[:S], not "
                              f"{item!r}.") from None
    return segments


class SimulatedSource:
    """Rows of the simulator up to a board time, in SI units (mag NaN on rows without a new reading)."""

    def __init__(self, simulator: BoardSimulator, hand: VirtualHand):
        self.simulator = simulator
        self.hand = hand
        self.rate_hz = simulator.sensors.rate_hz
        self.mag_rate_hz = simulator.sensors.mag_rate_hz
        self.finite = False

    def next_time(self) -> float:
        return self.simulator.sensors.rows_done / self.rate_hz

    def read_until(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, accel, gyro, mag) arrays of the rows with time <= t."""
        self.hand.ensure(t)
        n = int(math.floor(t * self.rate_hz + 1e-9)) + 1 - self.simulator.sensors.rows_done
        cols = self.simulator.read(max(0, n))
        stack = lambda names: np.column_stack([cols[c] for c in names])  # noqa: E731
        return cols["t"], stack(("ax", "ay", "az")), stack(("gx", "gy", "gz")), stack(("mx", "my", "mz"))


class RecordingSource:
    """Rows of a recording (columns dict with t, ax.., mx.. as arrays), replayed from t = 0; finite."""

    def __init__(self, columns: dict):
        t = np.asarray(columns["t"], dtype=float)
        self._t = t - t[0]
        self._accel = np.column_stack([columns[c] for c in ("ax", "ay", "az")]).astype(float)
        self._gyro = np.column_stack([columns[c] for c in ("gx", "gy", "gz")]).astype(float)
        self._mag = np.column_stack([columns[c] for c in ("mx", "my", "mz")]).astype(float)
        self._next = 0
        self.rate_hz = float(1.0 / np.median(np.diff(self._t))) if t.size > 1 else 100.0
        self.mag_rate_hz = self.rate_hz
        self.finite = True

    def next_time(self) -> float:
        return float(self._t[self._next]) if self._next < self._t.size else math.inf

    def read_until(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        end = int(np.searchsorted(self._t, t + 1e-9, side="right"))
        rows = slice(self._next, max(self._next, end))
        self._next = max(self._next, end)
        return self._t[rows], self._accel[rows], self._gyro[rows], self._mag[rows]


# --- the firmware -----------------------------------------------------------------------------------------------


@dataclass
class FirmwareIdentity:
    name: str = "magcal sim"
    fw_version: tuple[int, int, int] = (1, 0, 0)
    capabilities: int = m.Capability.CAN_STREAM | m.Capability.CAN_STORE | m.Capability.FACTORY_RESET
    unique_id: bytes = b"SIMBOARD"
    accel_scale: float = ACCEL_SCALE
    gyro_scale: float = GYRO_SCALE
    mag_scale: float = MAG_SCALE


class PowerCut(Exception):
    """The simulated board lost power in the middle of a flash step (see ProtocolFirmware.power_cut_at)."""


class ProtocolFirmware:
    """Board side of the magcal protocol over a sample source; the endpoint of a MemoryTransport.

    `flash` is a list of two bytearrays (the two slots); pass the same list to a new firmware to "power-cycle".
    `power_cut_at` = n makes the n-th flash step from now (an erase or a write of one slot) stop half done and
    raise PowerCut, as a power cut would; tests then boot a new firmware on the same `flash`.
    `drop_every` > 0 leaves out every n-th SAMPLE frame (its counter still advances), to exercise gap counting.
    `t0_us` starts the device clock there (near 2**32 to exercise the wrap).
    """

    def __init__(self, source, clock=None, identity: FirmwareIdentity | None = None, flash=None,
                 drop_every: int = 0, t0_us: int = 0, power_cut_at: int | None = None):
        self.source = source
        self.power_cut_at = power_cut_at
        self.flash_steps = 0
        self.clock: Clock = clock or VirtualClock()
        self._epoch = self.clock.monotonic()   # the board's time starts at its power-up
        self.identity = identity or FirmwareIdentity()
        self.flash = flash if flash is not None else [bytearray(ERASED_SLOT), bytearray(ERASED_SLOT)]
        self.drop_every = int(drop_every)
        self.t0_us = int(t0_us)
        self.decoder = FrameDecoder()
        self.streaming = False
        self.staged: CalibrationRecord | None = None
        self.active = self._boot_record()
        self.requests: list[tuple[int, int]] = []  # (type, seq) of every request handled, for tests
        self._out = bytearray()
        self._tx_seq = 0
        self._sample_counter = 0
        self._last_mag_counts = (0, 0, 0)
        scales = (self.identity.accel_scale, self.identity.gyro_scale, self.identity.mag_scale)
        self._inv_scales = 1.0 / np.repeat(scales, 3)

    # storage
    def _boot_record(self) -> CalibrationRecord:
        record, _slot, _gen = read_slots(bytes(self.flash[0]), bytes(self.flash[1]))
        return record or CalibrationRecord.identity()

    def stored_record(self) -> CalibrationRecord | None:
        return read_slots(bytes(self.flash[0]), bytes(self.flash[1]))[0]

    def _flash_step(self, index: int, data: bytes) -> None:
        """Erase (data = ERASED_SLOT) or write one slot: every flash change goes through here."""
        self.flash_steps += 1
        if self.power_cut_at is not None and self.flash_steps == self.power_cut_at:
            half = len(data) // 2
            self.flash[index][:half] = data[:half]
            raise PowerCut(f"power cut during flash step {self.flash_steps}")
        self.flash[index][:] = data

    # endpoint interface
    def receive(self, data: bytes) -> None:
        for frame in self.decoder.feed(data):
            self.requests.append((frame.type, frame.seq))
            self._out += self._handle(frame)

    def transmit(self, timeout: float) -> bytes:
        if not self._out:
            self._advance(timeout)
        data, self._out = bytes(self._out), bytearray()
        return data

    # time and samples
    def elapsed(self) -> float:
        """Board time: seconds since power-up."""
        return self.clock.monotonic() - self._epoch

    def _advance(self, timeout: float) -> None:
        clock = self.clock
        if clock.virtual:
            step = min(max(timeout, 0.0), VIRTUAL_SLICE_S) if self.streaming else max(timeout, 0.0)
            if step <= 0:
                return
            if self.streaming:
                step = max(step, 1.0 / self.source.rate_hz)
            clock.sleep(step)
            self._produce(self.elapsed())
            return
        self._produce(self.elapsed())
        if self._out or timeout <= 0:
            return
        wait = min(self.source.next_time() - self.elapsed(), timeout)
        if wait > 0 and math.isfinite(wait):
            clock.sleep(wait)
        elif not math.isfinite(wait):
            clock.sleep(timeout)
        self._produce(self.elapsed())

    def _produce(self, now: float) -> None:
        t, accel, gyro, mag = self.source.read_until(now)
        if not self.streaming or t.size == 0:
            return
        counts = np.clip(np.rint(np.column_stack([accel, gyro, np.nan_to_num(mag)]) * self._inv_scales),
                         -32768, 32767).astype(np.int64).tolist()
        no_mag = np.isnan(mag[:, 0]).tolist()
        stamps = ((np.rint(t * 1e6).astype(np.int64) + self.t0_us) & 0xFFFFFFFF).tolist()
        out = self._out
        for i, row in enumerate(counts):
            if no_mag[i]:
                mag_counts, flags = self._last_mag_counts, int(m.SampleFlag.NO_NEW_MAG)
            else:
                mag_counts, flags = (row[6], row[7], row[8]), 0
                self._last_mag_counts = mag_counts
            counter = self._sample_counter
            self._sample_counter = (counter + 1) & 0xFFFF
            sample = m.Sample(stamps[i], counter, int(flags), row[0:3], row[3:6], mag_counts)
            frame = self._frame(m.Sample.TYPE, sample.pack())
            if self.drop_every and (counter + 1) % self.drop_every == 0:
                continue  # sent, but lost on the wire: its sequence number and counter leave a gap
            out += frame

    # requests
    def _frame(self, msg_type: int, payload: bytes) -> bytes:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFF
        return encode_frame(msg_type, seq, payload)

    def _ack(self, frame) -> bytes:
        return self._frame(m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())

    def _nak(self, frame, code) -> bytes:
        return self._frame(m.Nak.TYPE, m.Nak(frame.seq, frame.type, int(code)).pack())

    def _handle(self, frame) -> bytes:
        if frame.version != VERSION:
            return self._nak(frame, ErrorCode.UNSUPPORTED_VERSION)
        try:
            msg = m.decode_message(frame)
        except RecordError as exc:
            return self._nak(frame, exc.error_code)
        except ProtocolError as exc:
            return self._nak(frame, exc.error_code or ErrorCode.BAD_LENGTH)
        handler = self.HANDLERS.get(type(msg))
        if handler is None:  # a reply type sent to the board
            return self._nak(frame, ErrorCode.UNKNOWN_TYPE)
        return getattr(self, handler)(frame, msg)  # by name, so a test can stand in for one handler

    def _on_identify(self, frame, msg) -> bytes:
        ident = self.identity
        rate = int(round(self.source.rate_hz))
        identity = m.Identity(
            VERSION, *ident.fw_version, m.Capability(ident.capabilities), m.Sensor(7), rate, rate,
            int(round(self.source.mag_rate_hz)), ident.accel_scale, ident.gyro_scale, ident.mag_scale,
            bytes(ident.unique_id[:8]).ljust(8, b"\0"), ident.name,
        )
        return self._frame(m.Identity.TYPE, identity.pack())

    def _on_streamstart(self, frame, msg) -> bytes:
        if not self.identity.capabilities & m.Capability.CAN_STREAM:
            return self._nak(frame, ErrorCode.UNKNOWN_TYPE)  # SPEC.md §6: a capability not announced is not there
        self.streaming = True
        return self._ack(frame)

    def _on_streamstop(self, frame, msg) -> bytes:
        self.streaming = False
        return self._ack(frame)

    def _on_getcal(self, frame, msg) -> bytes:
        if msg.which == m.CalWhich.ACTIVE:
            record: CalibrationRecord | None = self.active
        elif msg.which == m.CalWhich.STAGED:
            record = self.staged
        else:
            record = self.stored_record()
        if record is None:
            return self._nak(frame, ErrorCode.NOTHING_STAGED)
        return self._frame(m.Cal.TYPE, m.Cal(frame.seq, msg.which, record).pack())

    def _on_setcal(self, frame, msg) -> bytes:
        try:
            msg.record.validate()
        except RecordError as exc:
            return self._nak(frame, exc.error_code)
        self.staged = msg.record
        return self._ack(frame)

    def _on_commit(self, frame, msg) -> bytes:
        if self.staged is None:
            return self._nak(frame, ErrorCode.NOTHING_STAGED)
        if not self.identity.capabilities & m.Capability.CAN_STORE:
            return self._nak(frame, ErrorCode.STORAGE_FAILURE)
        try:
            index, slot = plan_commit(bytes(self.flash[0]), bytes(self.flash[1]), self.staged)
        except ProtocolError:
            return self._nak(frame, ErrorCode.STORAGE_FAILURE)
        self._flash_step(index, ERASED_SLOT)  # erase, then write: a power cut leaves the other slot
        self._flash_step(index, slot)
        self.active, self.staged = self.staged, None
        return self._ack(frame)

    def _on_revert(self, frame, msg) -> bytes:
        self.staged = None
        self.active = self._boot_record()
        return self._ack(frame)

    def _on_factoryreset(self, frame, msg) -> bytes:
        if not self.identity.capabilities & m.Capability.FACTORY_RESET:
            return self._nak(frame, ErrorCode.UNKNOWN_TYPE)
        # SPEC.md §11: the slot not in force first, so a power cut in between never brings back an older record.
        for index in factory_reset_order(bytes(self.flash[0]), bytes(self.flash[1])):
            self._flash_step(index, ERASED_SLOT)
        self.staged = None
        self.active = CalibrationRecord.identity()
        return self._ack(frame)

    HANDLERS = {m.Identify: "_on_identify", m.StreamStart: "_on_streamstart", m.StreamStop: "_on_streamstop",
                m.GetCal: "_on_getcal", m.SetCal: "_on_setcal", m.Commit: "_on_commit", m.Revert: "_on_revert",
                m.FactoryReset: "_on_factoryreset"}


# --- the board --------------------------------------------------------------------------------------------------


class SimulatedBoard(ProtocolBoard):
    """`sim://`: the simulator's physics behind real protocol frames.

    Options: place (A/B/C), seed, rate (Hz), mag_rate (Hz), time ("virtual" or "real"), script (see parse_script),
    distortion (scale of the place's distortions), heading (start, degrees), drop_every, t0_us, flash (two slots).
    """

    firmware: ProtocolFirmware

    def __init__(self, place: str = "A", seed: int = 0, rate: float = 100.0, mag_rate: float | None = None,
                 time: str = "virtual", script: str | list = "", distortion: float = 1.0,
                 heading: float | None = None, drop_every: int = 0, t0_us: int = 0, flash=None, **driver_options):
        if time not in ("virtual", "real"):
            raise DeviceError(f"sim:// time must be virtual or real, not {time!r}.")
        try:
            self.simulator = BoardSimulator(place, seed=int(seed), rate_hz=float(rate), mag_rate_hz=mag_rate,
                                            distortion_scale=float(distortion), start_heading_deg=heading)
        except ValueError as exc:  # SimulationError is a ValueError
            raise DeviceError(f"sim:// cannot simulate that board: {exc}") from None
        clock = VirtualClock() if time == "virtual" else SystemClock()
        planned = parse_script(script) if isinstance(script, str) else list(script)
        self.hand = VirtualHand(self.simulator.script, lambda: self.firmware.elapsed(), planned)
        source = SimulatedSource(self.simulator, self.hand)
        identity = FirmwareIdentity(unique_id=f"SIM{int(seed) & 0xFFFFF:05d}".encode()[:8])
        self.firmware = ProtocolFirmware(source, clock, identity, flash=flash, drop_every=drop_every, t0_us=t0_us)
        self.place = self.simulator.sensors.place.name
        query = f"place={self.place}&seed={int(seed)}"
        super().__init__(MemoryTransport(self.firmware, name=f"sim://?{query}"), **driver_options)
        self.info.kind = "simulated"

    def identify(self) -> BoardInfo:
        info = super().identify()
        info.kind = "simulated"
        return info

    @property
    def true_calibration(self) -> Any:
        """The place's true calibration (hard iron µT, soft iron), in the project convention."""
        return self.simulator.sensors.true_calibration

    def metadata(self) -> dict:
        """The simulator's metadata (place, seed, true hard/soft iron, segments), for a recording's header."""
        return self.simulator.metadata()


def open_sim_board(**options: Any) -> SimulatedBoard:
    return SimulatedBoard(**options)


class SimBackend(Backend):
    """sim://?options: the simulated board."""

    scheme = "sim"
    form = "sim://[?place=A|B|C&seed=N&rate=HZ&mag_rate=HZ&time=virtual|real&script=still:3,turn:360]"
    options = {"place": str, "seed": int, "rate": float, "mag_rate": float, "time": str, "script": str,
               "distortion": float, "heading": float, "drop_every": int, "t0_us": int}
    takes_target = False

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_sim_board(**options)
