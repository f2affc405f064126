"""`magcal read DEVICE`, `magcal flash CAL.json DEVICE`, `magcal restore BACKUP.json DEVICE`: a board's calibration.

Writing goes through
magcal.writeback (backup, stage, read back, commit, read back), asking first through magcal.confirmation; errors
are one sentence with their code from magcal.exit_codes.
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import click

from devices.capabilities import Capability

from magcal.bounds import check_bounds
from magcal.calibration import Calibration
from magcal.cli_devices import close_quietly, open_device
from magcal.cli_paths import OutputPath
from magcal.confirmation import confirm_write
from magcal.errors import DEVICE_FAILURES, MagcalError, UsageError
from magcal.outputs import output_path
from magcal.paths import default_backup_dir
from magcal.repair import check_board, settled
from magcal.signals import interrupt_on_signals
from magcal.writeback import (board_identity, calibration_to_record, read_calibration,
                              record_differences, record_to_calibration, restore_calibration, write_calibration)




def _number(value, fmt="{:.3f}") -> str:
    return "unknown" if value is None or (isinstance(value, float) and math.isnan(value)) else fmt.format(value)


def _calibration_lines(cal, indent="  ", dip_known=True, dated=True) -> list[str]:
    made = f"made {cal.created}" if dated else "no date (the board keeps none)"
    lines = [f"{indent}method     {cal.method} (heading mode {cal.heading_mode}), {made}",
             f"{indent}hard iron  " + " ".join(f"{v:9.3f}" for v in cal.hard_iron) + " µT"]
    for i, row in enumerate(cal.soft_iron):
        lines.append(f"{indent}{'soft iron' if i == 0 else '':<10} " + " ".join(f"{v:9.5f}" for v in row))
    dip = _number(cal.dip_deg, '{:.2f}°') if dip_known else "unknown (the board does not keep it)"
    lines.append(f"{indent}field      {_number(cal.field_uT, '{:.2f} µT')}, dip {dip}")
    if any(cal.deviation):
        lines.append(f"{indent}deviation  A..E " + " ".join(f"{v:.3f}" for v in cal.deviation) + " °")
    if "est_heading_rms_deg" in cal.quality:
        lines.append(f"{indent}quality    {_number(cal.quality['est_heading_rms_deg'], '{:.2f}° RMS')}")
    return lines


def _identity_line(identity: dict) -> str:
    return (f"board  {identity['name']} ({identity['kind']}), firmware {identity['firmware'] or 'unknown'}, "
            f"uid {identity['uid'] or 'unknown'}")


def _warn(warnings) -> None:
    for warning in warnings:
        click.echo(f"warning: {warning}", err=True)


def _report_write(board, result, source, action, as_json):
    identity = board_identity(board)
    held = record_to_calibration(result.record, device=identity)
    if as_json:
        click.echo(json.dumps({"board": identity, "source": str(source), "backup": str(result.backup_path),
                               "attempts": result.attempts, "verified": result.verified,
                               "committed": result.committed, "calibration": held.to_dict()}, indent=2))
        return
    click.echo(f"backed up the board's previous calibration to {result.backup_path}")
    tries = "1 attempt" if result.attempts == 1 else f"{result.attempts} attempts"
    state = ("committed: it stays across power cycles" if result.committed else
             "staged but NOT committed: a revert or power cycle drops it")
    click.echo(f"{action} {source} to {identity['name']} ({tries}), read back and verified; {state}.")


# --- read -----------------------------------------------------------------------------------------------------


@click.command("read")
@click.argument("device")
@click.option("-o", "--output", type=OutputPath(dir_okay=False), default=None,
              help="Also save the calibration in force as a calibration file (JSON).")
@click.option("--json", "as_json", is_flag=True, help="Print the board and its calibrations as JSON.")
def read(device, output, as_json):
    """Show the calibration a board holds.

    Prints the calibration in force (and the staged and stored ones when the board keeps them apart), with the
    board's name, firmware and uid.
    """
    if output is not None:
        output_path(output)
    board = open_device(device)
    try:
        check_board(board, address=device, purpose="read")  # a write cut short: say so, offer to settle it
        identity = board_identity(board)
        held = {which: read_calibration(board, which) for which in board.calibration_slots()}
        params = board.compass_parameters()  # a vehicle's set
        offsets = _imu_offsets(board)
        dip_known = not board.has(Capability.NO_DIP)
        dated = not (board.has(Capability.NO_DATE) or board.has(Capability.KEEPS_IRON_ONLY))
    finally:
        close_quietly(board)
    if output is not None:
        if held["active"] is None:
            raise UsageError(f"{identity['name']} holds no calibration in force, so there is nothing to save.")
        held["active"].save(output)
    if as_json:
        click.echo(json.dumps({"board": identity, **{k: (v.to_dict() if v else None) for k, v in held.items()},
                               **({"saved": str(output)} if output else {}),
                               **({"imu_offsets": offsets} if offsets else {}),
                               **({"parameters": params} if params is not None else {})}, indent=2))
        return
    click.echo(_identity_line(identity))
    for which, cal in held.items():
        if cal is None:
            click.echo(f"{which:<7}none")
        elif which != "active" and held["active"] is not None and _same(cal, held["active"]):
            click.echo(f"{which:<7}same as active")
        else:
            click.echo(f"{which}:")
            click.echo("\n".join(_calibration_lines(cal, dip_known=dip_known, dated=dated)))
    if params:
        click.echo("parameters:")
        click.echo("\n".join(f"  {name:<18} {value:.7g}" for name, value in params.items()))
    if offsets:
        click.echo("imu offsets (the board's own, kept by every write):")
        click.echo("  accel      " + " ".join(f"{v:9.3f}" for v in offsets["accel"]) + f" {offsets['accel_unit']}")
        click.echo("  gyro       " + " ".join(f"{v:9.3f}" for v in offsets["gyro"]) + f" {offsets['gyro_unit']}")
    if output is not None:
        click.echo(f"saved the active calibration to {output}")


def _imu_offsets(board) -> dict | None:
    """The accelerometer and gyro offsets a board keeps beside the magnetometer calibration (a MotionCal sketch)."""
    try:
        return board.imu_offsets()
    except DEVICE_FAILURES:  # the offsets are extra information; the calibration was read
        return None


def _same(a, b) -> bool:
    with contextlib.suppress(MagcalError):
        return not record_differences(calibration_to_record(a), calibration_to_record(b))
    return False


# --- flash ----------------------------------------------------------------------------------------------------


@click.command("flash")
@click.argument("calibration_file", metavar="CAL.json", type=click.Path(dir_okay=False))
@click.argument("device")
@click.option("--no-commit", is_flag=True,
              help="Stage and verify only; the board drops it at the next revert or power cycle.")
@click.option("-y", "--yes", is_flag=True, help="Write without asking for confirmation.")
@click.option("--force", is_flag=True, help="Write even a calibration outside the physical bounds (with a warning).")
@click.option("--backup-dir", type=OutputPath(file_okay=False), default=None,
              help="Where the backup of the board's previous calibration goes (default: "
                   "magcal/backups in the user data folder, ~/.local/share on Linux).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def flash(calibration_file, device, no_commit, yes, force, backup_dir, as_json):
    """Write a calibration file into a board.

    Backs up what the board holds, writes CAL.json, reads it back and compares, and only then commits and reads
    it back once more. On any failure the board keeps its previous calibration; the backup path is printed.
    Ctrl-C, SIGTERM and SIGHUP put back what was half-written (exit 130); after SIGKILL or a board that died
    mid-write, the next magcal run against the board finds the write journal and offers to finish or revert it.
    """
    cal = Calibration.load(calibration_file)
    _warn(check_bounds(cal, force=force, source=str(calibration_file)))
    calibration_to_record(cal)  # refuse values no board accepts before touching the board
    with interrupt_on_signals():  # SIGTERM and SIGHUP revert as Ctrl-C does
        board = open_device(device)
        try:
            earlier = check_board(board, address=device, purpose="write")
            confirm_write(f"Write the {cal.method} calibration from {calibration_file} to {board.info.name}"
                          f"{' (uid ' + board.info.uid + ')' if board.info.uid else ''}? Its current calibration is "
                          "backed up first", yes=yes)
            result = write_calibration(board, cal,
                                       backup_dir=Path(backup_dir) if backup_dir else default_backup_dir(),
                                       commit=not no_commit, force=force, address=device, command="flash")
            settled(earlier)
            _report_write(board, result, calibration_file, "wrote", as_json)
        finally:
            close_quietly(board)


# --- restore --------------------------------------------------------------------------------------------------


@click.command("restore")
@click.argument("backup", metavar="BACKUP.json", type=click.Path(dir_okay=False))
@click.argument("device")
@click.option("-y", "--yes", is_flag=True, help="Write without asking for confirmation.")
@click.option("--force", is_flag=True, help="Restore even a calibration outside the physical bounds (with a warning).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def restore(backup, device, yes, force, as_json):
    """Write a backup made by `magcal flash` back into the board.

    Takes the same verified path as flash (and backs up what the board holds now, beside BACKUP.json). Ctrl-C,
    SIGTERM and SIGHUP put back what was half-written (exit 130), as in flash; it is also the command that reverts
    a write cut short by SIGKILL or a board that died, which `magcal read` prints.
    """
    cal = Calibration.load(backup)  # a broken file is refused before the board is opened
    _warn(check_bounds(cal, force=force, source=str(backup)))
    with interrupt_on_signals():  # SIGTERM and SIGHUP revert as Ctrl-C does
        board = open_device(device)
        try:
            earlier = check_board(board, address=device, purpose="write")
            confirm_write(f"Restore the {cal.method} calibration from {backup} into {board.info.name}?", yes=yes)
            result = restore_calibration(board, backup, force=force, address=device, command="restore")
            settled(earlier)
            _report_write(board, result, backup, "restored", as_json)
        finally:
            close_quietly(board)
