"""A write into a board that was cut short: the journal it left (magcal.journal), where the board stands, and
finishing or reverting it.

Every command that opens a board to read or write its calibration (calibrate, flash, restore, read) calls
`check_board` first. When a journal of this board is there, the board's calibration in force is compared with the
journal's old and new records (within the rounding the board keeps, as the write-back's read-back compares):

- it holds the old one: the write never took effect; the journal is removed, the user is told.
- it holds the new one: the write had finished (only its last read-back was lost); the same.
- it holds neither (a vehicle with 4 of 9 parameters new): the user chooses to finish (write the whole new
  calibration) or revert (restore the backup). On a terminal magcal asks; with --yes and no terminal it reverts,
  the documented default, because the previous calibration is the one that was known to fly; with neither it
  refuses (exit 2) with the two exact commands. `read` never writes unasked: without a terminal it only says so;
  `flash` and `restore` are themselves a whole write, which settles the board, so they say so and go on.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import click

from magcal import journal
from magcal.calibration import Calibration
from magcal.confirmation import _is_terminal, _under_ci
from magcal.errors import BoardError, ConfirmationUnavailable, device_errors
from magcal.journal import Journal
from magcal.writeback import (_echo_decimals, _same, board_identity, record_differences, record_to_calibration,
                              restore_calibration, write_calibration)

# With --yes and nobody to ask, a half-written board is reverted: the previous calibration is a whole one that
# was in use, the new one was never verified on the board.
DEFAULT_CHOICE = "revert"


@dataclass
class Finding:
    entry: Journal
    state: str            # "old", "new" or "mixed"
    detail: str = ""      # for "mixed": how far it is from each


def can_ask() -> bool:
    """A person at a terminal can answer (stdin is a terminal and CI is not set)."""
    return _is_terminal(sys.stdin) and not _under_ci()


def device_of(board, address: str) -> dict:
    return {**board_identity(board), "address": address}


def assess(board, entry: Journal) -> Finding:
    """Compare what the board holds in force with the journal's old and new records."""
    echo = _echo_decimals(board)
    with device_errors():
        now = board.get_calibration("active")
    if now is not None and not record_differences(entry.new_record, now, echo_decimals=echo):
        return Finding(entry, "new")
    if _same(entry.old_record, now, echo):
        return Finding(entry, "old")
    from_new = record_differences(entry.new_record, now, echo_decimals=echo)
    from_old = record_differences(entry.old_record, now, echo_decimals=echo) if entry.old is not None else []
    detail = f"{len(from_old)} values differ from the previous calibration and {len(from_new)} from the new one"
    return Finding(entry, "mixed", detail)


def describe(board, finding: Finding) -> str:
    e = finding.entry
    head = (f"A write into {board.info.name} was cut short (`magcal {e.command}` at {e.created_utc}, journal "
            f"{e.path})")
    if finding.state == "old":
        return f"{head}; the board still holds its previous calibration, so none of that write took effect."
    if finding.state == "new":
        return (f"{head}; the new calibration had reached the board whole and is in force (the previous one is "
                f"backed up in {e.backup}).")
    return f"{head}; the board holds neither its previous nor the new calibration ({finding.detail})."


def commands(entry: Journal, address: str) -> str:
    return (f"`magcal restore {entry.backup} {address} --yes` puts the previous calibration back, and "
            f"`magcal flash {entry.new_file} {address} --yes` finishes writing the new one")


def resolve(board, entry: Journal, choice: str, *, address: str):
    """Finish (write the whole new calibration) or revert (restore the backup), verified as every write is."""
    if choice == "finish":
        cal = Calibration.load(entry.new_file)
        return write_calibration(board, cal, backup_dir=Path(entry.backup).parent, address=address,
                                 command="repair (finish)")
    if Path(entry.backup).exists():
        return restore_calibration(board, entry.backup, address=address, command="repair (revert)")
    if entry.old is None:
        raise BoardError(f"The backup {entry.backup} of what {board.info.name} held before is gone, and it held no "
                         f"calibration then; finish the write instead with `magcal flash {entry.new_file} "
                         f"{address} --yes`.")
    cal = record_to_calibration(entry.old_record, device=board_identity(board))
    return write_calibration(board, cal, backup_dir=Path(entry.new_file).parent, address=address,
                             command="repair (revert)")


def _ask(question: str, choices: dict[str, str], default: str) -> str:
    """One of `choices` (answer -> choice) from the terminal; an empty answer is `default`."""
    while True:
        click.echo(f"{question} ", nl=False, err=True)
        line = sys.stdin.readline()
        if not line:
            raise ConfirmationUnavailable("There is no terminal to answer on (end of input); pass --yes to revert "
                                          "the cut-short write.")
        answer = line.strip().lower()
        if not answer:
            return default
        if answer in choices:
            return choices[answer]
        click.echo(f"Please answer {' or '.join(choices)}.", err=True)


def check_board(board, *, address: str, purpose: str, yes: bool = False) -> list[Journal]:
    """Find and settle a cut-short write into `board` before a command works on it (see the module text).

    purpose: "calibrate" (a half-written board is settled first), "read" (only offered), "write" (flash and
    restore: their own write settles it). Returns the journals still open, for a write to clear once it succeeded.
    """
    entries = journal.pending(device_of(board, address))
    if not entries:
        return []
    finding = assess(board, entries[0])
    note = describe(board, finding)
    if finding.state != "mixed":
        click.echo(f"magcal: {note}", err=True)
        for entry in entries:
            journal.clear(entry)
        return []
    if purpose == "write":
        click.echo(f"magcal: {note} This write replaces it with a whole calibration.", err=True)
        return entries
    how = commands(finding.entry, address)
    if can_ask():
        click.echo(f"magcal: {note}", err=True)
        if purpose == "read":
            choice = _ask("Finish the write, revert it, or leave the board as it is? [f/r/N]:",
                          {"f": "finish", "r": "revert", "n": "leave"}, "leave")
        else:
            choice = _ask("Revert to the previous calibration or finish writing the new one? [R/f]:",
                          {"f": "finish", "r": "revert"}, "revert")
    elif purpose == "read":
        click.echo(f"magcal: {note} Nothing was written now; {how}.", err=True)
        return entries
    elif yes:
        choice = DEFAULT_CHOICE
        click.echo(f"magcal: {note} With --yes and no terminal it is reverted to the previous calibration first "
                   "(the default; finish it instead with the flash command below).", err=True)
    else:
        raise ConfirmationUnavailable(f"{note.rstrip('.')}; there is no terminal to choose on, so {how} (or pass "
                                      f"--yes to `magcal {purpose}`, which reverts it first).")
    if choice == "leave":
        return entries
    result = resolve(board, finding.entry, choice, address=address)
    done = "finished: the new calibration is in force" if choice == "finish" else \
        "reverted: the previous calibration is in force again"
    click.echo(f"magcal: the cut-short write was {done} (read back and verified; backup of what it held: "
               f"{result.backup_path}).", err=True)
    for entry in entries:
        journal.clear(entry)
    return []


def settled(entries: list[Journal]) -> None:
    """A whole write into the board succeeded: the journals of earlier cut-short writes are done with."""
    for entry in entries:
        journal.clear(entry)
