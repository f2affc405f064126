"""Serial ports that reset the board when opened (DTR/RTS), and what the transport does about it.

Facts: opening a port asserts DTR and RTS, which resets Uno/Nano/Mega boards through the 16U2, FTDI or CH340 and
most ESP32 boards; the bootloader swallows the first bytes and the sketch prints a banner (ArduinoCore-avr,
Adafruit_AHRS calibration.ino's setup() banner). pyserial's API docs: `exclusive` (POSIX locking), `dtr`/`rts`
set before open() take effect as the port opens, flush() waits until all data is written (tcdrain).
"""

import os
import time

import numpy as np
import pytest

from devices.drivers.serial_board import TextLines
from devices.errors import DeviceError, DeviceTimeout
from devices.registry import open_board
from devices.simulated.board import RecordingSource
from devices.transports import serial as serial_transport
from devices.transports.serial import SerialTransport
from firmware_protocol import messages as m
from firmware_protocol.framing import FrameDecoder
from tests.doubles.emulator import EmulatorProcess
from tests.doubles.motioncal_board import FakeMotionCalBoard
from tests.doubles.reset_on_open import ResetOnOpen


def still_source(seconds=60.0, rate=100.0):
    n = int(seconds * rate)
    values = {"ax": 0.2, "ay": -0.1, "az": -9.81, "gx": 0.0, "gy": 0.0, "gz": 0.01, "mx": 20.0, "my": -3.0,
              "mz": 44.0}
    return RecordingSource({"t": np.arange(n) / rate, **{k: np.full(n, v) for k, v in values.items()}})


def ramp_recording(tmp_path, rows=200, rate=100.0):
    path = tmp_path / "rec.csv"
    with open(path, "w") as f:
        f.write("t,ax,ay,az,gx,gy,gz,mx,my,mz\n")
        for i in range(rows):
            f.write(f"{i / rate:.4f},0.1,-0.2,-9.81,0.01,0,{i * 0.001:.3f},{10 + i * 0.15:.2f},-5,30\n")
    return path


def test_a_motioncal_board_reset_by_the_open_is_found_after_its_boot_and_banner():
    with FakeMotionCalBoard(still_source(), rate_hz=200.0) as fake, ResetOnOpen(fake.port, boot_s=2.0) as port:
        start = time.monotonic()
        board = open_board(port.port)
        try:
            assert board.info.kind == "motioncal" and port.resets == 1 and port.bytes_eaten > 0
            assert time.monotonic() - start >= 2.0
            assert board.read_samples(timeout=1.0)
        finally:
            board.close()


def test_a_protocol_board_reset_by_the_open_answers_a_later_identify(emulator, tmp_path):
    """The IDENTIFY requests sent during the boot window are swallowed; the banner must not spoil the reply."""
    with EmulatorProcess(emulator, recording=ramp_recording(tmp_path), fast=True) as emu, \
            ResetOnOpen(emu.port, boot_s=1.8, banner=b"ESP-ROM:esp32s3\r\nboot: magcal board\r\n") as port:
        board = open_board(port.port)
        try:
            assert board.info.kind == "magcal-protocol" and port.resets == 1
        finally:
            board.close()


def test_reset_no_keeps_dtr_and_rts_asserted_and_the_port_exclusive():
    """A native-USB sketch waits in `while (!Serial)` until DTR is asserted (ArduinoCore CDC.cpp): reset=no must not
    hold DTR low (it did, and such a board then printed nothing)."""
    calls = []

    class Port:
        def __init__(self):
            self._dtr = self._rts = True

        @property
        def dtr(self):
            return self._dtr

        @dtr.setter
        def dtr(self, value):
            calls.append(("dtr", value))

        @property
        def rts(self):
            return self._rts

        @rts.setter
        def rts(self, value):
            calls.append(("rts", value))

        def open(self):
            calls.append(("open",))

    class Module:
        @staticmethod
        def serial_for_url(url, **options):
            calls.append(("serial_for_url", options.get("do_not_open"), options.get("exclusive")))
            return Port()

    SerialTransport.open("/dev/ttyUSB7", reset=False, serial_module=Module)
    assert calls == [("serial_for_url", True, True), ("dtr", True), ("rts", True), ("open",)]
    calls.clear()
    SerialTransport.open("/dev/ttyUSB7", serial_module=Module)
    assert calls == [("serial_for_url", True, True), ("open",)]


def test_reset_option_in_the_address(monkeypatch):
    seen = {}

    def fake_open(url, baud=115200, reset=True):
        seen.update(url=url, reset=reset)
        raise DeviceError("stop here")

    monkeypatch.setattr(SerialTransport, "open", staticmethod(fake_open))
    with pytest.raises(DeviceError, match="stop here"):
        open_board("serial:///dev/ttyUSB0?reset=no")
    assert seen == {"url": "/dev/ttyUSB0", "reset": False}
    with pytest.raises(DeviceError, match="reset must be yes or no"):
        open_board("serial:///dev/ttyUSB0?reset=maybe")


def test_a_second_open_of_the_same_port_is_refused_as_busy():
    with FakeMotionCalBoard(still_source(), rate_hz=100.0) as fake:
        first = SerialTransport.open(fake.port)
        try:
            with pytest.raises(DeviceError, match="is busy; close the other program"):
                SerialTransport.open(fake.port)
        finally:
            first.close()


def test_a_board_that_stops_reading_cannot_hang_a_write(monkeypatch):
    """pyserial's flush() is tcdrain(), which waits as long as the bytes stay queued (a CDC board whose sketch does
    not read): the wait is bounded."""

    class StuckPort:
        port = "/dev/ttyACM9"
        out_waiting = 64

        def fileno(self):
            return 99

        def write(self, data):
            return len(data)

        def flush(self):
            raise AssertionError("tcdrain would block here for as long as the board does not read")

    monkeypatch.setattr(serial_transport, "FLUSH_TIMEOUT_S", 0.2)
    transport = SerialTransport(StuckPort())
    start = time.monotonic()
    with pytest.raises(DeviceTimeout, match="did not take the bytes"):
        transport.write(b"\x00" * 8)
    assert time.monotonic() - start < 1.0


def test_text_lines_before_a_frame_do_not_spoil_it():
    frame = m.encode_message(m.Identify(1, 1), 7)
    text = TextLines()
    out = text.feed(b"ets Jun  8 2016 00:22:57\r\n") + text.feed(b"Booting v1\r\n" + frame)
    assert out == frame and text.lines == ["ets Jun  8 2016 00:22:57", "Booting v1"]
    assert len(FrameDecoder().feed(out)) == 1


def test_protocol_magcal_on_a_motioncal_sketch_says_so():
    with FakeMotionCalBoard(still_source(), rate_hz=100.0) as fake:
        with pytest.raises(DeviceError, match="prints MotionCal Raw: lines, not the magcal protocol"):
            open_board(f"serial://{fake.port}?protocol=magcal")


def test_reset_no_clears_hupcl_so_closing_leaves_dtr_up():
    """What resets an AVR or ESP32 board is DTR's edge; with HUPCL clear the close leaves DTR asserted, so the next
    open makes none (`stty -hupcl`)."""
    import termios

    from tests.doubles.pseudo_terminal import close_fds, open_raw_pty

    master, slave = open_raw_pty()
    try:
        path = os.ttyname(slave)
        transport = SerialTransport.open(path, reset=False)
        assert not termios.tcgetattr(transport.port.fileno())[2] & termios.HUPCL
        transport.close()
        transport = SerialTransport.open(path)   # reset=yes leaves the port's setting alone
        transport.close()
    finally:
        close_fds(master, slave)
