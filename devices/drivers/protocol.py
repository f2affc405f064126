"""The magcal-protocol board driver (serial, HID and the in-process `sim://` board all use it).

Three objects, as in pymodbus: a framer (devices.drivers.framer) turns messages into frames on a byte transport; a
ProtocolClient (devices.drivers.protocol_client) runs request/reply transactions on it; ProtocolBoard, here, is
the Board on top: identity to BoardInfo, calibration read/stage/commit, and the sample stream in SI units. Replies
and samples share the stream, so the SAMPLE frames that arrive while a request waits for its reply are kept for
the next read_samples().
"""

from __future__ import annotations

import collections

import numpy as np

from firmware_protocol import messages as m
from firmware_protocol.framing import VERSION, FrameDecoder
from firmware_protocol.record import CalibrationRecord
from firmware_protocol.samples import SampleBlock, concatenate

from devices.board import Board, BoardInfo, Capability, Sample
from devices.drivers.framer import StreamFramer
from devices.drivers.pending import PendingReader
from devices.drivers.protocol_client import ProtocolClient
from devices.errors import BoardRejected, DeviceDisconnected, DeviceError
from devices.transports import Transport

HOST_MIN_VERSION = VERSION
HOST_MAX_VERSION = VERSION
WHICH = {"active": m.CalWhich.ACTIVE, "staged": m.CalWhich.STAGED, "stored": m.CalWhich.STORED}

_CAPABILITY_NAMES = {
    m.Capability.CAN_STREAM: Capability.STREAM,
    m.Capability.CAN_STORE: Capability.STORE,
    m.Capability.FACTORY_RESET: Capability.FACTORY_RESET,
    m.Capability.RATE_CONTROL: Capability.RATE_CONTROL,
    m.Capability.APPLIES_CAL: Capability.APPLIES_CALIBRATION,
}


def board_info_from_identity(identity: m.Identity) -> BoardInfo:
    caps = identity.capabilities
    sensors = tuple(name for bit, name in ((m.Sensor.ACCEL, "accel"), (m.Sensor.GYRO, "gyro"), (m.Sensor.MAG, "mag"))
                    if identity.sensors & bit)
    return BoardInfo(
        name=identity.name or "magcal board",
        kind="magcal-protocol",
        firmware=f"{identity.fw_major}.{identity.fw_minor}.{identity.fw_patch}",
        protocol_version=identity.protocol_version,
        uid=bytes(identity.unique_id).hex(),
        sensors=sensors,
        rates_hz={"accel": float(identity.accel_rate_hz), "gyro": float(identity.gyro_rate_hz),
                  "mag": float(identity.mag_rate_hz)},
        can_store=bool(caps & m.Capability.CAN_STORE),
        capabilities=tuple(name for bit, name in _CAPABILITY_NAMES.items() if caps & bit),
    )


class StreamClock:
    """Unwraps the u32 µs device clock and the u16 sample counter across blocks; counts counter gaps."""

    def __init__(self) -> None:
        self.first_us: int | None = None
        self._last_ts: int | None = None  # last raw u32 timestamp
        self._last_unwrapped = 0  # its unwrapped value
        self._last_counter: int | None = None
        self.lost = 0

    def times(self, timestamps_us: np.ndarray) -> np.ndarray:
        """Seconds since the first sample of the stream, for a block of raw u32 timestamps."""
        ts = timestamps_us.astype(np.int64)
        if ts.size == 0:
            return np.zeros(0)
        if self._last_ts is None:
            self.first_us = int(ts[0])
            self._last_ts = int(ts[0])
            self._last_unwrapped = int(ts[0])
        steps = np.diff(np.concatenate(([self._last_ts], ts))) & 0xFFFFFFFF  # a wrap is a small positive step
        unwrapped = self._last_unwrapped + np.cumsum(steps)
        self._last_ts = int(ts[-1])
        self._last_unwrapped = int(unwrapped[-1])
        return (unwrapped - self.first_us) / 1e6

    def count(self, counters: np.ndarray) -> int:
        """Add the samples missing according to the wrapping u16 counter; returns how many this block lost."""
        c = counters.astype(np.int64)
        if c.size == 0:
            return 0
        first = self._last_counter is None
        previous = c[:1] if first else np.array([self._last_counter])
        gaps = (np.diff(np.concatenate((previous, c))) - 1) & 0xFFFF
        if first:
            gaps = gaps[1:]  # the stream's first sample has no predecessor
        self._last_counter = int(c[-1])
        lost = int(gaps.sum())
        self.lost += lost
        return lost


class ProtocolBoard(PendingReader, Board):
    """A board that speaks the magcal protocol over any byte transport."""

    def __init__(self, transport: Transport, *, request_timeout: float = 0.2, retries: int = 3,
                 commit_timeout: float = 1.0, identify: bool = True):
        self.transport = transport
        self.framer = StreamFramer(transport)
        self.client = ProtocolClient(self.framer, timeout=request_timeout, retries=retries,
                                     on_samples=self._keep_samples)
        self.commit_timeout = commit_timeout
        self._pending: list[SampleBlock] = []
        self._clock = StreamClock()
        self._rejected = 0
        self._deferred_error: DeviceDisconnected | None = None
        self._streaming = False
        self.identity: m.Identity | None = None
        self.info = BoardInfo(name=transport.name, kind="magcal-protocol")
        self._scales = np.ones(9)
        if identify:
            self.identify()

    @property
    def name(self) -> str:
        return self.transport.name

    @property
    def decoder(self) -> FrameDecoder:
        """The frame decoder, whose counters describe the link."""
        return self.framer.decoder

    @property
    def logs(self) -> collections.deque[tuple[int, str]]:
        """(level, text) of the last LOG lines the firmware sent."""
        return self.client.logs

    @property
    def request_timeout(self) -> float:
        """Seconds each try of a request waits for its reply."""
        return self.client.timeout

    @request_timeout.setter
    def request_timeout(self, seconds: float) -> None:
        self.client.timeout = seconds

    @property
    def retries(self) -> int:
        """Tries after the first before a request times out (set on the client: `board.client.retries`)."""
        return self.client.retries

    def _keep_samples(self, block: SampleBlock) -> None:
        self._pending.append(block)

    def _pump(self, timeout: float) -> bool:
        return self.client.pump(timeout)

    # --- Board interface ----------------------------------------------------------------------------------

    def identify(self) -> BoardInfo:
        reply = self.client.request(m.Identify(HOST_MIN_VERSION, HOST_MAX_VERSION))
        assert isinstance(reply, m.Identity)  # the client checks the reply kind
        if not HOST_MIN_VERSION <= reply.protocol_version <= HOST_MAX_VERSION:
            raise DeviceError(f"{self.name} speaks magcal protocol version {reply.protocol_version}, this magcal "
                              f"speaks {HOST_MIN_VERSION}..{HOST_MAX_VERSION}; update magcal or the firmware.")
        for name, scale in (("accel", reply.accel_scale), ("gyro", reply.gyro_scale), ("mag", reply.mag_scale)):
            if not np.isfinite(scale) or scale <= 0:
                raise DeviceError(f"{self.name} reports a {name} scale of {scale}; its firmware is misconfigured.")
        self.identity = reply
        self._scales = np.repeat([reply.accel_scale, reply.gyro_scale, reply.mag_scale], 3).astype(np.float64)
        self.info = board_info_from_identity(reply)
        self.client.board_name = self.info.name
        return self.info

    def _start_stream(self, rate_hz: float | None) -> None:
        rate = 0 if rate_hz is None else int(round(rate_hz))
        if not 0 <= rate <= 0xFFFF:
            raise DeviceError(f"A stream rate must be 0..65535 Hz, not {rate_hz}.")
        self._pending.clear()
        self._clock = StreamClock()
        self.client.request(m.StreamStart(rate))
        self._streaming = True

    def _stop_stream(self) -> None:
        self.client.request(m.StreamStop())
        self._streaming = False

    def _read_samples(self, timeout: float) -> list[Sample]:
        blocks = self._take_pending(timeout)
        return self._to_samples(blocks) if blocks else []

    def _to_samples(self, blocks: list[SampleBlock]) -> list[Sample]:
        block = concatenate(blocks)
        self._rejected += block.rejected
        if not len(block):
            return []
        t = self._clock.times(np.frombuffer(block.timestamp_us, dtype=np.uint32))
        self._clock.count(np.frombuffer(block.sample_counter, dtype=np.uint16))
        si = (np.frombuffer(block.counts, dtype=np.int16).reshape(-1, 9) * self._scales).tolist()
        no_mag = block.flags
        out = []
        for i, row in enumerate(si):
            mag = None if no_mag[i] & 1 else (row[6], row[7], row[8])
            out.append(Sample(float(t[i]), (row[0], row[1], row[2]), (row[3], row[4], row[5]), mag))
        return out

    @property
    def dropped_samples(self) -> int:
        return self._clock.lost + self._rejected

    def link_stats(self) -> dict[str, int]:
        """Decoder counters plus dropped samples, for status output."""
        return {**self.framer.counters(), "dropped_samples": self.dropped_samples}

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        try:
            reply = self.client.request(m.GetCal(WHICH[which]))
        except BoardRejected as exc:
            if exc.code == "NOTHING_STAGED":
                return None
            raise
        assert isinstance(reply, m.Cal)  # the client checks the reply kind
        return reply.record

    def _set_calibration(self, record: CalibrationRecord) -> None:
        self.client.request(m.SetCal(record))

    def commit(self) -> None:
        self.client.request(m.Commit(), timeout=self.commit_timeout)

    def revert(self) -> None:
        self.client.request(m.Revert())

    def factory_reset(self) -> None:
        self.client.request(m.FactoryReset(), timeout=self.commit_timeout)

    def _close(self) -> None:
        self.framer.close()
