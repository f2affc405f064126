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

How fast it loops. With only `rate_hz`, loop n runs at n / rate_hz (an idealised board). The presets (`adafruit_avr`,
`adafruit_samd`, `pjrc_teensy`) run as the real sketches do, free-running:
- Adafruit_AHRS examples/calibration/calibration.ino: loop() reads the three sensors (`compute_s`), prints `Raw:`
  and `Uni:` (and `Cal1:`/`Cal2:` every 50/100 loops), calls receiveCalibration() and ends with `delay(10)`;
  storing a packet writes it to EEPROM (Adafruit_Sensor_Calibration_EEPROM::saveCalibration), which pauses the
  loop and its output (`eeprom_write_s`, 0.28 s measured on an AVR).
- PJRC NXPMotionSense examples/CalibrateSensors/CalibrateSensors.ino: loop() prints when `imu.available()`, i.e.
  at the sensor's own data rate (100 Hz nominal from the FXOS8700/FXAS21002 internal oscillators), and echoes
  Cal1/Cal2 after a packet (`echo_on_receipt`).
- `baud`: a UART link (an AVR board's USB-serial bridge) carries baud / 10 bytes/s (8N1); Serial.print blocks once
  the transmit buffer is full (ArduinoCore-avr HardwareSerial.h: SERIAL_TX_BUFFER_SIZE 64, one slot kept free:
  `tx_buffer=63`), so longer lines make a slower loop. None: native USB (SAMD, Teensy), faster than any sketch.
- `drift`: the loop's time wanders by this fraction (the sensor reads and the board's resonator), slowly.
- `lose`: (start, end) sketch-time windows where the link loses bytes (a USB-serial bridge overrun): whatever is
  sent then is gone, and the line being sent when it starts loses its end (`lines_lost` counts the loops).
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
                 backlog_s: float = 0.0, *, delay_s: float | None = None, compute_s: float = 0.0,
                 baud: int | None = None, tx_buffer: int = 63, drift: float = 0.0, eeprom_write_s: float = 0.0,
                 lose=(), seed: int = 0):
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
        self.delay_s = delay_s                 # free-running: loop = compute + prints + delay (else 1 / rate_hz)
        self.compute_s = float(compute_s)
        self.byte_rate = baud / 10.0 if baud else None
        self.tx_buffer = tx_buffer
        self.drift = float(drift)
        self.eeprom_write_s = float(eeprom_write_s)
        self.lose = [tuple(w) for w in lose]
        self.lines_lost = 0                    # loops whose Raw: line the `lose` windows took
        self._rng = np.random.default_rng(seed)
        self._drift_phase = self._rng.uniform(0, 2 * math.pi)
        self._uart_free = 0.0                  # when the UART has sent everything queued (sketch time)
        self._deliveries = []                  # (due sketch time, text, raw) not yet on the pty
        self._cut_next = False
        self._eeprom_due = False
        self._loop_t = 0.0                     # sketch time of the next loop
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

    # --- the real sketches on their boards -----------------------------------------------------------------

    @classmethod
    def adafruit_avr(cls, source, **kw):
        """Adafruit calibration.ino on an AVR (Uno/Mega) at 115200 baud: about 62 loops/s when still (2.5 ms of
        I2C reads, about 37 bytes per loop beyond the 63-byte transmit buffer, delay(10)), slower with longer
        lines; one byte of a packet per loop into a 63-byte UART receive buffer; a 0.28 s EEPROM write."""
        kw = {"delay_s": 0.010, "compute_s": 0.0025, "baud": 115200, "drift": 0.02, "eeprom_write_s": 0.28,
              "bytes_per_loop_limit": 1, "rx_buffer_size": 63, **kw}
        return cls(source, profile=kw.pop("profile", None) or motioncal_profile("adafruit"), **kw)

    @classmethod
    def adafruit_samd(cls, source, **kw):
        """The same sketch on a SAMD21/51 with native USB: about 85 loops/s (reads plus delay(10)), no byte limit,
        one byte of a packet per loop."""
        kw = {"delay_s": 0.010, "compute_s": 0.0018, "drift": 0.02, "eeprom_write_s": 0.12,
              "bytes_per_loop_limit": 1, **kw}
        return cls(source, profile=kw.pop("profile", None) or motioncal_profile("adafruit"), **kw)

    @classmethod
    def pjrc_teensy(cls, source, **kw):
        """PJRC CalibrateSensors.ino on a Teensy with the Prop Shield: a line whenever imu.available(), 100 Hz of
        the sensor's oscillator (2 % off), native USB, Cal1/Cal2 echoed after a packet."""
        kw = {"rate_hz": 100.0 * 0.98, "drift": 0.02, "echo_on_receipt": True, "eeprom_write_s": 0.02, **kw}
        return cls(source, profile=kw.pop("profile", None) or motioncal_profile("nxp"), **kw)

    # --- lifecycle ------------------------------------------------------------------------------------------

    def start(self) -> "FakeMotionCalBoard":
        while self._loop_t < self.backlog_s - 1e-9:  # printed before anyone opened the port
            self._loop(self._loop_t)
            self._deliver_due(math.inf)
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
        start = time.monotonic() - self._loop_t
        while not self._stop.is_set():
            now = time.monotonic() - start
            self._deliver_due(now)
            due = min([self._loop_t] + [d for d, _, _ in self._deliveries[:1]])
            wait = due - now
            if wait > 0:
                writing = [self._master] if self._outbox else []
                readable, writable, _ = select.select([self._master], writing, [], wait)
                if readable:
                    self._receive()
                if writable:
                    self._drain_outbox()
                continue
            if now >= self._loop_t:
                self._loop(self._loop_t)

    def _factor(self, t: float) -> float:
        """The slow wander of the loop's time (and a little jitter)."""
        wander = self.drift * math.sin(2 * math.pi * t / 37.0 + self._drift_phase)
        return 1.0 + wander + 0.002 * float(self._rng.standard_normal()) * (self.drift > 0)

    def _print(self, t: float, text: str, raw=None) -> float:
        """Serial.print at sketch time t: queue the bytes on the link; returns when print() returns."""
        n = len(text)
        if self.byte_rate is None:  # native USB: on the host within a USB frame
            self._deliveries.append((t + 0.001, text, raw))
            return t
        self._uart_free = max(self._uart_free, t) + n / self.byte_rate
        self._deliveries.append((self._uart_free, text, raw))
        return max(t, self._uart_free - self.tx_buffer / self.byte_rate)

    def _deliver_due(self, now: float) -> None:
        while self._deliveries and self._deliveries[0][0] <= now:
            due, text, raw = self._deliveries.pop(0)
            if any(a <= due < b for a, b in self.lose):
                if raw is not None:
                    self.lines_lost += 1
                if not self._cut_next and raw is not None:
                    self._cut_next = True
                    self._send(text[: raw[2] // 2])  # the line being sent loses its end
                continue
            self._cut_next = False
            self._send(text, raw)

    def _loop(self, t: float) -> None:
        _, accel, gyro, mag = self.source.read_until(t)
        imu_t, mag_t = self.profile.matrix.T, self.profile.mag_matrix.T  # body -> chip, per sensor
        if len(accel):  # a source slower than the loop: print the latest reading again, as a sketch would
            a, g = imu_t @ np.asarray(accel[-1], float), imu_t @ np.asarray(gyro[-1], float)
            fresh = [m for m in np.asarray(mag, float).reshape(-1, 3) if np.all(np.isfinite(m))]
            # the magnetometer's latest reading (a loop slower than the source may span several rows)
            b = mag_t @ fresh[-1] if fresh else (self._last[2] if self._last else np.zeros(3))
            self._last = (a, g, b)
        if self._last is None:
            self._loop_t = t + 1.0 / self.rate_hz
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
        factor = self._factor(t)
        printed = t + self.compute_s * factor         # the sensor reads come first
        self._receive()
        self._consume()
        lines += self._cal_lines()
        done = self._print(printed, "".join(line + "\r\n" for line in lines), raw=(printed, tuple(counts),
                                                                                       len(raw) + 2))
        if self._eeprom_due:
            self._eeprom_due = False
            done += self.eeprom_write_s               # saveCalibration(): the loop stops while EEPROM is written
        if self.delay_s is None:
            self._loop_t = t + factor / self.rate_hz
        else:
            self._loop_t = done + self.delay_s * factor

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
            self._eeprom_due = True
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
