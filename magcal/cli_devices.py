"""`magcal devices`, `magcal stream DEVICE`, `magcal record DEVICE -o rec.csv`: the board-facing commands.

Register them on the main group with `cli.add_command(devices_command)`, `cli.add_command(stream_command)` and
`cli.add_command(record_command)`. Device failures become magcal.errors.DeviceError (one sentence, exit 3), a
malformed address a UsageError (exit 2); Ctrl-C ends `stream` and `record` with their summary and exit 130.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time

import click

from magcal.errors import DeviceError, OutputError, UsageError
from magcal.exit_codes import ExitCode

NO_DATA_S = 5.0      # a streaming board silent this long (wall time) has stopped
POLL_S = 0.05        # how long one read may wait; batches samples without busy-waiting


@contextlib.contextmanager
def device_errors():
    """devices.errors.DeviceError -> magcal.errors.DeviceError (exit 3), message unchanged; a malformed address
    (devices.errors.AddressError) is the user's to fix, so it becomes a UsageError (exit 2)."""
    from devices import errors as dev_errors

    try:
        yield
    except dev_errors.AddressError as exc:
        raise UsageError(str(exc)) from exc
    except dev_errors.DeviceError as exc:
        raise DeviceError(str(exc)) from exc


def open_device(address: str):
    from devices.registry import open_board

    with device_errors():
        return open_board(address)


def _is_end_of_capture(exc) -> bool:
    from devices.replay import EndOfCapture

    return isinstance(exc, EndOfCapture)


def sample_stream(board, duration: float | None, rate_hz: float | None = None):
    """Yield batches of samples until `duration` seconds of sample time, the end of a replay, or Ctrl-C.

    Ends by returning normally; a board that goes away raises magcal.errors.DeviceError.
    """
    from devices.errors import DeviceDisconnected

    with device_errors():
        board.start_stream(rate_hz)
    first_t = None
    last_data = time.monotonic()
    while True:
        try:
            with device_errors():
                batch = board.read_samples(timeout=POLL_S)
        except DeviceError as exc:
            if isinstance(exc.__cause__, DeviceDisconnected) and _is_end_of_capture(exc.__cause__):
                return
            raise
        now = time.monotonic()
        if not batch:
            if now - last_data > NO_DATA_S:
                raise DeviceError(f"{board.info.name} stopped sending samples ({NO_DATA_S:g} s without data); "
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


def _close(board):
    with contextlib.suppress(Exception):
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
    from devices.discovery import discover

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

    DEVICE is a serial port, hid://, i2c://, sim:// or replay:// address.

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
        _close(board)
    note = " (interrupted)" if interrupted else ""
    click.echo(f"{count} samples from {board.info.name}, {dropped} dropped{note}.", err=True)
    if interrupted:
        ctx.exit(ExitCode.INTERRUPTED)


# --- record ---------------------------------------------------------------------------------------------------


@click.command("record")
@click.argument("device")
@click.option("-o", "--output", type=click.Path(dir_okay=False, writable=True), required=True,
              help="The recording to write (CSV, docs/design.md format).")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds of samples (default: until Ctrl-C).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=65535), default=None,
              help="Ask the board for this sample rate, Hz.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_context
def record_command(ctx, device, output, duration, rate_hz, as_json):
    """Record a board's samples into a CSV recording.

    The file is written incrementally and flushed; Ctrl-C stops and keeps everything written so far.
    """
    from magcal.outputs import output_path
    from magcal.recording import RecordingWriter

    output_path(output)  # a device, FIFO or folder is refused before the board is opened
    board = open_device(device)
    metadata = {"device": device, "board": board.info.name, "board_kind": board.info.kind,
                "recorded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if board.info.firmware:
        metadata["firmware"] = board.info.firmware
    if hasattr(board, "metadata"):  # the simulated board knows its true calibration
        metadata.update({f"sim_{k}": v for k, v in board.metadata().items()})
    try:
        writer = RecordingWriter(output, metadata=metadata)
    except OutputError:
        _close(board)
        raise
    rows = skipped = 0
    first_t = last_t = None
    interrupted = False
    error = None
    progress = _Progress(duration)
    try:
        for batch in sample_stream(board, duration, rate_hz):
            for s in batch:
                if last_t is not None and s.t <= last_t:
                    skipped += 1  # the recording format needs strictly increasing time
                    continue
                try:
                    writer.write_row(s.t, s.accel, s.gyro, s.mag)
                except OSError as exc:  # the disk filled up or went away under the recording
                    raise _WriteFailed() from exc
                rows += 1
                last_t = s.t
                first_t = s.t if first_t is None else first_t
            progress.update(last_t - first_t if first_t is not None else 0.0, rows, board.dropped_samples)
    except KeyboardInterrupt:
        interrupted = True
    except DeviceError as exc:
        error = exc
    except _WriteFailed as exc:
        error = exc.__cause__
    finally:
        progress.finish()
        dropped = board.dropped_samples
        _close(board)
        if isinstance(error, OSError):
            kept = writer.abandon()
            error = OutputError(f"Writing {output} failed ({error.strerror or error}); the {rows} rows written so "
                                f"far are in {kept}.")
        else:
            try:
                writer.close()
            except OutputError as exc:
                error = error or exc
    span = (last_t - first_t) if rows else 0.0
    summary = {"path": str(output), "rows": rows, "duration_s": round(span, 6), "dropped_samples": dropped,
               "skipped_rows": skipped, "board": board.info.name, "interrupted": interrupted}
    if isinstance(error, OutputError):
        raise error
    if error is not None:
        raise DeviceError(f"{str(error).rstrip('.')} ({rows} rows were kept in {output}).") from error
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        note = "; interrupted, everything before it was kept" if interrupted else ""
        click.echo(f"recorded {rows} samples ({span:.1f} s) from {board.info.name} to {output}; "
                   f"{dropped} dropped samples{note}.")
    if interrupted:
        ctx.exit(ExitCode.INTERRUPTED)


class _WriteFailed(Exception):
    """Writing a row failed (its cause is the OSError); kept apart from OSErrors of the board's transport."""


class _Progress:
    """A click progress bar for --duration; otherwise a one-line status on a terminal's stderr."""

    def __init__(self, duration):
        self.duration = duration
        self.bar = None
        self.shown = 0
        self.last = 0.0
        self.tty = sys.stderr.isatty()
        if duration is not None:
            self.bar = click.progressbar(length=max(1, int(duration * 10)), label="recording", file=sys.stderr,
                                         show_eta=True)
            self.bar.__enter__()

    def update(self, elapsed, rows, dropped):
        if self.bar is not None:
            step = min(int(elapsed * 10), self.bar.length) - self.shown
            if step > 0:
                self.bar.update(step)
                self.shown += step
        elif self.tty and time.monotonic() - self.last > 0.5:
            self.last = time.monotonic()
            click.echo(f"\r  {elapsed:7.1f} s  {rows} samples  {dropped} dropped  (Ctrl-C to stop)", nl=False,
                       err=True)

    def finish(self):
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
        elif self.tty:
            click.echo("", err=True)
