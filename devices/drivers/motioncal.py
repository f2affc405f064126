"""Boards running a MotionCal-compatible sketch (Adafruit_AHRS `calibration`, PJRC NXPMotionSense
`CalibrateSensors`): text lines out, one binary calibration packet in.

Board -> host, lines ended by CR (an LF after it is ignored):
  Raw:ax,ay,az,gx,gy,gz,mx,my,mz   integers: 8192 counts per g, 16 per deg/s, 10 per µT, in the chip's axes
  Cal1:a0,a1,a2,g0,g1,g2,h0,h1,h2,B   accel offsets, gyro offsets, hard iron (µT), field (µT); 3 decimals
  Cal2:s00,s01,...,s22               the 3x3 soft-iron matrix, row-major; 4 decimals
Host -> board, 68 bytes: 117, 84, then 16 little-endian float32 (accel offsets x3, gyro offsets x3, hard iron x3,
field, soft iron [0][0], [1][1], [2][2], [0][1], [0][2], [1][2]), then CRC-16/MODBUS of bytes 0..65, low byte first.

What such a board cannot do, and how this driver says so (BoardInfo.capabilities): it has no staging (the sketch
stores a packet the moment it arrives, so set_calibration writes and commit() has nothing left to do), no factory
reset, only a symmetric soft-iron matrix and no heading-deviation terms. revert() re-sends the calibration the board
echoed before the last set_calibration (at the echo's 3- and 4-decimal precision).

Samples carry no device clock. What the port buffered while nobody read is discarded when the board is opened and
when a stream starts (read until lines come no faster than a board prints them), and the lines are stamped from the
board's rate by devices.drivers.line_clock (anchored to arrival, gaps bridged and counted in dropped_samples).

The packet also carries the accelerometer and gyroscope offsets, which the echo prints with 3 decimals only
(Adafruit stores gyro_zerorate in rad/s, so a rounded echo sent back moves the gyro bias by up to 0.03 °/s). So the
driver sends back the offsets exactly when it knows them: measured ones given with set_imu_offsets(), or the
float32 values of its own last confirmed packet; only offsets it has never known exactly go back as echoed.
A never-calibrated PJRC Prop Shield echoes an all-zero soft-iron matrix (NXPMotionSense begin() clears the
calibration and sets the field to 50 µT): that is "no calibration", so get_calibration() gives None for it.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import numpy as np

from firmware_protocol.record import METHOD_IDS, CalibrationRecord

from devices.board import Board, BoardInfo, Capability, Sample
from devices.drivers.line_clock import Gap, LineClock
from devices.drivers.pending import PendingReader
from devices.drivers.profiles import MotionCalProfile, motioncal_profile
from devices.errors import BoardRejected, DeviceDisconnected, DeviceError, DeviceTimeout

PACKET_SIZE = 68
# The Adafruit sketch takes one byte per loop() (its receiveCalibration() returns after each stored byte), and an
# AVR board's UART buffers 63 bytes (ArduinoCore-avr HardwareSerial.h), so 68 bytes in one write overflow it. The
# packet goes out in chunks, each once the board has run twice as many loops (one Raw: line each) as the chunk has
# bytes: the lines counted may have been printed before the chunk arrived (USB-serial bridges hold bytes for a few
# ms, an FTDI up to its 16 ms latency timer), so half the wait is margin.
PACE_CHUNK = 8
PACE_LOOPS_PER_BYTE = 2
ECHO_LOOPS = 150  # Cal1 and Cal2 come every 100 loops: wait this many loops' time at the least for an echo
SIGNATURE = bytes((117, 84))
CAL1_DECIMALS, CAL2_DECIMALS = 3, 4
CAPABILITIES = (Capability.STREAM, Capability.STORE, Capability.STORES_ON_RECEIPT, Capability.NO_STAGING,
                Capability.NO_FACTORY_RESET, Capability.SYMMETRIC_SOFT_IRON_ONLY, Capability.NO_DEVIATION_TERMS,
                Capability.HOST_TIMESTAMPS, Capability.NO_DIP, Capability.NO_DATE)
# The sketches print once per loop(): Adafruit_AHRS examples/calibration/calibration.ino ends loop() with delay(10),
# so at most 100 Hz (less by the time the reads and prints take); the clock then follows the measured rate.
NOMINAL_RATE_HZ = 100.0
CAUGHT_UP_WINDOW_S = 0.1   # drained: over this long, lines came no faster than CAUGHT_UP_LINES_S
CAUGHT_UP_LINES_S = 2000.0  # twice the fastest loop the clock follows (a buffer being drained gives far more)
DISCARD_LIMIT_S = 3.0    # never spend longer than this discarding (a 30 s backlog drains in well under 1 s)


def crc16_modbus(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MODBUS: reflected poly 0xA001, init 0xFFFF, no final xor (check value of b"123456789": 0x4B37).

    Written by hand because binascii only has the CCITT variant (crc_hqx); this is the sketches' crc16_update.
    """
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def _float32(values) -> tuple:
    return tuple(float(v) for v in np.asarray(values, dtype=np.float32))


def encode_packet(accel_offsets: Any, gyro_offsets: Any, hard_iron_uT: Any, field_uT: float, soft_iron: Any) -> bytes:
    """The 68-byte calibration packet (all values in the sketch's own axes and units)."""
    s = np.asarray(soft_iron, dtype=float).reshape(3, 3)
    floats = (*accel_offsets, *gyro_offsets, *hard_iron_uT, field_uT,
              s[0, 0], s[1, 1], s[2, 2], s[0, 1], s[0, 2], s[1, 2])
    body = SIGNATURE + struct.pack("<16f", *floats)
    return body + crc16_modbus(body).to_bytes(2, "little")


def decode_packet(packet: bytes) -> dict:
    """Inverse of encode_packet (the board side); raises ValueError for a bad signature, length or CRC."""
    packet = bytes(packet)
    if len(packet) != PACKET_SIZE or packet[:2] != SIGNATURE:
        raise ValueError("not a MotionCal calibration packet")
    if crc16_modbus(packet) != 0:  # the CRC over data + stored CRC leaves 0, as the sketches check it
        raise ValueError("MotionCal calibration packet CRC mismatch")
    v = struct.unpack("<16f", packet[2:66])
    soft = [[v[10], v[13], v[14]], [v[13], v[11], v[15]], [v[14], v[15], v[12]]]
    return {"accel": v[0:3], "gyro": v[3:6], "hard_iron": v[6:9], "field": v[9], "soft_iron": soft}


def parse_line(line: bytes) -> tuple[str, Any]:
    """('raw', 9 ints) | ('cal1', 10 floats) | ('cal2', 9 floats) | ('text', str); ValueError for a broken line."""
    text = line.decode("ascii", errors="replace").strip()
    for tag, kind, count, conv in (("Raw:", "raw", 9, int), ("Cal1:", "cal1", 10, float), ("Cal2:", "cal2", 9, float)):
        if text.startswith(tag):
            fields = text[len(tag):].split(",")
            if len(fields) != count:
                raise ValueError(f"{tag} line with {len(fields)} values instead of {count}")
            values = tuple(conv(f) for f in fields)
            if kind != "raw" and not all(math.isfinite(x) for x in values):
                raise ValueError(f"{tag} line with a value that is not a finite number")
            return kind, values
    return "text", text


class LineSplitter:
    """Bytes in, complete lines out; CR ends a line, LF is ignored; an endless line is cut at 512 bytes."""

    MAX_LINE = 512

    def __init__(self):
        self._buf = b""

    @property
    def pending_bytes(self) -> int:
        """Bytes of a line not yet ended."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        data = self._buf + bytes(data).replace(b"\n", b"")
        lines = data.split(b"\r")
        self._buf = lines.pop()
        if len(self._buf) > self.MAX_LINE:
            self._buf = b""
        return [line for line in lines if line]


def _chip_to_body_calibration(p, hard_iron_chip, soft_chip) -> tuple:
    """corrected = S_c (raw_c - h_c) with raw_b = P raw_c gives h_b = P h_c and S_b = P S_c P^T."""
    return p @ np.asarray(hard_iron_chip, float), p @ np.asarray(soft_chip, float).reshape(3, 3) @ p.T


class MotionCalBoard(PendingReader, Board):
    """A board running a MotionCal-compatible sketch over a serial transport."""

    echo_decimals = (CAL1_DECIMALS, CAL2_DECIMALS)  # Cal1 (offsets, hard iron, field) and Cal2 (soft iron)

    def __init__(self, transport, profile: MotionCalProfile | None = None, *, open_timeout: float = 3.0,
                 echo_timeout: float = 4.0, retries: int = 2, identify: bool = True, discard: bool = True):
        """discard: drop what the port buffered before now (False for a replayed capture, which is all buffer)."""
        self.transport = transport
        self.profile = profile or motioncal_profile()
        self.open_timeout = open_timeout
        self.echo_timeout = echo_timeout
        self.retries = retries
        self.bad_lines = 0
        self.raw_lines = 0       # Raw: lines seen: one per loop() of the sketch, which paces the packet
        self.text_lines: list[str] = []
        self._lines = LineSplitter()
        self._pending: list[Sample] = []
        self._cal1: tuple[float, ...] | None = None
        self._cal2: tuple[float, ...] | None = None
        # a UART link carries at most baud / 10 bytes/s (8N1); the clock drops that limit when the link beats it
        baud = getattr(getattr(transport, "port", None), "baudrate", None)
        self._byte_rate = float(baud) / 10.0 if isinstance(baud, (int, float)) and baud > 0 else None
        self._bytes_since_raw = 0
        self._clock = LineClock(NOMINAL_RATE_HZ, byte_rate=self._byte_rate)
        self._lost_before = 0    # lines lost in streams before the current one
        self._deferred_error = None
        self._streaming = True   # the sketch always streams; stop_stream only stops handing samples out
        # (cal1, cal2, exact offsets) echoed before the last set_calibration, for revert()
        self._previous: tuple[Any, Any, dict[str, Any]] | None = None
        # offsets (chip axes) known exactly, not from the echo
        self._exact: dict[str, tuple[float, ...] | None] = {"accel": None, "gyro": None}
        self.offsets_sent_from: dict[str, str] = {}    # "accel"/"gyro" -> "measured", "last packet" or "echo"
        self._measured: set[str] = set()               # keys of _exact given by set_imu_offsets, not yet sent
        self._scales = self.profile.scales
        self._axes = (self.profile.matrix, self.profile.matrix, self.profile.mag_matrix)  # accel, gyro, mag
        self.info = BoardInfo(name=f"MotionCal sketch on {transport.name}", kind="motioncal", can_store=True,
                              capabilities=CAPABILITIES)
        self.discarded_lines = 0
        self._discard = discard
        self.discard_backlog()
        if identify:
            self.identify()

    @property
    def name(self) -> str:
        return self.transport.name

    # --- the line stream ----------------------------------------------------------------------------------

    @property
    def dropped_samples(self) -> int:
        return self._lost_before + self._clock.lost_lines

    def discard_backlog(self) -> int:
        """Read and drop the Raw: lines the port buffered while nobody read (Cal1/Cal2 echoes are still taken).

        Caught up is when, over CAUGHT_UP_WINDOW_S, lines came no faster than twice the fastest loop the clock
        follows: a buffer being drained gives far more, however the reads happen to be cut. Returns the number of
        Raw: lines dropped.
        """
        dropped = 0
        if not self._discard:
            return 0
        start = time.monotonic()
        window_start, window_lines, calm = start, 0, 0
        while calm < 2 and time.monotonic() - start < DISCARD_LIMIT_S:  # two calm windows: not just a pause
            raws = self._pump(0.5, keep=False)
            if raws is None:
                break   # quiet: nothing buffered (identify reports a silent board)
            dropped += raws
            window_lines += raws
            elapsed = time.monotonic() - window_start
            if elapsed >= CAUGHT_UP_WINDOW_S:
                calm = calm + 1 if window_lines <= CAUGHT_UP_LINES_S * elapsed else 0
                window_start, window_lines = time.monotonic(), 0
        self.discarded_lines += dropped
        return dropped

    def _pump(self, timeout: float, keep: bool = True):
        """Read once; parse the lines. Returns the number of Raw: lines (None when nothing came)."""
        since = time.monotonic()
        try:
            data = self.transport.read(timeout)
        except DeviceDisconnected:
            self._add_samples(self._clock.flush())  # what the clock holds came before the link went
            raise
        arrival = time.monotonic()
        if not data:
            if keep and self._streaming:  # the host was reading and nothing came: the clock's evidence of a pause
                self._add_samples(self._clock.feed([], arrival, since=since))
            return None
        raws, sizes, broken = [], [], 0
        for line in self._lines.feed(data):
            self._bytes_since_raw += len(line) + 2  # CR LF (Arduino println)
            try:
                kind, values = parse_line(line)
            except ValueError:
                self.bad_lines += 1
                broken += 1
                continue
            if kind == "raw":
                self.raw_lines += 1
                raws.append(values)
                sizes.append(self._bytes_since_raw)
                self._bytes_since_raw = 0
            elif kind == "cal1":
                self._cal1 = values
            elif kind == "cal2":
                self._cal2 = values
            elif "Raw:" in values:   # a line that lost its end: bytes were lost on the link
                self.bad_lines += 1
                broken += 1
            elif len(self.text_lines) < 100:
                self.text_lines.append(values)
        if keep and self._streaming:
            tail = self._bytes_since_raw + self._lines.pending_bytes
            self._add_samples(self._clock.feed(raws, arrival, sizes=sizes, tail=tail, since=since, broken=broken))
        return len(raws)

    def _add_samples(self, stamped):
        if not stamped:
            return
        si = np.asarray([raw for _, raw in stamped], dtype=np.float64) * self._scales
        maps = (self._axes[0], self._axes[1], self._axes[2])  # accel, gyro, mag (the base applies the mount)
        body = np.concatenate([si[:, k:k + 3] @ p.T for k, p in zip((0, 3, 6), maps)], axis=1).tolist()
        for (t, _), row in zip(stamped, body):
            self._pending.append(Sample(t, (row[0], row[1], row[2]), (row[3], row[4], row[5]),
                                        (row[6], row[7], row[8])))

    def _wait(self, ready, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while not ready():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeviceTimeout(f"{self.name} sent no {what} within {timeout:g} s; is a MotionCal-compatible "
                                    "sketch running and the baud rate right?")
            try:
                self._pump(remaining)
            except DeviceDisconnected as exc:
                if not ready():
                    raise
                self._deferred_error = exc  # what came before the end is what was asked for; report it next
                return

    # --- Board interface ----------------------------------------------------------------------------------

    def identify(self) -> BoardInfo:
        """A MotionCal sketch cannot say who it is; it counts as found once it sends Raw: lines."""
        self._wait(lambda: bool(self._pending), self.open_timeout, "Raw: lines")
        return self.info

    def _start_stream(self, rate_hz: float | None) -> None:
        """Drop what came while nobody streamed (and what the port buffered meanwhile); a new clock from here."""
        self._pending.clear()
        self._streaming = False
        self.discard_backlog()
        self._lost_before += self._clock.lost_lines
        self._clock = LineClock(1.0 / self._clock.period, byte_rate=self._byte_rate)  # starts from the rate seen
        self._streaming = True

    def _stop_stream(self) -> None:
        self._add_samples(self._clock.flush())
        self._streaming = False

    def _chip_axis_map(self) -> np.ndarray:
        """body = map @ chip for the accelerometer and gyro: the profile's map (the axes= option); the Board base
        turns it by the mount."""
        return self._axes[0]

    @property
    def mag_axis_map(self) -> np.ndarray:
        """The same for the magnetometer (before the mount), whose chip may sit in other axes
        (axes=imu:MAP;mag:MAP)."""
        return self._axes[2]

    @property
    def gaps(self) -> list[Gap]:
        """The gaps the clock bridged in the current stream (devices.drivers.line_clock.Gap)."""
        return list(self._clock.gaps)

    def _read_samples(self, timeout: float) -> list[Sample]:
        return self._take_pending(timeout)

    def _echo(self, timeout: float | None = None):
        """The board's Cal1/Cal2 echo printed since our last write (waits for one when none has come yet).

        Only this host writes calibration to the board, so an echo that came after our last write is current.
        """
        self._wait(lambda: self._cal1 is not None and self._cal2 is not None,
                   self.echo_timeout if timeout is None else timeout, "Cal1:/Cal2: calibration lines")
        return self._cal1, self._cal2

    def _write(self, data: bytes) -> None:
        self._cal1 = self._cal2 = None  # echoes before this write describe the old calibration
        for start in range(0, len(data), PACE_CHUNK):
            chunk = data[start:start + PACE_CHUNK]
            self._catch_up()  # lines queued while nobody read were printed long before this chunk: not a loop
            seen = self.raw_lines
            self.transport.write(chunk)
            if start + PACE_CHUNK < len(data):
                self._wait_loops(seen, PACE_LOOPS_PER_BYTE * len(chunk))
        self._cal1 = self._cal2 = None  # echoes read while the packet was still going out are old ones too

    def _catch_up(self, limit_s: float = 2.0) -> None:
        """Read what the port already holds (a host busy fitting leaves seconds of lines queued): until a read
        brings no more than the couple of lines that arrive while it runs."""
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            before = self.raw_lines
            try:
                if not self._pump(0.0) or self.raw_lines - before <= 2:
                    return
            except DeviceDisconnected:
                return  # a lost link shows again at the next read, where the caller expects it (a replay's end)

    def _loop_period(self) -> float:
        return min(0.1, max(0.001, self._clock.period))

    def _wait_loops(self, seen: int, loops: int) -> None:
        """Until the sketch has printed `loops` more Raw: lines since `seen` (it read one byte in each loop)."""
        self._wait(lambda: self.raw_lines - seen >= loops, max(1.0, 20 * loops * self._loop_period()),
                   "Raw: lines while taking the calibration packet")

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        if which == "staged":
            return None  # nothing is ever staged: the sketch stores what it receives
        cal1, cal2 = self._echo()
        if not any(cal2):
            return None  # NXPMotionSense begin() with no stored calibration: nothing in force
        hard, soft = _chip_to_body_calibration(self.mag_axis_map, cal1[6:9], cal2)
        return CalibrationRecord(method=METHOD_IDS["external"], hard_iron_uT=tuple(hard.tolist()),
                                 soft_iron=tuple(soft.ravel().tolist()), field_uT=float(cal1[9]))

    def imu_offsets(self) -> dict:
        """The accelerometer and gyro offsets the sketch holds (Cal1's first six values, in its own units and chip
        axes: Adafruit_Sensor_Calibration keeps accel_zerog in m/s² and gyro_zerorate in rad/s)."""
        cal1, _ = self._echo()
        return {"accel": list(cal1[0:3]), "gyro": list(cal1[3:6]), "accel_unit": "m/s²", "gyro_unit": "rad/s",
                "axes": "chip"}

    def _set_calibration(self, record: CalibrationRecord) -> None:
        """Send the record's hard iron, soft iron and field, keeping the board's accel/gyro offsets; confirm."""
        soft_b = np.asarray(record.soft_iron, dtype=float).reshape(3, 3)
        if np.abs(soft_b - soft_b.T).max() > 1e-6:
            raise DeviceError("A MotionCal sketch stores only a symmetric soft-iron matrix; this calibration's is "
                              "not symmetric, so it cannot be written to this board.")
        if any(abs(c) > 1e-9 for c in record.deviation_deg):
            raise DeviceError("A MotionCal sketch cannot store heading-deviation terms; write a calibration "
                              "without them (deviation all zero) to this board.")
        p = self.mag_axis_map
        hard_c = p.T @ np.asarray(record.hard_iron_uT, dtype=float)
        soft_c = p.T @ soft_b @ p
        cal1, cal2 = self._echo()  # keep the offsets the board has for its accelerometer and gyro
        self._previous = (cal1, cal2, dict(self._exact))
        accel, gyro = self._offsets_to_send(cal1)
        self._send_and_confirm(accel, gyro, hard_c, float(record.field_uT), soft_c)

    def _set_imu_offsets(self, accel: Any = None, gyro: Any = None) -> bool:
        """Measured accelerometer (m/s²) and gyroscope (rad/s) zero offsets in the body frame (the base has undone
        the mount), for the next packet (the sketch subtracts them from its readings); None keeps what the board
        holds."""
        p = self._axes[0]
        for key, value in (("accel", accel), ("gyro", gyro)):
            if value is not None:
                chip = p.T @ np.asarray(value, dtype=float).reshape(3)
                if not np.all(np.isfinite(chip)):
                    raise DeviceError(f"The measured {key} offsets must be three finite numbers, not {value!r}.")
                self._exact[key] = tuple(chip.tolist())
                self._measured.add(key)
        return True

    def _offsets_to_send(self, cal1):
        out = []
        for key, echoed in (("accel", cal1[0:3]), ("gyro", cal1[3:6])):
            exact = self._exact[key]
            if exact is None:
                self.offsets_sent_from[key] = "echo"  # never known better: the 3-decimal echo is all there is
                out.append(tuple(echoed))
            else:
                self.offsets_sent_from[key] = "measured" if key in self._measured else "last packet"
                out.append(exact)
        self._measured.clear()  # once sent, they are what the board holds
        return out

    def _send_and_confirm(self, accel, gyro, hard_c, field, soft_c):
        packet = encode_packet(accel, gyro, hard_c, field, soft_c)
        want1 = np.array([*accel, *gyro, *hard_c, field])
        want2 = np.asarray(soft_c, dtype=float).ravel()
        tol1, tol2 = 0.5 * 10 ** -CAL1_DECIMALS + 1e-6, 0.5 * 10 ** -CAL2_DECIMALS + 1e-6
        seen = None
        for _attempt in range(1 + self.retries):
            self._write(packet)
            deadline = time.monotonic() + max(self.echo_timeout, ECHO_LOOPS * self._loop_period())
            while time.monotonic() < deadline:
                try:
                    cal1, cal2 = self._echo(max(0.0, deadline - time.monotonic()))
                except DeviceTimeout:
                    break
                seen = (cal1, cal2)
                # float32 then printed with 3 / 4 decimals: allow half a unit of the last digit (plus float32).
                ok1 = np.all(np.abs(np.array(cal1) - want1) <= tol1 + 1e-6 * np.abs(want1))
                ok2 = np.all(np.abs(np.array(cal2) - want2) <= tol2 + 1e-6 * np.abs(want2))
                if ok1 and ok2:
                    # what the board holds now, exactly: the packet's float32 values
                    self._exact = {"accel": _float32(accel), "gyro": _float32(gyro)}
                    return
                self._cal1 = self._cal2 = None  # printed before the packet landed: wait for the next pair
        if seen is None:
            raise DeviceTimeout(f"{self.name} did not echo its calibration after the packet was sent; is the "
                                "sketch still running?")
        raise BoardRejected(f"{self.name} did not take the calibration: its Cal1/Cal2 echo still shows other "
                            "values after {} tries.".format(1 + self.retries), code="NOT_CONFIRMED")

    def commit(self) -> None:
        """Nothing to do: the sketch stored the calibration when set_calibration sent it."""

    def revert(self) -> None:
        """Re-send what the board echoed before the last set_calibration (no-op when nothing was set)."""
        if self._previous is None:
            return
        cal1, cal2, exact = self._previous
        accel = exact["accel"] if exact["accel"] is not None else cal1[0:3]
        gyro = exact["gyro"] if exact["gyro"] is not None else cal1[3:6]
        self._send_and_confirm(accel, gyro, cal1[6:9], cal1[9], cal2)
        self._previous = None

    def _close(self) -> None:
        self.transport.close()
