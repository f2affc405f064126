"""A seeded interruption campaign: `magcal calibrate --yes` in a subprocess (so the signals are real), stopped by
SIGINT, SIGTERM, SIGHUP or SIGKILL at a random moment, against three boards:

- "emulator": the C reference board emulator (firmware_protocol/c) with a flash file: staged writes, a power-safe
  commit;
- "motioncal": the MotionCal sketch fake (tests/doubles/motioncal_board.py): one packet, stored on receipt;
- "ardupilot": the ArduPilot vehicle fake (tests/doubles/ardupilot_vehicle.py): one PARAM_SET per value, each
  saved at once, so a cut-short write can leave a mix.

Each case first runs once without a signal (the baseline: how long the session takes, and how long from the
backup file's appearance to the end, the write window). A run's moment is then, by a seeded draw, either anywhere
in the session (a quarter of the runs) or inside the write window (the rest): measured from the moment the
backup file appears, which is just before the first value goes to the board (early moments weigh more there).

After each run the board is read in this process and classified against the calibration it held before ("old")
and the one the run saved to write ("new"). A journal left behind is then shown to `magcal read` (a new
subprocess, the same user data folder), whose message must name the state, and when the board holds a mix the
exact `magcal restore ... --yes` command it prints is run; the board must then hold its old calibration
("repaired"). Every backup a run names must exist, and every exit code must be one of the README's table
(SIGKILL's is the kernel's, -9, not magcal's).

Used by tests/magcal/test_interruptions.py (a few seeded runs per case) and bench/interruptions.py (50 per case,
by hand).
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from devices.registry import open_board
from magcal.calibration import Calibration
from magcal.exit_codes import CODES
from magcal.writeback import _echo_decimals, calibration_to_record, record_differences

REPO = Path(__file__).resolve().parents[2]
SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGHUP": signal.SIGHUP, "SIGKILL": signal.SIGKILL}
TABLE_CODES = {int(code) for code in CODES.values()}
EARTH_FIELD = {"emulator": "48,62", "motioncal": "48,62", "ardupilot": "48,62"}
RUN_TIMEOUT_S = 180.0


@dataclass
class Outcome:
    device: str
    signal: str
    seed: int
    moment: str                 # "session" or "write"
    delay_s: float
    sent: bool                  # the signal was sent before the process ended by itself
    exit_code: int
    state: str                  # old / new / repaired / mixed / unknown
    problems: list = field(default_factory=list)
    note: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems


# --- the boards ----------------------------------------------------------------------------------------------


def _simulated_turn(still_s, turn_s, end_still_s, seed=3):
    from devices.simulated.hand import Still, Turn
    from devices.simulated.simulate import BoardSimulator

    board = BoardSimulator("A", seed=seed)
    board.script.extend([Still(still_s), Turn(360.0, duration_s=turn_s), Still(end_still_s)])
    columns = board.read()
    return {k: columns[k] for k in ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")}


class EmulatorCase:
    """The C emulator: each opening is a new emulator process on the same flash file (it exits when the host
    closes the port), as a board power-cycled between runs keeps its flash."""

    name = "emulator"

    def __init__(self, work: Path, binary):
        from magcal.recording import Recording, write_recording

        self.binary = binary
        self.work = work
        self.csv = work / "turn.csv"
        write_recording(self.csv, Recording.from_columns(_simulated_turn(4.0, 20.0, 4.0)))
        self.template = work / "flash-template.bin"
        self._emu = None
        with self._start(self.template) as emu:   # a board that holds a calibration already (the "old" one)
            board = open_board(emu.port)
            from magcal.writeback import write_calibration

            write_calibration(board, old_calibration(), backup_dir=work / "setup-backups",
                              journal_dir=work / "setup-journal")
            board.close()

    def _start(self, flash):
        from tests.doubles.emulator import EmulatorProcess

        return EmulatorProcess(self.binary, recording=self.csv, flash=flash, fast=True)

    def fresh(self, run_dir: Path) -> None:
        self.flash = run_dir / "flash.bin"
        shutil.copy(self.template, self.flash)

    def start(self) -> str:
        self._emu = self._start(self.flash).start()
        return self._emu.port

    def stop(self) -> None:
        if self._emu is not None:
            self._emu.stop()
            self._emu = None


class HeldSource:
    """A recorded motion that starts when released: until then the board lies still at the recording's first
    reading. A sketch streams from power-on, and the session's person starts moving when asked, not when the
    program happens to have started (which takes seconds on a busy machine)."""

    def __init__(self, source):
        self.source = source
        self.released_at = None
        self._last_t = 0.0
        self._first = source.read_until(0.0)

    def release(self) -> None:
        """The motion starts now (at the board's current loop time)."""
        self.released_at = self._last_t

    def read_until(self, t: float):
        self._last_t = t
        if self.released_at is None:
            return self._first
        return self.source.read_until(t - self.released_at)


class MotionCalCase:
    """The MotionCal sketch fake in this process, on a pty the subprocess opens; it streams in real time, the
    recorded motion starting once the CLI has identified the board."""

    name = "motioncal"

    def __init__(self, work: Path):
        self.columns = _simulated_turn(5.0, 14.0, 6.0)
        self.fake = None
        self.source = None

    def fresh(self, run_dir: Path) -> None:
        from devices.simulated.board import RecordingSource
        from tests.doubles.motioncal_board import FakeMotionCalBoard

        if self.fake is not None:
            self.fake.stop()
        self.source = HeldSource(RecordingSource(self.columns))
        self.fake = FakeMotionCalBoard(self.source, rate_hz=100.0, echo_on_receipt=True).start()

    def release(self) -> None:
        """The CLI printed its first line (it identified the board): the person starts the recorded motion."""
        if self.source.released_at is None:
            self.source.release()

    def start(self) -> str:
        return self.fake.port

    def stop(self) -> None:
        pass

    def close(self) -> None:
        if self.fake is not None:
            self.fake.stop()
            self.fake = None


def uart_vehicle_class():
    """The fake vehicle, streaming only while its serial port has room.

    ArduPilot sends a stream message only when the link has transmit space for it and skips it otherwise
    (GCS_MAVLINK's txspace checks, AP_HAL UARTDriver::txspace), while parameters wait in a queue until there is
    room (GCS_Param's queued_param_send); so a vehicle whose ground station was killed mid-stream does not queue
    minutes of RAW_IMU before the next one's parameter replies. The fake queues everything, so this skips stream
    messages once its queue holds TX_BUFFER bytes.
    """
    from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle

    class UartVehicle(FakeArduPilotVehicle):
        TX_BUFFER = 65536  # bytes; seconds of the stream at 4x speed

        def _send_imu(self, *args):
            if self.link in ("pty", "tcp") and len(self._out) > self.TX_BUFFER:
                return  # no room: the stream message is skipped, as ArduPilot skips it
            super()._send_imu(*args)

    return UartVehicle


class ArduPilotCase:
    """The ArduPilot vehicle fake in this process, on a pty; its clock runs 4 times the wall clock (faster, it
    cannot send every sample on a busy machine)."""

    name = "ardupilot"

    def __init__(self, work: Path, vehicle_class=None):
        self.vehicle_class = vehicle_class or uart_vehicle_class()
        self.vehicle = None

    def fresh(self, run_dir: Path) -> None:
        if self.vehicle is not None:
            self.vehicle.close()
        self.vehicle = self.vehicle_class(link="pty", place="B", seed=0, speed=4, script="still:6,turn:360:15")

    def start(self) -> str:
        return f"mavlink://{self.vehicle.address}"

    def stop(self) -> None:
        pass

    def close(self) -> None:
        if self.vehicle is not None:
            self.vehicle.close()
            self.vehicle = None


def old_calibration() -> Calibration:
    """What the emulator holds before each run: an ellipsoid calibration unlike any the session fits."""
    import numpy as np

    cal = Calibration.identity(field_uT=48.0, dip_deg=62.0)
    cal.method = "ellipsoid"
    cal.hard_iron = np.array([11.0, -7.5, 3.25])
    cal.soft_iron = np.array([[1.02, 0.01, 0.0], [0.01, 0.97, -0.02], [0.0, -0.02, 1.01]])
    return cal


# --- one run -------------------------------------------------------------------------------------------------


def _as_from_a_terminal():
    """In the child: SIGINT and SIGHUP as a shell's foreground job gets them (a background or nohup'ed parent,
    such as this bench run with `&`, hands them down ignored)."""
    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
        signal.signal(signum, signal.SIG_DFL)


def magcal_env(tree: Path, user_data: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTHONPATH")}
    env.update({"PYTHONPATH": str(tree), "XDG_DATA_HOME": str(user_data), "PYTHONUNBUFFERED": "1"})
    return env


def run_magcal(tree: Path, user_data: Path, *args, timeout=RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    # cwd: `python -m` puts the working folder first on sys.path, so it must be the tree meant
    return subprocess.run([sys.executable, "-m", "magcal", *map(str, args)], env=magcal_env(tree, user_data),
                          cwd=tree, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)


def read_state(case, address: str, old_record, new_cal: Calibration | None) -> tuple[str, object]:
    """"old", "new" or "mixed", by reading the board in this process."""
    board = open_board(address)
    try:
        now = board.get_calibration("active")
        echo = _echo_decimals(board)
    finally:
        board.close()
    if new_cal is not None and not record_differences(calibration_to_record(new_cal), now, echo_decimals=echo):
        return "new", now
    if not record_differences(old_record, now, echo_decimals=echo):
        return "old", now
    return "mixed", now


def calibrate_once(case, tree: Path, run_dir: Path, *, sig: str | None, moment: str = "write", delay_s: float = 0.0,
                   timeout=RUN_TIMEOUT_S) -> dict:
    """One `magcal calibrate --yes` with a signal at the moment asked; returns what happened."""
    out, user_data = run_dir / "out", run_dir / "user-data"
    address = case.start()
    args = [sys.executable, "-m", "magcal", "calibrate", address, "--yes", "--out", str(out), "--verify-time", "1",
            "--earth-field", EARTH_FIELD[case.name]]
    started = time.monotonic()
    proc = subprocess.Popen(args, env=magcal_env(tree, user_data), cwd=tree, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_as_from_a_terminal)
    lines = {"stdout": [], "stderr": []}
    readers = [threading.Thread(target=lambda s=stream, k=key: lines[k].extend(s), daemon=True)
               for key, stream in (("stdout", proc.stdout), ("stderr", proc.stderr))]
    for reader in readers:
        reader.start()
    backup_seen, first_line, sent = None, None, False
    try:
        while proc.poll() is None and time.monotonic() - started < timeout:
            now = time.monotonic()
            if first_line is None and lines["stdout"]:   # "Step 1/8": magcal's own code runs from here on
                first_line = now
                if hasattr(case, "release"):
                    case.release()
            if backup_seen is None and out.is_dir() and any(out.glob("backup-*.json")):
                backup_seen = now
            mark = first_line if moment == "session" else backup_seen
            if sig and not sent and mark is not None and now >= mark + delay_s:
                proc.send_signal(SIGNALS[sig])
                sent = True
            time.sleep(0.002)
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        for reader in readers:
            reader.join(timeout=10)
    finally:
        case.stop()
    ended = time.monotonic()
    return {"exit_code": proc.returncode, "stdout": "".join(lines["stdout"]), "stderr": "".join(lines["stderr"]),
            "sent": sent, "duration_s": ended - (first_line or started),
            "write_window_s": ended - backup_seen if backup_seen else None, "out": out, "user_data": user_data,
            "address": address}


def _new_calibration(out: Path) -> Calibration | None:
    files = sorted(out.glob("calibration-*.json")) if out.is_dir() else []
    return Calibration.load(files[-1]) if files else None


def _named_backups(text: str) -> list[Path]:
    return [Path(p) for p in re.findall(r"(/\S+/backup-[^\s;,)]+\.json)", text)]


def judge(case, tree: Path, run: dict, old_record, sig: str) -> tuple[str, list, str]:
    """Classify the board after a run and repair it through the journal when needed: (state, problems, note)."""
    problems = []
    code = run["exit_code"]
    if sig == "SIGKILL" and run["sent"]:
        if code not in (-signal.SIGKILL, *TABLE_CODES):
            problems.append(f"exit {code}")
    elif code not in TABLE_CODES:
        problems.append(f"exit {code} is not in the README table")
    if code == 70:
        problems.append("crash (exit 70)")
    if "Traceback" in run["stderr"]:
        problems.append("traceback")
    text = run["stdout"] + run["stderr"]
    for path in _named_backups(text):
        if not path.exists():
            problems.append(f"the backup {path} named in the output does not exist")
    out = run["out"]
    backups = sorted(out.glob("backup-*.json")) if out.is_dir() else []
    new_cal = _new_calibration(out)
    address = case.start()
    try:
        state, _ = read_state(case, address, old_record, new_cal)
    finally:
        case.stop()
    if state != "old" and not backups:
        problems.append("the board changed but no backup exists")
    journals = [p for p in (run["user_data"] / "magcal" / "journal").glob("journal-*.json")
                if not p.name.endswith(".new.json")]
    note = ""
    if journals:
        address = case.start()
        try:
            read = run_magcal(tree, run["user_data"], "read", address)
        finally:
            case.stop()
        message = read.stderr
        expect = {"old": "still holds its previous calibration", "new": "is in force",
                  "mixed": "holds neither"}[state]
        if "was cut short" not in message or expect not in message:
            problems.append(f"`magcal read` after the run did not name the state {state}: {message.strip()[:300]}")
        note = "journal"
        if state == "mixed":
            match = re.search(r"`(magcal restore \S+ \S+ --yes)`", message)
            if not match:
                problems.append("no restore command was printed for the mixed board")
            else:
                address = case.start()
                try:
                    fix = run_magcal(tree, run["user_data"], *match.group(1).split()[1:])
                finally:
                    case.stop()
                if fix.returncode != 0:
                    problems.append(f"the printed restore failed: exit {fix.returncode} {fix.stderr.strip()[:200]}")
                address = case.start()
                try:
                    after, _ = read_state(case, address, old_record, new_cal)
                finally:
                    case.stop()
                if after == "old":
                    state = "repaired"
                else:
                    problems.append(f"after the printed restore the board holds {after}")
    if state == "mixed":
        problems.append("the board holds a mix of old and new")
    return state, problems, note


class Campaign:
    """Runs the cases; `tree` is the magcal checkout the subprocesses import (this one, or another to compare)."""

    def __init__(self, work: Path | None = None, tree: Path = REPO, emulator_binary=None, log=None):
        self.work = Path(work or tempfile.mkdtemp(prefix="magcal-interruptions-"))
        self.tree = Path(tree)
        self.emulator_binary = emulator_binary
        self.log = log or (lambda text: None)
        self.cases = {}

    def case(self, name):
        if name not in self.cases:
            folder = self.work / name
            folder.mkdir(parents=True, exist_ok=True)
            if name == "emulator":
                self.cases[name] = EmulatorCase(folder, self.emulator_binary)
            elif name == "motioncal":
                self.cases[name] = MotionCalCase(folder)
            else:
                self.cases[name] = ArduPilotCase(folder)
        return self.cases[name]

    def old_record(self, case):
        case.fresh(self.work)
        address = case.start()
        try:
            board = open_board(address)
            try:
                return board.get_calibration("active")
            finally:
                board.close()
        finally:
            case.stop()

    def baseline(self, name) -> dict:
        case = self.case(name)
        run_dir = self.work / name / "baseline"
        run_dir.mkdir(parents=True, exist_ok=True)
        case.fresh(run_dir)
        run = calibrate_once(case, self.tree, run_dir, sig=None)
        self.log(f"{name}: baseline exit {run['exit_code']} in {run['duration_s']:.1f} s, write window "
                 f"{run['write_window_s']}")
        return run

    def run(self, name: str, signals=tuple(SIGNALS), runs: int = 3, seed: int = 0, write_share: float = 0.75,
            window: float | None = None):
        """`window` given: no baseline run, and every moment falls in that many seconds after the backup."""
        case = self.case(name)
        old_record = self.old_record(case)
        if window is None:
            for _ in range(3):   # a busy machine can starve a session into a timeout; the baseline must be clean
                base = self.baseline(name)
                if base["exit_code"] == 0:
                    break
            if base["exit_code"] != 0:
                raise RuntimeError(f"{name}: the uninterrupted baseline failed (exit {base['exit_code']}): "
                                   f"{base['stderr'][-500:]}")
            window = max(0.05, base["write_window_s"] or 0.5)
        else:
            base, write_share = {"duration_s": 0.0}, 1.0
        outcomes = []
        for sig in signals:
            rng = random.Random(f"{seed}-{name}-{sig}")
            for i in range(runs):
                moment = "write" if rng.random() < write_share else "session"
                # inside the write window, early moments weigh more (u squared): the values go to the board in its
                # first part, the verify stream and the summary fill the rest
                delay = window * rng.random() ** 2 if moment == "write" else rng.uniform(0.0, base["duration_s"])
                run_dir = self.work / name / f"{sig}-{i}"
                run_dir.mkdir(parents=True, exist_ok=True)
                case.fresh(run_dir)
                run = calibrate_once(case, self.tree, run_dir, sig=sig, moment=moment, delay_s=delay)
                try:
                    state, problems, note = judge(case, self.tree, run, old_record, sig)
                except Exception as exc:  # noqa: BLE001 - a board that cannot be read back is a finding, not a stop
                    state, problems, note = "unknown", [f"the board could not be read back: {exc}"], ""
                outcome = Outcome(name, sig, i, moment, round(delay, 3), run["sent"], run["exit_code"], state,
                                  problems, note)
                outcomes.append(outcome)
                self.log(json.dumps(outcome.__dict__))
        return outcomes

    def close(self):
        for case in self.cases.values():
            if hasattr(case, "close"):
                case.close()


def tally(outcomes) -> dict:
    """Per device and signal: runs, signals sent, each final state, and the failures."""
    table = {}
    for o in outcomes:
        row = table.setdefault(f"{o.device} {o.signal}", {"runs": 0, "sent": 0, "old": 0, "new": 0, "repaired": 0,
                                                          "mixed": 0, "failed": 0})
        row["runs"] += 1
        row["sent"] += o.sent
        row[o.state if o.state in row else "mixed"] += 1
        row["failed"] += not o.ok
    return table
