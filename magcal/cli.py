"""The `magcal` command line. Each command is a thin layer over the library; errors become one sentence and an
exit code from the one contract in magcal.exit_codes (README "Exit codes")."""

from __future__ import annotations

import importlib
import os
import sys

import click

from magcal import DISTRIBUTION
from magcal.errors import MagcalError
from magcal.exit_codes import ExitCode, crash_message

# name -> ("module:attribute" of the command, its summary), in the order `magcal --help` lists them. Each module
# is imported only when its command runs (or shows its own --help), so the listing loads no numpy or scipy; the
# summary is the first paragraph of the command's own help (tests/magcal/test_cli.py holds the two together).
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("magcal.cli_simulate:simulate", "Simulate a board turning in a distorted room."),
    "calibrate": ("magcal.cli_calibrate:calibrate_command", "Calibrate a board: hold still, turn, write back, verify."),
    "fit": ("magcal.cli_offline:fit",
            "Fit a calibration to a recording: a level turn, or any hand-held motion through many orientations."),
    "heading": ("magcal.cli_offline:heading", "Heading per reading of any recording, with a calibration."),
    "compare": ("magcal.cli_offline:compare",
                "All methods side by side on one recording, with the current calibration."),
    "evaluate": ("magcal.cli_offline:evaluate", "Reproduce the paper's Table I on the simulated places."),
    "export": ("magcal.cli_offline:export", "Export a calibration for ArduPilot, C or Adafruit."),
    "plot": ("magcal.cli_plot:plot", "Plot a recording like the paper's figures."),
    "devices": ("magcal.cli_devices:devices_command", "List serial ports, HID interfaces and I2C buses."),
    "stream": ("magcal.cli_devices:stream_command", "Show live values from a board."),
    "record": ("magcal.cli_record:record_command", "Record a board's samples into a CSV recording."),
    "read": ("magcal.cli_board:read", "Show the calibration a board holds."),
    "flash": ("magcal.cli_board:flash", "Write a calibration file into a board."),
    "restore": ("magcal.cli_board:restore", "Write a backup made by `magcal flash` back into the board."),
    "convert": ("magcal.cli_logs:convert",
                "Write a log as a magcal recording CSV; its kind is told by its content."),
}


class _Group(click.Group):
    """Loads each command on first use (click's lazy-group pattern), lists them in the order a user meets them,
    and turns every failure into one sentence + exit code."""

    def __init__(self, *args, lazy_commands: dict[str, tuple[str, str]] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = dict(lazy_commands or {})

    def list_commands(self, ctx):
        return [*self.lazy_commands, *(name for name in self.commands if name not in self.lazy_commands)]

    def get_command(self, ctx, cmd_name):
        if cmd_name not in self.commands and cmd_name in self.lazy_commands:
            module, _, attribute = self.lazy_commands[cmd_name][0].partition(":")
            self.add_command(getattr(importlib.import_module(module), attribute), cmd_name)
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx, formatter):
        """click.Group's own listing, except that a command not loaded yet shows its summary from the table
        instead of being imported for its help text."""
        rows = []
        for name in self.list_commands(ctx):
            command = self.commands.get(name) or click.Command(name, help=self.lazy_commands[name][1])
            if not command.hidden:
                rows.append((name, command))
        if rows:
            limit = formatter.width - 6 - max(len(name) for name, _ in rows)
            with formatter.section("Commands"):
                formatter.write_dl([(name, command.get_short_help_str(limit)) for name, command in rows])

    def invoke(self, ctx):
        def debug():  # ctx.obj is set by the group's callback, inside super().invoke
            return bool(ctx.obj and ctx.obj.get("debug"))

        try:
            return super().invoke(ctx)
        except MagcalError as exc:
            if debug():
                raise
            click.echo(f"magcal: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except (KeyboardInterrupt, click.Abort) as exc:  # click turns Ctrl-C at one of its prompts into Abort
            # SIGTERM and SIGHUP arrive as KeyboardInterrupt too (magcal.signals); a write says where it left the board
            report = getattr(exc, "report", None) or "interrupted; nothing more was written"
            click.echo(f"magcal: {report}.", err=True)
            ctx.exit(ExitCode.INTERRUPTED)
        except (click.exceptions.ClickException, click.exceptions.Exit):
            raise  # click's own usage errors (exit 2) and ctx.exit(code)
        except BrokenPipeError:  # `magcal stream | head`: the reader is gone, which is no error of ours
            _silence_stdout()
            ctx.exit(ExitCode.BROKEN_PIPE)
        except Exception as exc:  # noqa: BLE001 - anything else is a bug: one line, the traceback under --debug
            if debug():
                raise
            click.echo(f"magcal: {crash_message(exc)}", err=True)
            ctx.exit(ExitCode.CRASH)


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that flushing it at exit cannot raise the broken pipe a second time."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (a test runner): nothing to silence
        pass


@click.group(cls=_Group, lazy_commands=COMMANDS,
             context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name=DISTRIBUTION, prog_name="magcal")  # read from the metadata only when asked
@click.option("--debug", is_flag=True, help="Show a full traceback when something fails.")
@click.pass_context
def cli(ctx, debug):
    """Calibrate the magnetometer of a sensor board from a plain terminal.

    Turn the board one slow full circle; magcal tracks the rotation with the gyro and accelerometer, fits the
    distorted magnetometer against it, and writes the calibration back into the board.
    """
    ctx.obj = {"debug": debug}


def main(argv=None):
    """Console-script entry point.

    SIGTERM and SIGHUP end every command as Ctrl-C does (magcal.signals): exit 130, with what a write left
    behind put back and said. Once the command has ended, a late stop signal is ignored: the process is only
    exiting, with the command's own code.
    """
    from magcal.signals import ignore_stop_signals, interrupt_on_signals

    try:
        with interrupt_on_signals():
            cli.main(args=argv, prog_name="magcal")
    finally:
        ignore_stop_signals()
