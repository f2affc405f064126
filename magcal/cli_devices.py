"""`magcal devices` and `magcal stream DEVICE`, and what every board-facing command shares: opening a board
from its address and reading its samples.

Device failures become magcal.errors.BoardError (one sentence, exit 3), a malformed address a UsageError
(exit 2), both through magcal.errors.device_errors; Ctrl-C ends `stream` with its summary and exit 130.
"""

from __future__ import annotations

import contextlib
import json
import math
import time

import click

from devices.discovery import discover
from devices.errors import EndOfCapture
from devices.registry import open_board
from magcal.errors import DEVICE_FAILURES, BoardError, device_errors
from magcal.exit_codes import ExitCode

NO_DATA_S = 5.0      # a streaming board silent this long (wall time) has stopped
POLL_S = 0.05        # how long one read may wait; batches samples without busy-waiting


def open_device(address: str):
    """The board at `address`, opened; a bad address is a UsageError, a board that fails to open a BoardError."""
    from magcal.logs import refuse_log_as_device  # here: magcal.logs loads numpy, which `devices --help` does without

    refuse_log_as_device(address)  # mavlink://flight.tlog would replay the log as if it were a vehicle
    with device_errors():
        return open_board(address)


def sample_stream(board, duration: float | None, rate_hz: float | None = None):
    """Yield batches of samples until `duration` seconds of sample time, the end of a replay, or Ctrl-C.

    Ends by returning normally; a board that goes away raises magcal.errors.BoardError.
    """
    with device_errors():
        board.start_stream(rate_hz)
    first_t = None
    last_data = time.monotonic()
    while True:
        with device_errors():
            try:
                batch = board.read_samples(timeout=POLL_S)
            except EndOfCapture:  # a replay that has run out ends the stream like --duration does
                return
        now = time.monotonic()
        if not batch:
            if now - last_data > NO_DATA_S:
                raise BoardError(f"{board.info.name} stopped sending samples ({NO_DATA_S:g} s without data); "
                                 "check the cable and the board.")
            continue
        last_data = now
        if first_t is None:
            first_t = batch[0].t
        if duration is not None:
            end = first_t + duration
            keep = [s for s in batch if s.t <= end + 1e-9]
            if keep:
                yield keep
            if len(keep) < len(batch) or batch[-1].t >= end - 1e-9:
                return
        else:
            yield batch


def close_quietly(board) -> None:
    """Close a board that may already have gone away; its failure must not hide the command's own result."""
    with contextlib.suppress(*DEVICE_FAILURES):
        board.close()


def _sample_json(s) -> str:
    return json.dumps({"t": round(s.t, 6), "accel": [round(v, 5) for v in s.accel],
                       "gyro": [round(v, 6) for v in s.gyro],
                       "mag": None if s.mag is None else [round(v, 4) for v in s.mag]})


def _sample_text(s) -> str:
    mag = "   (no new mag)" if s.mag is None else (
        "mag {:7.2f} {:7.2f} {:7.2f} |{:6.2f}| µT".format(*s.mag, math.sqrt(sum(v * v for v in s.mag))))
    return ("{:8.3f} s  accel {:7.3f} {:7.3f} {:7.3f} m/s²  gyro {:7.4f} {:7.4f} {:7.4f} rad/s  ".format(
        s.t, *s.accel, *s.gyro) + mag)


# --- devices --------------------------------------------------------------------------------------------------


@click.command("devices")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def devices_command(as_json):
    """List serial ports, HID interfaces and I2C buses.

    Shows each port's VID:PID and description, what answers on each I2C bus, and which known board each is.
    """
    found = discover()
    if as_json:
        click.echo(json.dumps({k: ([f.as_dict() for f in v] if k != "notes" else v) for k, v in found.items()},
                              indent=2))
        return
    titles = {"serial": "Serial ports", "hid": "HID interfaces", "i2c": "I2C buses"}
    for kind, title in titles.items():
        click.echo(f"{title}:")
        if not found[kind]:
            click.echo("  (none)")
        for f in found[kind]:
            parts = [f"  {f.address}"]
            if f.vid_pid:
                parts.append(f.vid_pid)
            if f.description and f.description != "n/a":
                parts.append(f.description)
            if f.details:
                parts.append("answers: " + ", ".join(f.details))
            line = "  ".join(parts)
            if f.known_board:
                line += f"  -> {f.known_board}"
            click.echo(line)
    for note in found["notes"]:
        click.echo(f"note: {note}")


# --- stream ---------------------------------------------------------------------------------------------------


@click.command("stream")
@click.argument("device")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per sample (JSON lines) on stdout.")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds of samples (default: until Ctrl-C).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=65535), default=None,
              help="Ask the board for this sample rate, Hz (boards without rate control ignore it).")
@click.pass_context
def stream_command(ctx, device, as_json, duration, rate_hz):
    """Show live values from a board.

    DEVICE is a serial port, hid://, i2c://, mavlink://, sim:// or replay:// address.

    Without --json, about ten lines a second are shown; with --json every sample is printed.
    """
    board = open_device(device)
    count = 0
    last_shown = -math.inf
    interrupted = False
    try:
        for batch in sample_stream(board, duration, rate_hz):
            count += len(batch)
            if as_json:
                click.echo("\n".join(_sample_json(s) for s in batch))
            elif batch[-1].t - last_shown >= 0.1:
                last_shown = batch[-1].t
                click.echo(_sample_text(batch[-1]))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        dropped = board.dropped_samples
        close_quietly(board)
    note = " (interrupted)" if interrupted else ""
    click.echo(f"{count} samples from {board.info.name}, {dropped} dropped{note}.", err=True)
    if interrupted:
        ctx.exit(ExitCode.INTERRUPTED)
