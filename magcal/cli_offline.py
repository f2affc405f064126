"""Offline commands: fit a recording, apply a calibration, compare methods, reproduce Table I, export."""

from __future__ import annotations

import json

import click
import numpy as np

FIT_METHODS = ("auto", "conventional", "linear", "sinusoidal", "ellipsoid", "joint")
recording_path = click.Path(exists=False, dir_okay=False)  # existence is checked by the reader, with its own message


def write_headings(path, t, heading):
    """The `t,heading` CSV that `fit --headings` and `heading -o` write (external tools read these columns)."""
    with open(path, "w", encoding="utf-8", newline="\n") as out:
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
@click.option("--force", is_flag=True, help="Fit even when a quality gate fails (with a warning).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def fit(recording, method, output, headings, force, as_json):
    """Fit a calibration to a recording of one full turn."""
    from magcal.fit import fit as run_fit
    from magcal.recording import read_recording

    rec = read_recording(recording)
    result = run_fit(rec, method=method, force=force)
    if output:
        result.calibration.save(output)
    if headings:
        write_headings(headings, result.t, result.heading)
    report = {
        "recording": str(recording),
        "method": result.method,
        "reason": result.reason,
        "calibration": calibration_summary(result.calibration),
        "quality": result.quality,
        "warnings": result.warnings,
        "calibration_file": output,
        "headings_file": headings,
    }
    if as_json:
        click.echo(json.dumps(report, indent=2, default=float))
        return
    for warning in result.warnings:
        click.echo(f"warning: {warning}", err=True)
    cal = report["calibration"]
    click.echo(f"method: {result.method}" + (f" ({result.reason})" if result.reason else ""))
    click.echo(f"hard iron: {cal['hard_iron_uT']} µT")
    click.echo(f"soft iron: {cal['soft_iron']}")
    click.echo(f"deviation A..E: {cal['deviation_deg']} deg; heading mode {cal['heading_mode']}")
    click.echo(f"field: {cal['field_uT']} µT, dip {cal['dip_deg']} deg")
    click.echo(f"quality: {_fmt_quality(result.quality)}")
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
def heading(recording, calibration_path, output, as_json):
    """Heading per reading of any recording, with a calibration.

    Runs an attitude filter over the whole recording (gyro, accelerometer, and the calibrated magnetometer), which
    ignores the magnetometer while the field is disturbed and the accelerometer while the board accelerates.
    """
    from magcal.angles import wrap_180
    from magcal.calibration import Calibration
    from magcal.heading import track_heading
    from magcal.recording import read_recording

    cal = Calibration.load(calibration_path)
    rec = read_recording(recording)
    track = track_heading(rec, cal)
    rows = rec.has_mag
    t, h = track.t[rows], track.heading[rows]
    if output:
        write_headings(output, t, h)
    summary = {"recording": str(recording), "calibration": str(calibration_path), "readings": int(rows.sum()),
               "mag_rejected_fraction": float(track.mag_rejected_fraction),
               "coasted_fraction": float(track.coasted_fraction), "longest_coast_s": float(track.longest_coast_s),
               "field_uT": float(track.field_uT), "dip_deg": float(track.dip_deg), "notes": list(track.notes),
               "output": output}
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
def export(calibration_path, fmt, output):
    """Export a calibration for ArduPilot, C or Adafruit."""
    from magcal.calibration import Calibration
    from magcal.exports import export as make_export

    text = make_export(Calibration.load(calibration_path), fmt)
    if output:
        with open(output, "w", encoding="utf-8") as out:
            out.write(text)
        click.echo(f"wrote {fmt} export to {output}", err=True)
    else:
        click.echo(text, nl=not text.endswith("\n"))


@click.command()
@click.argument("recording", type=recording_path)
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON.")
def compare(recording, as_json):
    """All methods side by side on one recording.

    Shows each method's fit residual and estimated heading error, which one auto picks and why, and, when the
    recording has a heading_true column, the true RMS heading error over the moving rows.
    """
    from magcal.evaluate import compare_methods, format_comparison
    from magcal.recording import read_recording

    result = compare_methods(read_recording(recording))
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
    from magcal.evaluate import evaluate as run_evaluation
    from magcal.evaluate import format_table

    result = run_evaluation(seeds=seeds)
    click.echo(json.dumps(result, indent=2, default=float) if as_json else format_table(result))


COMMANDS = (fit, heading, compare, evaluate, export)
