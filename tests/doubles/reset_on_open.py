"""A pseudo-terminal in front of another fake board's pty that resets the board each time the host opens it.

Opening a serial port asserts DTR and RTS; on an Uno, Nano or Mega (through the 16U2, an FTDI or a CH340) and on
most ESP32 boards that pulses the reset line. The bootloader then runs for a while and swallows what the host
sends, and the sketch starts by printing a banner. This relay plays that: while no host has the port open it
waits; when one opens it (the pty master stops reporting a hang-up), it starts `boot_s` of boot window in which
bytes in either direction are dropped, then writes `banner` and relays bytes both ways until the host closes the
port again (the next open resets again). A pty carries no modem lines, so `resets_on_open=False` stands for a
board opened with DTR held low (or one that does not reset).

    with FakeMotionCalBoard(source) as board, ResetOnOpen(board.port, boot_s=1.0) as port:
        open_board(port.port)
    fake = FakeMotionCalBoard(source)                     # or: the sketch starts when the first boot is over
    with ResetOnOpen(fake.port, on_boot=fake.start) as port: ...
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

from tests.doubles.pseudo_terminal import close_fds, open_raw_pty


class ResetOnOpen:
    def __init__(self, inner_port: str, boot_s: float = 1.0, banner: bytes = b"\r\nBoard booting, v1.2\r\n",
                 resets_on_open: bool = True, on_boot=None):
        self.on_boot = on_boot       # called once when the first boot ends: the sketch starts running then
        self.boot_s = float(boot_s)
        self.banner = banner
        self.resets_on_open = resets_on_open
        self.resets = 0              # how many times the host's open reset the board
        self.bytes_eaten = 0         # host bytes the bootloader swallowed
        self._inner = os.open(inner_port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._inner)
        self._master, slave = open_raw_pty()
        self.port = os.ttyname(slave)
        os.close(slave)              # so the master sees a hang-up until the host opens the port
        os.set_blocking(self._master, False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="reset-on-open", daemon=True)

    def start(self) -> "ResetOnOpen":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        close_fds(self._master, self._inner)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _host_has_it_open(self, poller) -> bool:
        return not any(event & select.POLLHUP for _, event in poller.poll(0))

    def _run(self) -> None:
        poller = select.poll()
        poller.register(self._master, select.POLLIN | select.POLLHUP)
        was_open = False
        boot_until = 0.0
        banner_due = False
        while not self._stop.is_set():
            now = time.monotonic()
            is_open = self._host_has_it_open(poller)
            if is_open and not was_open and self.resets_on_open:
                self.resets += 1
                boot_until, banner_due = now + self.boot_s, True
            was_open = is_open
            booting = now < boot_until
            from_board = self._read(self._inner)
            from_host = self._read(self._master) if is_open else b""
            if booting:
                self.bytes_eaten += len(from_host)
            elif is_open:
                if banner_due:
                    if self.on_boot is not None:
                        self.on_boot()
                        self.on_boot = None
                    self._write(self._master, self.banner)
                    banner_due = False
                self._write(self._master, from_board)
                self._write(self._inner, from_host)
            if not from_board and not from_host:
                select.select([self._inner] + ([self._master] if is_open else []), [], [], 0.005)

    @staticmethod
    def _read(fd) -> bytes:
        try:
            return os.read(fd, 4096)
        except (BlockingIOError, OSError):
            return b""

    @staticmethod
    def _write(fd, data: bytes) -> None:
        while data:
            try:
                data = data[os.write(fd, data):]
            except BlockingIOError:
                time.sleep(0.001)
            except OSError:
                return
