"""A MotionCal-compatible sketch in a thread, on a real pseudo-terminal: the host opens `board.port` like a USB
serial port.

It behaves like the Adafruit_AHRS `calibration` sketch: each loop prints a `Raw:` line (chip axes, 8192 counts per
g of 9.8 m/s², 16 per deg/s, 10 per µT, truncated toward zero as C's int() does) and a `Uni:` line, prints `Cal1:`
at loop 50 and `Cal2:` at loop 100, and takes 68-byte calibration packets (signature 117 84, CRC-16/MODBUS over the
whole packet must leave 0), storing them at once. With `echo_on_receipt` it also prints Cal1/Cal2 right after a
packet, as PJRC's CalibrateSensors does. Lines end with CR LF (Arduino println).

How fast it takes bytes: `bytes_per_loop_limit=1` is the Adafruit sketch, whose receiveCalibration() returns after
each byte it stores, so loop() takes one byte per pass (Adafruit_AHRS examples/calibration/calibration.ino);
`rx_buffer_size=63` is an AVR board's UART ring buffer (ArduinoCore-avr HardwareSerial.h: SERIAL_RX_BUFFER_SIZE
64, one slot kept free), filled as bytes arrive and dropping what does not fit (`rx_overruns`). Both None: a
board with native USB that takes everything at once.

Nobody reading: by default what does not fit the pty is dropped (a USB CDC port drops it too), counted in
`lines_dropped`. With `backlog_s` the board has already printed that many seconds of loops, all kept, when the host
opens the port (a USB-serial bridge and the OS buffering while nobody read: the host then gets them as one burst),
and later output also queues instead of being dropped. `sent` logs (loop time, Raw: counts) of every Raw: line that
reached the pty, so a test can check the host's stamps against the sketch's own loop times.
"""

from __future__ import annotations

import errno
import math
import os
import select
import threading
import time

import numpy as np

from devices.drivers.motioncal import PACKET_SIZE, SIGNATURE, crc16_modbus, decode_packet
from devices.drivers.profiles import MotionCalProfile, motioncal_profile
from tests.doubles.pseudo_terminal import close_fds, open_raw_pty


class FakeMotionCalBoard:
    """Start with `start()` (or use as a context manager); `port` is the path to open."""

    def __init__(self, source, profile: MotionCalProfile | None = None, rate_hz: float = 200.0,
                 accel_offsets=(0.12, -0.05, 0.2), gyro_offsets=(0.004, -0.002, 0.001), echo_on_receipt=False,
                 bytes_per_loop_limit: int | None = None, never_calibrated=False, rx_buffer_size: int | None = None,
                 backlog_s: float = 0.0):
        self.source = source              # devices.simulated.board SimulatedSource / RecordingSource (FRD, SI)
        self.profile = profile or motioncal_profile("adafruit")
        self.rate_hz = float(rate_hz)
        self.echo_on_receipt = echo_on_receipt
        self.cal = {"accel": tuple(accel_offsets), "gyro": tuple(gyro_offsets), "hard_iron": (0.0, 0.0, 0.0),
                    "field": 50.0, "soft_iron": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
        if never_calibrated:  # PJRC NXPMotionSense begin() without a stored packet: everything 0, field 50 µT
            self.cal = {"accel": (0.0,) * 3, "gyro": (0.0,) * 3, "hard_iron": (0.0,) * 3, "field": 50.0,
                        "soft_iron": [[0.0] * 3 for _ in range(3)]}
        self.packets_received = 0
        self.bad_packets = 0
        self.lines_dropped = 0
        self.bytes_per_loop_limit = bytes_per_loop_limit
        self.rx_buffer_size = rx_buffer_size
        self.rx_overruns = 0               # bytes lost because the UART buffer was full
        self._uart = bytearray()           # received, not yet read by the sketch
        self.backlog_s = float(backlog_s)
        self.sent = []                    # (loop time, Raw: counts) of the Raw: lines written to the pty
        self._outbox = bytearray()        # printed, not yet taken by the pty (only with backlog_s)
        self._outbox_raws = []            # (offset of the line's end in the outbox, loop time, counts)
        self._rx = bytearray()
        self._loopcount = 0
        self._last = None
        self._stop = threading.Event()
        self._thread = None
        self._master, self._slave = open_raw_pty()  # raw before the host opens it
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)

    # --- lifecycle ------------------------------------------------------------------------------------------

    def start(self) -> "FakeMotionCalBoard":
        loops = int(round(self.backlog_s * self.rate_hz))
        for loop in range(loops):  # printed before anyone opened the port
            self._loop(loop / self.rate_hz)
        self._first_loop = loops
        self._thread = threading.Thread(target=self._run, name="fake-motioncal", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        close_fds(self._master, self._slave)
        self._master = self._slave = -1

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- the sketch's loop ----------------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        loop = getattr(self, "_first_loop", 0)
        start = time.monotonic() - loop * period
        while not self._stop.is_set():
            due = start + loop * period
            wait = due - time.monotonic()
            if wait > 0:
                writing = [self._master] if self._outbox else []
                readable, writable, _ = select.select([self._master], writing, [], wait)
                if readable:
                    self._receive()
                if writable:
                    self._drain_outbox()
                continue
            self._loop(loop * period)
            loop += 1

    def _loop(self, t: float) -> None:
        _, accel, gyro, mag = self.source.read_until(t)
        imu_t, mag_t = self.profile.matrix.T, self.profile.mag_matrix.T  # body -> chip, per sensor
        if len(accel):  # a source slower than the loop: print the latest reading again, as a sketch would
            a, g, b = (imu_t @ np.asarray(accel[-1], float), imu_t @ np.asarray(gyro[-1], float),
                       mag_t @ np.asarray(mag[-1], float))
            if not np.all(np.isfinite(b)):
                b = self._last[2] if self._last else np.zeros(3)
            self._last = (a, g, b)
        if self._last is None:
            return
        a, g, b = self._last
        prof = self.profile
        counts = [int(x * prof.accel_counts_per_g / prof.g_ms2) for x in a]
        counts += [int(math.degrees(x) * prof.gyro_counts_per_dps) for x in g]
        counts += [int(x * prof.mag_counts_per_uT) for x in b]
        raw = "Raw:" + ",".join(str(c) for c in counts)
        lines = [raw]
        lines.append("Uni:" + ",".join(f"{x:.2f}" for x in a) + "," + ",".join(f"{x:.4f}" for x in g) + ","
                     + ",".join(f"{x:.2f}" for x in b))
        self._loopcount += 1
        self._receive()
        self._consume()
        lines += self._cal_lines()
        self._send("".join(line + "\r\n" for line in lines), raw=(t, tuple(counts), len(raw) + 2))

    def _cal_lines(self) -> list[str]:
        lines = []
        if self._loopcount == 50 or self._loopcount > 100:
            c = self.cal
            values = [*c["accel"], *c["gyro"], *c["hard_iron"]]
            lines.append("Cal1:" + "".join(f"{v:.3f}," for v in values) + f"{c['field']:.3f}")
            self._loopcount += 1
        if self._loopcount >= 100:
            lines.append("Cal2:" + ",".join(f"{v:.4f}" for row in self.cal["soft_iron"] for v in row))
            self._loopcount = 0
        return lines

    def _send(self, text: str, raw=None) -> None:
        """raw: (loop time, counts, length of the Raw: line at the start of text), for the `sent` log."""
        data = text.encode("ascii")
        if self.backlog_s > 0:
            if raw is not None:
                self._outbox_raws.append((len(self._outbox) + raw[2], raw[0], raw[1]))
            self._outbox += data
            if self._thread is not None:
                self._drain_outbox()
            return
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EBADF):
                raise
            return
        if written < len(data):  # nobody reads: a USB CDC port would drop it too
            self.lines_dropped += data[written:].count(b"\n")
        if raw is not None and written >= raw[2]:
            self.sent.append((raw[0], raw[1]))

    def _drain_outbox(self) -> None:
        try:
            written = os.write(self._master, bytes(self._outbox))
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EBADF):
                raise
            return
        del self._outbox[:written]
        done = 0
        for end, t, counts in self._outbox_raws:
            if end > written:
                break
            self.sent.append((t, counts))
            done += 1
        self._outbox_raws = [(end - written, t, c) for end, t, c in self._outbox_raws[done:]]

    # --- receiving calibration ------------------------------------------------------------------------------

    def _receive(self) -> None:
        """The UART's interrupt: move arrived bytes into the receive buffer, dropping what does not fit."""
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        room = len(data) if self.rx_buffer_size is None else max(0, self.rx_buffer_size - len(self._uart))
        self._uart += data[:room]
        self.rx_overruns += len(data) - min(room, len(data))
        if self.bytes_per_loop_limit is None:
            self._consume()

    def _consume(self) -> None:
        """The sketch's receiveCalibration() in one pass of loop()."""
        n = len(self._uart) if self.bytes_per_loop_limit is None else self.bytes_per_loop_limit
        taken, self._uart = self._uart[:n], self._uart[n:]
        for byte in taken:
            self._take(byte)

    def _take(self, byte: int) -> None:
        """The sketches' receiveCalibration(): hunt for 117 84, collect 68 bytes, check the CRC, resync."""
        rx = self._rx
        if not rx and byte != SIGNATURE[0]:
            return
        if len(rx) == 1 and byte != SIGNATURE[1]:
            rx.clear()
            return
        rx.append(byte)
        if len(rx) < PACKET_SIZE:
            return
        if crc16_modbus(bytes(rx)) == 0:
            cal = decode_packet(bytes(rx))
            self.cal = {k: cal[k] for k in ("accel", "gyro", "hard_iron", "field", "soft_iron")}
            self.packets_received += 1
            rx.clear()
            self._send("Wrote calibration\r\n")
            if self.echo_on_receipt:
                self._loopcount = 10000
            return
        self.bad_packets += 1
        for i in range(2, PACKET_SIZE - 1):  # a signature inside the bad packet may start a good one
            if rx[i] == SIGNATURE[0] and rx[i + 1] == SIGNATURE[1]:
                del rx[:i]
                return
        keep = rx[-1] == SIGNATURE[0]
        rx.clear()
        if keep:
            rx.append(SIGNATURE[0])
