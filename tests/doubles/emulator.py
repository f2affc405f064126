"""Build and run the C reference `board_emulator` (firmware_protocol/c) on a pseudo-terminal.

    with EmulatorProcess(recording="rec.csv") as emu:
        board = open_board(emu.port)

The emulator prints its pty slave path as the first line of stdout; it exits when the host closes the port or on
SIGTERM. Building needs a C compiler and make; `emulator_path()` returns None when they are missing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

C_DIR = Path(__file__).resolve().parents[2] / "firmware_protocol" / "c"


def emulator_path(build_dir: str | os.PathLike | None = None) -> Path | None:
    """Path of a freshly built board_emulator (make is incremental), or None when it cannot be built here."""
    if not (C_DIR / "board_emulator.c").exists() or not shutil.which("make") or not (
            shutil.which("cc") or shutil.which("gcc")):
        return None
    build = Path(build_dir) if build_dir else Path(tempfile.gettempdir()) / "magcal-emulator-build"
    result = subprocess.run(["make", "-s", "-C", str(C_DIR), "emulator", f"BUILD={build}"],
                            capture_output=True, text=True, timeout=300)
    binary = build / "board_emulator"
    if result.returncode != 0 or not binary.exists():
        return None
    return binary


class EmulatorProcess:
    """The C board emulator on a pty; `port` is the slave path. Extra command-line options go in `args`."""

    def __init__(self, binary: str | os.PathLike | None = None, recording=None, flash=None, fast=False, args=()):
        self.binary = Path(binary) if binary else emulator_path()
        if self.binary is None:
            raise RuntimeError("the C board emulator cannot be built here (needs make and a C compiler)")
        cmd = [str(self.binary), "--pty"]
        if recording:
            cmd += ["--recording", str(recording)]
        if flash:
            cmd += ["--flash", str(flash)]
        if fast:
            cmd.append("--fast")
        self.cmd = cmd + [str(a) for a in args]
        self.process = None
        self.port = None

    def start(self) -> "EmulatorProcess":
        self.process = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.process.stdout.readline().strip()
        if not line.startswith("/dev/"):
            err = self.process.stderr.read() if self.process.poll() is not None else ""
            self.stop()
            raise RuntimeError(f"board_emulator did not print a pty path (got {line!r}; {err.strip()})")
        self.port = line
        return self

    def stop(self) -> int | None:
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        for stream in (self.process.stdout, self.process.stderr):
            if stream:
                stream.close()
        return self.process.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
