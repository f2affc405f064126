"""Offline commands: fit a recording, apply a calibration, compare methods, reproduce Table I, export."""

from __future__ import annotations

import dataclasses
import json

import click
import numpy as np

from magcal.angles import wrap_180
from magcal.bounds import check_bounds
from magcal.calibration import Calibration
from magcal.cli_logs import log_options
from magcal.earth_field import from_location, parse_earth_field
from magcal.errors import UsageError
from magcal.fit import fit as run_fit
from magcal.fit.comparison import compare_methods, format_comparison
from magcal.fit.gyro_bias import parse_gyro_bias
from magcal.methods import METHOD_NAMES
from magcal.outputs import open_atomic, output_path, write_text
from magcal.recording import read_recording

FIT_METHODS = METHOD_NAMES
recording_path = click.Path(exists=False)  # the reader checks existence (and takes bag folders), with its own message


def write_headings(path, t, heading, inputs=()):
    """The `t,heading` CSV that `fit --headings` and `heading -o` write (external tools read these columns)."""
    with open_atomic(path, inputs=inputs) as out:
        out.write("t,heading\n")
        out.writelines(f"{ti:.6f},{hi:.3f}\n" for ti, hi in zip(np.asarray(t), np.asarray(heading)))


def calibration_summary(cal) -> dict:
    return {
        "method": cal.method,
        "heading_mode": cal.heading_mode,
        "hard_iron_uT": [round(float(v), 3) for v in cal.hard_iron],
        "soft_iron": [[round(float(v), 5) for v in row] for row in cal.soft_iron],
        "deviation_deg": [round(float(v), 3) for v in cal.deviation],
        "field_uT": None if np.isnan(cal.field_uT) else round(float(cal.field_uT), 2),
        "dip_deg": None if np.isnan(cal.dip_deg) else round(float(cal.dip_deg), 2),
    }


def _fmt_quality(quality: dict) -> str:
    def number(v):
        return f"{v:.0f}" if float(v).is_integer() else f"{v:.4g}"

    return ", ".join(f"{k} {number(v)}" if isinstance(v, (int, float)) else f"{k} {v}" for k, v in quality.items())


@click.command()
@click.argument("recording", type=recording_path)
@click.option("--method", type=click.Choice(FIT_METHODS), default="auto", show_default=True,
              help="Calibration method; auto picks one by cross-validation against the gyro track.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Save the calibration as JSON here.")
@click.option("--headings", type=click.Path(dir_okay=False),
              help="Write t,heading (degrees) for each magnetometer row: this session's corrected azimuth.")
@click.option("--current", "current_path", type=click.Path(dir_okay=False),
              help="The calibration the board holds now (JSON); default identity, as for a raw recording. The fit "
                   "replaces it only when clearly better on the recording's own evidence.")
@click.option("--gyro-bias", "gyro_bias", metavar="X,Y,Z|zero|auto", default="auto", show_default=True,
              help="Gyro bias in rad/s to remove; auto: from a still period, or without one from the gyro's "
                   "agreement with the magnetometer over the motion.")
@click.option("--earth-field", "earth_field", metavar="STRENGTH_uT,DIP_deg",
              help="The Earth's field where the recording was made: gives a level turn its vertical hard iron.")
@click.option("--location", metavar="LAT,LON[,ALT_km]",
              help="Where the recording was made: the Earth's field from the World Magnetic Model (instead of "
                   "--earth-field); the declination is reported too.")
@click.option("--force", is_flag=True,
              help="Fit even when a quality gate fails, and take the fit even when it is not clearly better than "
                   "the current calibration (with a warning).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@log_options
def fit(recording, method, output, headings, current_path, gyro_bias, earth_field, location, force, as_json,
        log_options):
    """Fit a calibration to a recording: a level turn, or any hand-held motion through many orientations.

    Every method that the motion supports is scored against the gyro; the best replaces the current calibration
    (identity unless --current is given) only when it is clearly better, and otherwise the current one is saved
    as the result and the output says so.
    """
    inputs = [recording] + ([current_path] if current_path else [])
    for path, other in ((output, headings), (headings, output)):
        if path:  # refuse a bad output path before the fit, not after it
            output_path(path, inputs=inputs, others=[other])
    if earth_field and location:
        raise UsageError("give either --earth-field or --location, not both.")
    field = parse_earth_field(earth_field) if earth_field else from_location(location) if location else None
    bias = parse_gyro_bias(gyro_bias)
    current = Calibration.load(current_path) if current_path else None
    rec = read_recording(recording, **log_options)
    result = run_fit(rec, method=method, force=force, gyro_bias=bias, current=current, earth_field=field)
    result.warnings.extend(check_bounds(result.calibration, force=force, source=f"The {result.method} calibration"))
    if output:
        result.calibration.save(output, inputs=inputs)
    if headings:
        write_headings(headings, result.t, result.heading, inputs=inputs)
    report = {
        "recording": str(recording),
        "method": result.method,
        "reason": result.reason,
        "calibration": calibration_summary(result.calibration),
        "quality": result.quality,
        "warnings": result.warnings,
        "kept_current": bool(result.quality.get("kept_current")),
        "earth_field": field.summary() if field else None,
        "gyro_bias": result.gyro_bias.summary() if result.gyro_bias is not None else None,
        "calibration_file": output,
        "headings_file": headings,
    }
    if as_json:
        click.echo(json.dumps(report, indent=2, default=float))
        return
    for warning in result.warnings:
        click.echo(f"warning: {warning}", err=True)
    cal = report["calibration"]
    if report["kept_current"]:
        click.echo(f"kept the current calibration ({result.method}): {result.reason}")
    else:
        click.echo(f"method: {result.method}" + (f" ({result.reason})" if result.reason else ""))
    if result.gyro_bias is not None:
        dps = ", ".join(f"{v:.3f}" for v in result.gyro_bias.summary()["gyro_bias_dps"])
        click.echo(f"gyro bias: ({dps}) deg/s, {result.gyro_bias.detail}")
    click.echo(f"hard iron: {cal['hard_iron_uT']} µT")
    click.echo(f"soft iron: {cal['soft_iron']}")
    click.echo(f"deviation A..E: {cal['deviation_deg']} deg; heading mode {cal['heading_mode']}")
    click.echo(f"field: {cal['field_uT']} µT, dip {cal['dip_deg']} deg")
    click.echo(f"quality: {_fmt_quality(result.quality)}")
    if result.quality.get("vertical_undetermined"):
        click.echo("note: a level turn cannot tell the vertical hard iron from the vertical field; --earth-field "
                   "STRENGTH,DIP or --location LAT,LON gives it, or tip the board nose up and down and roll it onto "
                   "each side as well")
    if field is not None and field.declination_deg is not None:
        click.echo(f"declination: {field.declination_deg:.2f}° ({field.source}); add it to a magnetic heading for "
                   "true north")
    if output:
        click.echo(f"saved calibration to {output}")
    if headings:
        click.echo(f"wrote headings to {headings}")


@click.command()
@click.argument("recording", type=recording_path)
@click.option("-c", "--calibration", "calibration_path", type=click.Path(dir_okay=False), required=True,
              help="A calibration JSON saved by `magcal fit -o` or `magcal calibrate`.")
@click.option("-o", "--output", type=click.Path(dir_okay=False),
              help="Write t,heading (degrees) for each magnetometer row (default: print a summary only).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@log_options
def heading(recording, calibration_path, output, as_json, log_options):
    """Heading per reading of any recording, with a calibration.

    Runs an attitude filter over the whole recording (gyro, accelerometer, and the calibrated magnetometer), which
    ignores the magnetometer while the field is disturbed and the accelerometer while the board accelerates.
    """
    inputs = [recording, calibration_path]
    if output:
        output_path(output, inputs=inputs)
    cal = Calibration.load(calibration_path)
    rec = read_recording(recording, **log_options)
    from magcal.heading import track_heading  # here, not at the top: it loads scipy, which `fit` does without

    track = track_heading(rec, cal)
    rows = rec.has_mag
    t, h = track.t[rows], track.heading[rows]
    if output:
        write_headings(output, t, h, inputs=inputs)
    summary = {"recording": str(recording), "calibration": str(calibration_path), "readings": int(rows.sum()),
               "mag_rejected_fraction": float(track.mag_rejected_fraction),
               "coasted_fraction": float(track.coasted_fraction), "longest_coast_s": float(track.longest_coast_s),
               "field_uT": float(track.field_uT), "dip_deg": float(track.dip_deg), "notes": list(track.notes),
               "body_offsets": [dataclasses.asdict(run) for run in track.body_offsets], "output": output}
    if "heading_true" in rec.extra:
        truth = rec.extra["heading_true"][rows]
        ok = np.isfinite(truth)
        if ok.any():
            summary["true_rms_deg"] = float(np.sqrt(np.mean(wrap_180(h[ok] - truth[ok]) ** 2)))
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    click.echo(f"{summary['readings']} headings; the gyro carried the heading through disturbed readings on "
               f"{100 * summary['coasted_fraction']:.0f}% of them (longest {summary['longest_coast_s']:.1f} s)")
    if "true_rms_deg" in summary:
        click.echo(f"RMS error against heading_true: {summary['true_rms_deg']:.2f} deg")
    for note in track.notes:
        click.echo(f"note: {note}")
    if output:
        click.echo(f"wrote headings to {output}")


@click.command()
@click.argument("calibration_path", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["ardupilot", "c", "adafruit"]), required=True,
              help="ardupilot: COMPASS_* parameters; c: a header; adafruit: MotionCal/Adafruit sensor_calib.json.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Write here instead of standard output.")
@click.option("--force", is_flag=True, help="Export even a calibration outside the physical bounds (with a warning).")
@click.option("--compass", type=click.IntRange(1, 3), default=1, show_default=True,
              help="ardupilot: which compass the parameters are for (COMPASS_OFS_X, COMPASS_OFS2_X, ...).")
def export(calibration_path, fmt, output, force, compass):
    """Export a calibration for ArduPilot, C or Adafruit."""
    if output:
        output_path(output, inputs=[calibration_path])
    cal = Calibration.load(calibration_path)
    for warning in check_bounds(cal, force=force, source=str(calibration_path)):
        click.echo(f"warning: {warning}", err=True)
    from magcal.exports import export as make_export  # here: it loads scipy.linalg, which `fit` does without

    text = make_export(cal, fmt, compass=compass)
    if output:
        write_text(output, text, inputs=[calibration_path])
        click.echo(f"wrote {fmt} export to {output}", err=True)
    else:
        click.echo(text, nl=not text.endswith("\n"))


@click.command()
@click.argument("recording", type=recording_path)
@click.option("--current", "current_path", type=click.Path(dir_okay=False),
              help="The calibration the board holds now (JSON), scored beside the methods; default identity.")
@click.option("--gyro-bias", "gyro_bias", metavar="X,Y,Z|zero|auto", default="auto", show_default=True,
              help="Gyro bias in rad/s, as for `magcal fit`.")
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON.")
@log_options
def compare(recording, current_path, gyro_bias, as_json, log_options):
    """All methods side by side on one recording, with the current calibration.

    Shows each method's fit residual (in its own unit), the held-out evidence auto judges by (agreement with the
    gyro, degrees), which one auto picks and why, and, when the recording has a heading_true column, the true RMS
    heading error over the moving rows.
    """
    current = Calibration.load(current_path) if current_path else None
    result = compare_methods(read_recording(recording, **log_options), parse_gyro_bias(gyro_bias), current)
    click.echo(json.dumps(result, indent=2, default=float) if as_json else format_comparison(result))


@click.command()
@click.option("--seeds", type=click.IntRange(min=1, max=200), default=10, show_default=True,
              help="Simulated turns per place; the table shows mean and spread over them.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON.")
def evaluate(seeds, as_json):
    """Reproduce the paper's Table I on the simulated places.

    RMS heading error per method and place A, B, C (mean and spread over seeds), the paper's numbers beside ours,
    the oracle floor (true calibration and true attitude), and a cross-session row (a calibration fitted on one
    turn, applied to another turn at the same place with a different start heading).
    """
    from magcal.evaluate import evaluate as run_evaluation  # here: it loads the simulator, which `fit` does without
    from magcal.evaluate import format_table

    result = run_evaluation(seeds=seeds)
    click.echo(json.dumps(result, indent=2, default=float) if as_json else format_table(result))
