"""`magcal record DEVICE -o rec.csv`: a board's samples written into a recording CSV as they arrive.

Device failures become magcal.errors.BoardError (exit 3) with the number of rows kept; Ctrl-C, SIGTERM (`kill`,
a service manager stopping it) and SIGHUP (the terminal closed) all stop the recording the same way: every row
written so far is kept in the named file (never left in a temporary one) and the command exits 130.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time

import click

from magcal.cli_devices import close_quietly, open_device, sample_stream
from magcal.cli_paths import OutputPath
from magcal.errors import BoardError, OutputError
from magcal.exit_codes import ExitCode
from magcal.outputs import output_path
from magcal.recording import RecordingWriter


@click.command("record")
@click.argument("device")
@click.option("-o", "--output", type=OutputPath(dir_okay=False, writable=True), required=True,
              help="The recording to write (CSV, docs/design.md format).")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds of samples (default: until Ctrl-C).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=65535), default=None,
              help="Ask the board for this sample rate, Hz.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_context
def record_command(ctx, device, output, duration, rate_hz, as_json):
    """Record a board's samples into a CSV recording.

    DEVICE is a serial port, hid://, i2c://, mavlink://, sim:// or replay:// address. The file is written
    incrementally and flushed; Ctrl-C, SIGTERM or SIGHUP stops and keeps everything written so far in the file.

    Exit codes (README "Exit codes"): 0 recorded, 2 usage error or an output that cannot be written (disk full),
    3 board error, 70 a bug in magcal (a crash), 130 interrupted (rows kept), 141 the output pipe was closed.
    """
    output_path(output)  # a device, FIFO or folder is refused before the board is opened
    board = open_device(device)
    metadata = {"device": device, "board": board.info.name, "board_kind": board.info.kind,
                "recorded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if board.info.firmware:
        metadata["firmware"] = board.info.firmware
    if board.metadata():  # the simulated board knows its true calibration
        metadata.update({f"sim_{k}": v for k, v in board.metadata().items()})
    try:
        writer = RecordingWriter(output, metadata=metadata)
    except OutputError:
        close_quietly(board)
        raise
    rows = skipped = 0
    first_t = last_t = None
    interrupted = False
    error = None
    progress = _Progress(duration)
    try:
        with _signals_stop_recording():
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
    except BoardError as exc:
        error = exc
    except _WriteFailed as exc:
        error = exc.__cause__
    finally:
        progress.finish()
        dropped = board.dropped_samples
        close_quietly(board)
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
        raise BoardError(f"{str(error).rstrip('.')} ({rows} rows were kept in {output}).") from error
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        note = "; interrupted, everything before it was kept" if interrupted else ""
        click.echo(f"recorded {rows} samples ({span:.1f} s) from {board.info.name} to {output}; "
                   f"{dropped} dropped samples{note}.")
    if interrupted:
        ctx.exit(ExitCode.INTERRUPTED)


class _Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP: stop like Ctrl-C, so the rows reach the named file."""


@contextlib.contextmanager
def _signals_stop_recording():
    """While recording, SIGTERM and SIGHUP raise _Stopped (a KeyboardInterrupt) instead of killing the process, so
    the file is closed and put in place; the previous handlers come back afterwards."""
    if threading.current_thread() is not threading.main_thread():  # signal handlers can only be set there
        yield
        return

    def stop(signum, _frame):
        raise _Stopped(signal.Signals(signum).name)

    names = [name for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)]
    previous = {name: signal.signal(getattr(signal, name), stop) for name in names}
    try:
        yield
    finally:
        for name, handler in previous.items():
            signal.signal(getattr(signal, name), handler)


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
