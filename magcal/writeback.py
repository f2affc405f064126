"""Writing a calibration into a board and proving it arrived.

    1 backup      what the board holds now goes to a JSON file (Calibration format) before anything is written
    2 stage       set_calibration, retried up to `attempts` times on a NAK that a retry can cure or on a timeout
    3 read back   the staged record (the active one on boards that store on receipt) must equal what was sent
    4 commit      only after a good read-back, unless commit=False
    5 read back   "active" and "stored" must equal what was sent once more

Between the backup and the first value sent, a write journal (magcal.journal) records the board, the old and the
new calibration, durably; it is removed once the board holds exactly one of them again, so a journal found later
(magcal.repair) means a write that SIGKILL or a dying board cut short.

Any failure before the commit reverts the board, so it stays on its previous calibration, and raises
WriteBackError (exit 3) saying what happened and where the board stands. A stop signal (Ctrl-C, and SIGTERM and
SIGHUP alike, magcal.signals) before the commit reverts and raises WriteInterrupted, a KeyboardInterrupt whose
`report` says where the board stands; after the commit it says that the new calibration is in force.

The record stores binary32, so read-backs are compared with float32 tolerance; a MotionCal sketch
echoes its calibration with 3 and 4 decimals, so there the tolerance is the echo's rounding.
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass, fields
from datetime import datetime, timezone
from pathlib import Path

from devices import errors as dev
from devices.capabilities import Capability
from firmware_protocol.errors import ErrorCode
from firmware_protocol.record import CalibrationRecord, RecordError

from magcal import journal
from magcal.bounds import check_bounds
from magcal.calibration import Calibration, CalibrationError
from magcal.errors import (DEVICE_FAILURES, BoardError, CalibrationRefused, OutputError, UsageError, device_errors,
                           device_failure_message)
from magcal.signals import interrupt_on_signals, shielded

# A binary64 value and its nearest binary32 differ by at most 2**-24 of the value; allow twice that.
FLOAT32_REL = 2.0 ** -23
# NAK codes that no retry can cure: the same request gets the same answer.
PERMANENT_CODES = frozenset({"OUT_OF_RANGE", "UNKNOWN_TYPE", "UNSUPPORTED_VERSION", "BAD_LENGTH"})
_FLOAT_FIELDS = ("hard_iron_uT", "soft_iron", "deviation_deg", "field_uT", "dip_deg", "quality_deg")
_EXACT_FIELDS = ("format_version", "method", "flags", "timestamp")
IRON_ONLY = "iron-only"  # record_differences: compare hard and soft iron only


class WriteBackError(BoardError):
    """Writing a calibration into a board failed; the message says what happened and where the board stands."""

    def __init__(self, message, *, backup_path=None, committed=False):
        super().__init__(message)
        self.backup_path = backup_path
        self.committed = committed


class WriteInterrupted(KeyboardInterrupt):
    """A stop signal (Ctrl-C, SIGTERM, SIGHUP) cut a write short; `report` says where the board stands now, after
    what was half-done was put back (or that the new calibration was already in force)."""

    def __init__(self, cause: BaseException, report: str, backup_path, *, committed: bool):
        super().__init__(report)
        self.signal_name = getattr(cause, "signal_name", "SIGINT")
        self.report = report
        self.backup_path = backup_path
        self.committed = committed


@dataclass
class WriteResult:
    backup_path: Path               # the board's previous calibration, written before anything else
    attempts: int                   # set_calibration calls it took (1 when the first one was taken)
    verified: bool                  # every read-back matched what was written
    committed: bool                 # the calibration is persistent (False with commit=False)
    record: CalibrationRecord       # the record the board holds now, as read back


# --- conversions ----------------------------------------------------------------------------------------------


def calibration_to_record(cal: Calibration) -> CalibrationRecord:
    """The record a board stores for `cal`; a calibration a board would refuse raises CalibrationRefused (exit 1)."""
    record = CalibrationRecord(**cal.to_record_fields())
    try:
        record.validate()
    except RecordError as exc:
        raise CalibrationRefused(f"This calibration cannot be written to a board: {_clause(exc)}.") from None
    return record


def record_to_calibration(record: CalibrationRecord, device: dict | None = None) -> Calibration:
    """The Calibration a board's record stands for (heading mode from the method; unknown field/dip become NaN)."""
    return Calibration.from_record_fields({f.name: getattr(record, f.name) for f in fields(record)}, device=device)


def board_identity(board) -> dict:
    """name, kind, firmware and uid of a board, for calibration files and output."""
    info = board.info
    return {"name": info.name, "kind": info.kind, "firmware": info.firmware, "uid": info.uid}


def board_label(board) -> str:
    """What files about a board are named after: its uid, else its kind (never the port it happens to be on)."""
    return _safe(board.info.uid or board.info.kind or "board")


def read_calibration(board, which: str = "active") -> Calibration | None:
    """The calibration the board holds ("active", "staged" or "stored"), or None when it holds none there."""
    with device_errors():
        record = board.get_calibration(which)
    if record is None:
        return None
    try:
        return record_to_calibration(record, device={**board_identity(board), "which": which})
    except CalibrationError as exc:
        raise BoardError(f"{board.info.name} holds a {which} calibration that magcal cannot read "
                         f"({_clause(exc)}).") from None


# --- backup ---------------------------------------------------------------------------------------------------


def backup_calibration(board, directory) -> Path:
    """Save what the board holds in force now as a calibration file named with its uid and the UTC time."""
    return _backup(board, directory)[0]


def _backup(board, directory) -> tuple[Path, CalibrationRecord | None]:
    with device_errors():
        record = board.get_calibration("active")
    now = datetime.now(timezone.utc).replace(microsecond=0)
    device = {**board_identity(board), "which": "active", "backup_utc": now.isoformat().replace("+00:00", "Z")}
    with device_errors():  # what a board keeps beside the record, e.g. a vehicle's COMPASS_* set
        device.update(board.backup_state())
    if record is None:  # nothing in force means no correction: the identity calibration restores that
        device["held"] = "nothing"
        cal = Calibration.identity()
        cal.device = device
    else:
        try:
            cal = record_to_calibration(record, device=device)
        except CalibrationError as exc:
            raise BoardError(f"{board.info.name} holds a calibration that magcal cannot back up "
                             f"({_clause(exc)}); nothing was written.") from None
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        path = _free_name(directory, f"backup-{board_label(board)}-"
                                     f"{now.strftime('%Y%m%dT%H%M%SZ')}")
        cal.save(path)
    except (OSError, OutputError) as exc:
        reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or exc
        raise OutputError(f"Cannot write the backup into {directory} ({reason}); nothing was "
                         "written to the board, choose another backup directory.") from None
    return path, record


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "board"


def _free_name(directory: Path, stem: str) -> Path:
    """stem.json, or stem-2.json, stem-3.json ... when a backup of the same second exists."""
    path, n = directory / f"{stem}.json", 1
    while path.exists():
        n += 1
        path = directory / f"{stem}-{n}.json"
    return path


# --- comparison -----------------------------------------------------------------------------------------------


def record_differences(wrote: CalibrationRecord, read: CalibrationRecord | None, *, echo_decimals=None) -> list[str]:
    """What differs between a record sent and one read back, as short phrases; [] when they match.

    Floats match within float32 rounding. echo_decimals=(hard/field decimals, soft-iron decimals) compares only
    what a MotionCal sketch keeps (hard iron, soft iron, field) within the rounding of its echo; IRON_ONLY only
    hard and soft iron, in float32 (what an ArduPilot vehicle keeps in its COMPASS_* parameters).
    """
    if read is None:
        return ["the board holds none"]
    out = []
    if echo_decimals is None or echo_decimals == IRON_ONLY:
        names, exact = (_FLOAT_FIELDS, _EXACT_FIELDS) if echo_decimals is None else (("hard_iron_uT", "soft_iron"), ())
        tolerance = {name: 0.0 for name in names}
    else:
        names, exact = ("hard_iron_uT", "field_uT", "soft_iron"), ()
        cal1, cal2 = echo_decimals
        tolerance = {"hard_iron_uT": 0.5 * 10.0 ** -cal1 + 1e-6, "field_uT": 0.5 * 10.0 ** -cal1 + 1e-6,
                     "soft_iron": 0.5 * 10.0 ** -cal2 + 1e-6}
    for name in exact:
        a, b = getattr(wrote, name), getattr(read, name)
        if a != b:
            out.append(f"{name} wrote {a}, read {b}")
    for name in names:
        a, b = getattr(wrote, name), getattr(read, name)
        a, b = (a, b) if isinstance(a, tuple) else ((a,), (b,))
        for i, (x, y) in enumerate(zip(a, b)):
            if not (abs(x - y) <= tolerance[name] + FLOAT32_REL * max(abs(x), abs(y))):  # NaN never matches
                label = name if len(a) == 1 else f"{name}[{i}]"
                out.append(f"{label} wrote {x:.7g}, read {y:.7g}")
    return out


def _echo_decimals(board):
    """The echo rounding of boards that report their calibration as text (MotionCal sketches), IRON_ONLY for
    boards that keep nothing but hard and soft iron, else None."""
    if Capability.KEEPS_IRON_ONLY in board.info.capabilities:
        return IRON_ONLY
    return board.echo_decimals


# --- writing --------------------------------------------------------------------------------------------------


class _Stop(Exception):
    """A step failed before the commit; `what` is the clause that says how."""

    def __init__(self, what):
        super().__init__(what)
        self.what = what


def write_calibration(board, cal: Calibration, *, backup_dir, commit: bool = True, attempts: int = 3,
                      force: bool = False, address: str | None = None, command: str = "write",
                      journal_dir=None) -> WriteResult:
    """Back up, journal, stage, read back, commit, read back (see the module text); raises WriteBackError on
    failure and WriteInterrupted (a KeyboardInterrupt) when a stop signal cuts it short.

    A calibration outside the physical bounds (magcal.bounds) is refused before anything is sent, unless `force`.
    `address` and `command` go into the write journal (magcal.journal), so that the next run can name them.
    """
    if attempts < 1:
        raise UsageError(f"attempts must be at least 1, got {attempts}.")
    check_bounds(cal, force=force)
    record = calibration_to_record(cal)
    name = board.info.name
    if not board.info.can_store:
        raise WriteBackError(f"{name} cannot store a calibration (it has no persistent storage), so nothing was "
                             "written to it and the calibration was saved on the host only; apply it in your "
                             "own code from the calibration file.")
    no_staging = Capability.NO_STAGING in board.info.capabilities
    if no_staging and not commit:
        raise UsageError(f"{name} stores a calibration the moment it receives it, so it cannot be written without "
                         "committing; write it without --no-commit (commit=True).")
    with interrupt_on_signals():
        backup_path, previous = _backup(board, backup_dir)
        entry = _begin_journal(board, address, command, backup_path, previous, record, cal, journal_dir)
        tx = _Transaction(board, record, previous, backup_path, entry)
        return tx.run(attempts, commit, no_staging)


class _Transaction:
    """One write into one board, from the first value sent to the board holding a whole calibration again."""

    def __init__(self, board, record, previous, backup_path, entry):
        self.board, self.record, self.previous = board, record, previous
        self.backup_path, self.entry = backup_path, entry
        self.echo = _echo_decimals(board)
        self.name = board.info.name
        self.restore_hint = f"`magcal restore {backup_path} {_address(entry)}` brings back the previous calibration"
        self.committed = False

    def settled(self) -> None:
        """The board holds exactly the old or exactly the new calibration: the journal is no longer needed."""
        if self.entry is not None:
            journal.clear(self.entry)
            self.entry = None

    def run(self, attempts, commit, no_staging) -> WriteResult:
        board, record, echo, name = self.board, self.record, self.echo, self.name
        used, read = 0, None
        try:
            try:
                used = _stage(board, record, attempts)
                read = _read_back(board, "active" if no_staging else "staged")
                diffs = record_differences(record, read, echo_decimals=echo)
                if diffs:
                    raise _Stop(f"the calibration read back from {name} differs from what was written "
                                f"({'; '.join(diffs[:3])}), so it was not committed")
                if no_staging:   # it is in force already, whole, as the read-back showed
                    self.committed = True
                    self.settled()
                if commit:
                    _commit(board, record, self.previous, echo, self.backup_path, self.restore_hint)
                    self.committed = True
                    self.settled()
            except KeyboardInterrupt as exc:
                raise self.interrupted(exc) from None
        except _Stop as stop:
            with shielded():
                state, kept = _revert_and_check(board, self.previous, echo, self.restore_hint, _address(self.entry))
                if kept:
                    self.settled()
            raise WriteBackError(f"Writing the calibration to {name} failed: {stop.what}; {state} "
                                 f"(backup: {self.backup_path}).", backup_path=self.backup_path) from None

        if not commit:
            self.settled()   # staged only: a power cycle or revert drops it, the stored one never changed
            return WriteResult(self.backup_path, used, True, False, read)
        held = None
        try:
            for which in ("active",) if no_staging else ("active", "stored"):
                read = _read_back_after(board, which, self.backup_path, self.restore_hint, committed=True)
                diffs = record_differences(record, read, echo_decimals=echo)
                if diffs:
                    raise WriteBackError(f"After the commit the {which} calibration of {name} differs from what was "
                                         f"written ({'; '.join(diffs[:3])}); {self.restore_hint}.",
                                         backup_path=self.backup_path, committed=True)
                held = held or read
        except KeyboardInterrupt as exc:
            raise self.interrupted(exc) from None
        return WriteResult(self.backup_path, used, True, True, held)

    def interrupted(self, exc: KeyboardInterrupt) -> WriteInterrupted:
        """Put back what a stop signal left half-done, then say truthfully where the board stands."""
        name, backup = self.name, self.backup_path
        if self.committed:
            return WriteInterrupted(exc, f"interrupted after the new calibration was committed to {name}: it is in "
                                    f"force, and the previous one is backed up in {backup} ({self.restore_hint})",
                                    backup, committed=True)
        failure, now = None, None
        with shielded():
            try:
                self.board.revert()
            except dev.BoardRejected:
                pass   # nothing staged: a commit went through just before the signal, or nothing was staged yet
            except DEVICE_FAILURES as err:
                failure = err
            try:
                now = self.board.get_calibration("active")
            except DEVICE_FAILURES as err:
                failure = failure or err
                now = _UNKNOWN
        if now is not _UNKNOWN and _same(self.previous, now, self.echo):
            self.settled()
            return WriteInterrupted(exc, f"interrupted; {name} keeps its previous calibration (backup: {backup})",
                                    backup, committed=False)
        if now is not _UNKNOWN and not record_differences(self.record, now, echo_decimals=self.echo):
            self.settled()
            return WriteInterrupted(exc, f"interrupted after the new calibration reached {name}: it is in force, "
                                    f"and the previous one is backed up in {backup} ({self.restore_hint})",
                                    backup, committed=True)
        why = f" and undoing it failed ({_failure(failure)})" if failure is not None else \
            " and it holds neither its previous nor the new calibration"
        return WriteInterrupted(exc, f"interrupted while writing to {name}{why}; the next magcal run against it "
                                f"(e.g. `magcal read {_address(self.entry)}`) offers to finish or revert the write "
                                f"(backup: {backup})", backup, committed=False)


_UNKNOWN = object()


def _same(previous, now, echo) -> bool:
    """The board holds its previous record again (or none again, when it held none)."""
    if previous is None:
        return now is None
    return not record_differences(previous, now, echo_decimals=echo)


def _address(entry) -> str:
    return entry.address if entry is not None else "DEVICE"


def _begin_journal(board, address, command, backup_path, previous, record, cal, directory):
    """The journal of this write, on disk before the first value goes to the board; refuses (nothing written)
    when it cannot be kept."""
    device = {**board_identity(board), "address": address or board.info.name}
    try:
        return journal.begin(device, command=command, backup=backup_path, old=previous, new=record,
                             new_calibration=cal, directory=directory)
    except (OSError, OutputError) as exc:
        reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or exc
        raise OutputError(f"Cannot write the write journal ({reason}); nothing was written to the board (its "
                          f"backup is {backup_path}); free some space in the user data folder.") from None


def restore_calibration(board, backup_path, *, commit: bool = True, force: bool = False, address: str | None = None,
                        command: str = "restore", journal_dir=None) -> WriteResult:
    """Write a backup file back into the board along the same verified path (backing up what it holds first)."""
    backup_path = Path(backup_path)
    cal = Calibration.load(backup_path)
    uid = (cal.device or {}).get("uid")
    if uid and board.info.uid and uid != board.info.uid:
        raise UsageError(f"{backup_path} is a backup of the board with uid {uid}, but {board.info.name} has uid "
                         f"{board.info.uid}; restore each board's own backup.")
    saved = (cal.device or {}).get("compass_params")
    if saved and board.restores_parameters:
        return _restore_parameters(board, saved, cal, backup_path, address, command, journal_dir)
    return write_calibration(board, cal, backup_dir=backup_path.parent, commit=commit, force=force, address=address,
                             command=command, journal_dir=journal_dir)


def _restore_parameters(board, saved: dict, cal, backup_path: Path, address, command, journal_dir) -> WriteResult:
    """A vehicle's backup holds every COMPASS_* parameter: each one that differs is set back and read back, as one
    transaction (journal, put back on failure or a stop signal)."""
    record = calibration_to_record(cal)
    with interrupt_on_signals():
        new_backup, previous = _backup(board, backup_path.parent)
        entry = _begin_journal(board, address, command, new_backup, previous, record, cal, journal_dir)
        tx = _Transaction(board, record, previous, new_backup, entry)
        try:
            try:
                with device_errors():
                    board.restore_parameters(saved)
            except KeyboardInterrupt as exc:
                raise tx.interrupted(exc) from None
        except BoardError as exc:
            with shielded():
                with contextlib.suppress(*DEVICE_FAILURES):
                    if _same(previous, board.get_calibration("active"), tx.echo):
                        tx.settled()
            raise WriteBackError(f"Restoring {backup_path} into {board.info.name} failed: {_clause(exc)} (what it "
                                 f"held before: {new_backup}).", backup_path=new_backup) from None
        try:
            with device_errors():
                held = board.get_calibration("active")
        except KeyboardInterrupt as exc:
            tx.committed = True
            raise tx.interrupted(exc) from None
        if not record_differences(record, held, echo_decimals=tx.echo):
            tx.settled()
    return WriteResult(new_backup, 1, True, True, held)


def _stage(board, record, attempts) -> int:
    """set_calibration until the board takes it; the number of calls it took. Raises _Stop."""
    last = None
    for attempt in range(1, attempts + 1):
        try:
            board.set_calibration(record)
            return attempt
        except dev.BoardRejected as exc:
            if _code_name(exc.code) in PERMANENT_CODES:
                raise _Stop(f"the board refused it ({_failure(exc)})") from None
            last = exc
        except dev.DeviceTimeout as exc:
            last = exc
        except DEVICE_FAILURES as exc:  # gone, or a calibration this board cannot hold: a retry cannot help
            raise _Stop(_failure(exc)) from None
    raise _Stop(f"it was not taken in {attempts} attempts (last: {_failure(last)})")


def _read_back(board, which):
    try:
        return board.get_calibration(which)
    except DEVICE_FAILURES as exc:
        raise _Stop(f"reading the {which} calibration back failed ({_failure(exc)}), so it was not committed") \
            from None


def _commit(board, record, previous, echo, backup_path, restore_hint):
    """board.commit(); when its answer fails, find out from the board whether the commit happened."""
    try:
        board.commit()
        return
    except DEVICE_FAILURES as exc:
        failure = _failure(exc)
        gone = isinstance(exc, dev.DeviceDisconnected)
    name = board.info.name
    try:
        stored = None if gone else board.get_calibration("stored")
    except DEVICE_FAILURES:
        stored, gone = None, True
    if gone:
        raise WriteBackError(f"{name} went away during the commit ({failure}); a power-safe board holds either "
                             f"its previous or the new calibration, so check it with `magcal read DEVICE` and if "
                             f"needed {restore_hint}.", backup_path=backup_path)
    if not record_differences(record, stored, echo_decimals=echo):
        return  # it was stored; only the answer was lost (a repeated COMMIT then finds nothing staged)
    if previous is None or not record_differences(previous, stored, echo_decimals=echo):
        raise _Stop(f"the commit failed ({failure})")
    raise WriteBackError(f"The commit to {name} failed ({failure}) and its stored calibration is neither the "
                         f"previous nor the new one; {restore_hint}.", backup_path=backup_path)


def _read_back_after(board, which, backup_path, restore_hint, committed):
    try:
        return board.get_calibration(which)
    except DEVICE_FAILURES as exc:
        done = "committed" if committed else "staged"
        raise WriteBackError(f"The calibration was {done} but reading the {which} calibration of "
                             f"{board.info.name} back failed ({_failure(exc)}); check it with `magcal read DEVICE`, "
                             f"and {restore_hint}.", backup_path=backup_path, committed=committed) from None


def _revert_and_check(board, previous, echo, restore_hint, address="DEVICE") -> tuple[str, bool]:
    """Revert, then read the active calibration to say truthfully where the board stands: (a clause, whether it
    holds its previous calibration again)."""
    try:
        board.revert()
        now = board.get_calibration("active")
    except DEVICE_FAILURES as exc:
        return (f"undoing it failed too ({_failure(exc)}); the next magcal run against it (e.g. `magcal read "
                f"{address}`) finds the write journal and offers to finish or revert the write, and "
                f"{restore_hint}"), False
    if _same(previous, now, echo):
        return "the board keeps its previous calibration", True
    return f"the board's active calibration is no longer its previous one; {restore_hint}", False


# --- small helpers --------------------------------------------------------------------------------------------


def _code_name(code) -> str:
    """BoardRejected.code as a name: drivers give an ErrorCode, its name, or a driver-specific name."""
    if isinstance(code, ErrorCode):
        return code.name
    if isinstance(code, int):
        with contextlib.suppress(ValueError):
            return ErrorCode(code).name
    return str(code)


def _clause(exc) -> str:
    """An error's sentence without its final full stop, to be embedded in another sentence."""
    return str(exc).strip().rstrip(".")


def _failure(exc) -> str:
    """A board failure (any of DEVICE_FAILURES) as a clause, worded as magcal.errors words it."""
    return _clause(device_failure_message(exc))


__all__ = ["WriteBackError", "WriteInterrupted", "WriteResult", "backup_calibration", "board_identity",
           "calibration_to_record",
           "read_calibration", "record_differences", "record_to_calibration",
           "restore_calibration", "write_calibration"]
