"""The `magcal` command line. Each command is a thin layer over the library; errors become one sentence and an
exit code from the one contract in magcal.exit_codes (README "Exit codes")."""

from __future__ import annotations

import json
import os
import sys

import click

from magcal import __version__
from magcal.errors import MagcalError
from magcal.exit_codes import ExitCode, crash_message
from magcal.outputs import output_path


class _Group(click.Group):
    """Lists commands in the order a user meets them, and turns every failure into one sentence + exit code."""

    def list_commands(self, ctx):
        return list(self.commands)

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
        except (KeyboardInterrupt, click.Abort):  # click turns Ctrl-C at one of its prompts into Abort
            click.echo("magcal: interrupted; nothing more was written.", err=True)
            ctx.exit(ExitCode.INTERRUPTED)
        except (click.exceptions.ClickException, click.exceptions.Exit):
            raise  # click's own usage errors (exit 2) and ctx.exit(code)
        except BrokenPipeError:  # `magcal stream | head`: the reader is gone, which is no error of ours
            _silence_stdout()
            ctx.exit(ExitCode.BROKEN_PIPE)
        except Exception as exc:  # noqa: BLE001 - anything else is a bug: say so in one line, keep the traceback for --debug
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


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="magcal")
@click.option("--debug", is_flag=True, help="Show a full traceback when something fails.")
@click.pass_context
def cli(ctx, debug):
    """Calibrate the magnetometer of a sensor board from a plain terminal.

    Turn the board one slow full circle; magcal tracks the rotation with the gyro and accelerometer, fits the
    distorted magnetometer against it, and writes the calibration back into the board.
    """
    ctx.obj = {"debug": debug}


@cli.command()
@click.option("-o", "--output", type=click.Path(dir_okay=False, writable=True), required=True,
              help="Where to write the recording (CSV).")
@click.option("--place", type=click.Choice(["A", "B", "C"], case_sensitive=False), default="A", show_default=True,
              help="Simulated room: A, B, C with increasing magnetic distortion (after the paper's Table I).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed; the same seed gives the same file.")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=5000), default=100.0, show_default=True,
              help="IMU sample rate, Hz.")
@click.option("--mag-rate", "mag_rate_hz", type=click.FloatRange(min=0.1, max=5000), default=None,
              help="Magnetometer rate, Hz (default: the IMU rate); rows between readings leave mx,my,mz empty.")
@click.option("--turns", type=click.IntRange(min=1, max=20), default=1, show_default=True,
              help="Number of full turns.")
@click.option("--turn-time", "turn_s", type=click.FloatRange(min=2, max=600), default=None,
              help="Seconds per turn (default: about 24 s).")
@click.option("--still-time", "still_s", type=click.FloatRange(min=0.5, max=600), default=3.0, show_default=True,
              help="Seconds held still before and after the turn.")
@click.option("--distortion-scale", type=click.FloatRange(min=0), default=1.0, show_default=True,
              help="Scale every distortion of the place (0 = an ideal board in a clean room).")
@click.option("--start-heading", "start_heading_deg", type=click.FloatRange(0, 360, max_open=True), default=None,
              help="Heading at the start, degrees (default: random from the seed).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def simulate(output, place, seed, rate_hz, mag_rate_hz, turns, turn_s, still_s, distortion_scale, start_heading_deg,
             as_json):
    """Simulate a board turning in a distorted room.

    The recording carries truth columns (heading_true, roll_true, pitch_true) and the place's true calibration
    in its metadata; the summary shows how well the attitude EKF tracked the truth.
    """
    from magcal.simulation import simulate_to_file

    output_path(output)  # refuse a device, FIFO or folder before simulating
    summary = simulate_to_file(
        output, place=place.upper(), seed=seed, rate_hz=rate_hz, mag_rate_hz=mag_rate_hz, turns=turns,
        turn_s=None if turn_s is None else turn_s * turns, still_s=still_s, distortion_scale=distortion_scale, start_heading_deg=start_heading_deg,
    )
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(summary_text(summary))


def summary_text(summary: dict) -> str:
    ekf = summary["ekf"]
    lines = [
        f"wrote {summary['path']}: {summary['rows']} rows, {summary['mag_rows']} magnetometer readings, "
        f"{summary['duration_s']:.1f} s, place {summary['place']} (seed {summary['seed']})",
        f"uncorrected 2-D heading error over the turn: {summary['uncorrected_heading_rms_deg']:.1f} deg RMS",
        "attitude EKF against the simulator's truth:",
        f"  roll  {ekf['roll_rms_deg']:.2f} deg RMS, pitch {ekf['pitch_rms_deg']:.2f} deg RMS",
        f"  yaw over the turn: {ekf['turn_yaw_deg']:.2f} deg tracked vs {ekf['turn_yaw_true_deg']:.2f} deg true "
        f"(error {ekf['turn_yaw_error_deg']:+.2f} deg)",
    ]
    return "\n".join(lines)


from magcal import cli_board, cli_calibrate, cli_devices, cli_offline, cli_plot  # noqa: E402  (after the group)
from magcal import cli_logs  # noqa: E402

for _command in (cli_calibrate.COMMAND, *cli_offline.COMMANDS, cli_plot.COMMAND, cli_devices.devices_command, cli_devices.stream_command,
                 cli_devices.record_command, *cli_board.COMMANDS, cli_logs.COMMAND):
    cli.add_command(_command)


def main(argv=None):
    """Console-script entry point."""
    cli.main(args=argv, prog_name="magcal")
