"""The write journal: what a write into a board was about to do, kept on disk until the board is known to hold a
whole calibration again.

A board without an atomic commit (an ArduPilot vehicle takes one PARAM_SET per value and saves each at once; a
MotionCal sketch stores each packet on receipt) can be left holding part of a new calibration when magcal is
killed (SIGKILL, a power cut of the host) or the board dies mid-write. No signal handler can help there, so before
the first value is written the journal records, durably (magcal.outputs: a temporary file, fsync, atomic rename,
fsync of the folder):

- the board (address, name, kind, uid) and the command that wrote,
- the old calibration: the backup file's path and the record the board held,
- the new one: its record, and the calibration itself as a file that `magcal flash` takes.

The write-back removes the journal once the board holds exactly the new calibration (verified) or exactly the old
one (reverted and read back). A journal found later means the write was cut short: magcal.repair compares what
the board holds with both records and offers to finish or revert.

The journals live in the user data folder (magcal.paths.default_journal_dir), not in a session's --out folder, so
that the next run against the board finds them whatever folder it is given.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from dataclasses import dataclass, fields
from datetime import datetime, timezone
from pathlib import Path

from firmware_protocol.record import CalibrationRecord

from magcal.outputs import _fsync_folder, write_text
from magcal.paths import default_journal_dir

FORMAT_VERSION = 1
PREFIX = "journal-"


@dataclass
class Journal:
    """One write in progress, as read back from its file."""

    path: Path
    created_utc: str
    command: str
    device: dict            # address, name, kind, uid
    backup: str             # the backup of the old calibration (every parameter a vehicle keeps, too)
    old: dict | None        # the record the board held (None: it held none)
    new: dict               # the record being written
    new_file: str           # the new calibration as a calibration file (for `magcal flash`)
    pid: int = 0

    @property
    def old_record(self) -> CalibrationRecord | None:
        return None if self.old is None else _record(self.old)

    @property
    def new_record(self) -> CalibrationRecord:
        return _record(self.new)

    @property
    def address(self) -> str:
        return self.device.get("address") or self.device.get("name") or "DEVICE"


def _record(data: dict) -> CalibrationRecord:
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return CalibrationRecord(**values)


def record_fields(record: CalibrationRecord | None) -> dict | None:
    """A record as JSON-ready fields."""
    if record is None:
        return None
    return {f.name: (list(v) if isinstance(v := getattr(record, f.name), tuple) else v) for f in fields(record)}


def device_key(device: dict) -> str:
    """What one board is known by across runs: its uid; a board without one (a MotionCal sketch) by its kind and
    the name its driver gives it, which names the port."""
    if device.get("uid"):
        return f"uid:{device['uid']}"
    return f"name:{device.get('kind', '')}:{device.get('name', '')}"


def _file_stem(device: dict) -> str:
    digest = hashlib.sha256(device_key(device).encode()).hexdigest()[:12]
    now = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    return f"{PREFIX}{digest}-{now}-{os.getpid()}"


def begin(device: dict, *, command: str, backup: Path, old: CalibrationRecord | None, new: CalibrationRecord,
          new_calibration, directory: Path | None = None) -> Journal:
    """Write the journal of a write about to start (durably, before anything goes to the board)."""
    directory = Path(directory) if directory is not None else default_journal_dir()
    directory.mkdir(parents=True, exist_ok=True)
    stem = _file_stem(device)
    new_file = directory / f"{stem}.new.json"
    new_calibration.save(new_file)
    entry = Journal(path=directory / f"{stem}.json",
                    created_utc=datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
                    command=command, device=dict(device), backup=str(Path(backup).resolve()),
                    old=record_fields(old), new=record_fields(new), new_file=str(new_file.resolve()),
                    pid=os.getpid())
    body = {"format": "magcal-write-journal", "format_version": FORMAT_VERSION,
            **{k: (str(v) if isinstance(v, Path) else v) for k, v in entry.__dict__.items() if k != "path"}}
    write_text(entry.path, json.dumps(body, indent=2) + "\n")
    return entry


def clear(entry: Journal) -> None:
    """The board holds a whole calibration again: the journal (and its copy of the new calibration) go."""
    for path in (entry.path, Path(entry.new_file)):
        with contextlib.suppress(OSError):  # one left behind is found next time and found settled
            path.unlink()
    _fsync_folder(entry.path.parent)


def load(path: Path) -> Journal | None:
    """The journal in `path`, or None when it is not one magcal can read (a newer format, a torn copy)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("format") != "magcal-write-journal" or data.get("format_version") != FORMAT_VERSION:
            return None
        return Journal(path=Path(path), created_utc=data["created_utc"], command=data["command"],
                       device=data["device"], backup=data["backup"], old=data["old"], new=data["new"],
                       new_file=data["new_file"], pid=int(data.get("pid", 0)))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def pending(device: dict, directory: Path | None = None) -> list[Journal]:
    """The journals of writes into this board that never finished, the newest first."""
    directory = Path(directory) if directory is not None else default_journal_dir()
    if not directory.is_dir():
        return []
    key = device_key(device)
    found = []
    for path in directory.glob(f"{PREFIX}*.json"):
        if path.name.endswith(".new.json"):
            continue
        entry = load(path)
        if entry is not None and device_key(entry.device) == key:
            found.append(entry)
    return sorted(found, key=lambda e: e.path.name, reverse=True)
