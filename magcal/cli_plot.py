"""`magcal plot`: the three-panel figure of a recording (magcal.plot), written as a PNG."""

from __future__ import annotations

import json

import click

from magcal.calibration import Calibration
from magcal.cli_logs import log_options
from magcal.cli_paths import OutputPath
from magcal.fit import METHODS
from magcal.outputs import output_path
from magcal.plot import figure_classes, plot_recording
from magcal.recording import read_recording


def _method_list(ctx, param, value):
    """--methods takes names separated by commas, and may be given more than once."""
    if not value:
        return None
    names = [name.strip() for item in value for name in item.split(",") if name.strip()]
    unknown = [name for name in names if name not in METHODS]
    if unknown:
        raise click.BadParameter(f"unknown method {unknown[0]!r}; choose from {', '.join(METHODS)}.")
    return names


@click.command("plot")
@click.argument("recording", type=click.Path())  # a ROS 2 bag is a folder
@click.option("-c", "--calibration", "calibration_path", type=click.Path(dir_okay=False),
              help="Correct panel (a) with this calibration JSON and add its heading (default: the auto fit's).")
@click.option("-o", "--output", type=OutputPath(dir_okay=False, writable=True), required=True,
              help="Where to write the figure (PNG).")
@click.option("--methods", multiple=True, callback=_method_list, metavar="NAMES",
              help="Methods to draw, comma-separated (default: conventional,linear,sinusoidal,ellipsoid,joint; "
                   f"choose from {', '.join(METHODS)}).")
@click.option("--json", "as_json", is_flag=True, help="Print what the figure shows as JSON.")
@log_options
def plot(recording, calibration_path, output, methods, as_json, log_options):
    """Plot a recording like the paper's figures.

    Panel (a) shows mx-my raw and corrected, (b) the heading of each method against the gyro's rotation angle,
    (c) each method's heading error (against heading_true when the recording has it, else against the gyro).
    Methods refused by a quality gate are drawn anyway and labelled "(gated)". Needs `pip install 'magcal-board[plot]'`.
    """
    figure_classes()  # the missing extra is the first thing to say, before reading anything
    output_path(output, inputs=[recording, calibration_path])
    cal = Calibration.load(calibration_path) if calibration_path else None
    rec = read_recording(recording, **log_options)
    report = plot_recording(rec, output, calibration=cal, methods=methods)
    summary = {"recording": str(recording), "figure": str(report.path), "methods": report.methods,
               "gated": report.gated, "skipped": report.skipped, "error_reference": report.reference,
               "rms_error_deg": report.rms_deg}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    for name, why in report.skipped.items():
        click.echo(f"warning: {name} left out of the figure: {why}", err=True)
    gated = f"; forced past a quality gate: {', '.join(report.gated)}" if report.gated else ""
    click.echo(f"wrote {report.path}: {', '.join(report.methods) or 'no method'}{gated}")
    click.echo(f"RMS heading error against {report.reference}: "
               + ", ".join(f"{label} {value:.1f}°" for label, value in report.rms_deg.items()))
