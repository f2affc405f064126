"""Offline commands: fit a recording, apply a calibration, compare methods, reproduce Table I, export."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click
import numpy as np

from magcal.angles import wrap_180, wrap_360
from magcal.bounds import check_bounds
from magcal.calibration import Calibration
from magcal.cli_logs import ALL_COMPASSES, log_options
from magcal.cli_paths import OutputPath
from magcal.earth_field import from_location, parse_earth_field
from magcal.errors import CalibrationRefused, MagcalError, UsageError
from magcal.exports import EXPORT_FORMATS, export_warnings
from magcal.fit.comparison import compare_methods, format_comparison
from magcal.fit.gyro_bias import parse_gyro_bias
from magcal.logs.flight_fit import compare_compasses, fit_flight, format_agreement, format_motor
from magcal.logs.motor_fit import compensated
from magcal.logs.log_heading import gps_field, heading_agreement, heading_file_note, log_clock
from magcal.logs.reference_yaw import LEVEL_DEG, constant_text
from magcal.methods import METHOD_NAMES
from magcal.outputs import open_atomic, output_path, write_text
from magcal.plausibility import check_recording
from magcal.recording import read_recording
from magcal.session.verdict import refuse_poor

FIT_METHODS = METHOD_NAMES
recording_path = click.Path(exists=False)  # the reader checks existence (and takes bag folders), with its own message


def write_headings(path, t, heading, inputs=(), true=None, note=None):
    """The `t,heading` CSV that `fit --headings` and `heading -o` write (external tools read these columns);
    `true` adds a true_heading column, `note` a `#` line above the header (which clock, which declination)."""
    with open_atomic(path, inputs=inputs) as out:
        if note:
            out.write(f"# {note}\n")
        if true is None:
            out.write("t,heading\n")
            out.writelines(f"{ti:.6f},{hi:.3f}\n" for ti, hi in zip(np.asarray(t), np.asarray(heading)))
        else:
            out.write("t,heading,true_heading\n")
            out.writelines(f"{ti:.6f},{hi:.3f},{ui:.3f}\n" for ti, hi, ui in zip(np.asarray(t), np.asarray(heading),
                                                                                  np.asarray(true)))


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
@click.option("-o", "--output", type=OutputPath(dir_okay=False),
              help="Save the calibration as JSON here (a log's other compasses: NAME-compassN.json beside it).")
@click.option("--headings", type=OutputPath(dir_okay=False),
              help="Write t,heading (degrees) for each magnetometer row: this session's corrected azimuth.")
@click.option("--current", "current_path", type=click.Path(dir_okay=False),
              help="The calibration the board holds now (JSON); default: a log's own calibration in force, else "
                   "identity, as for a raw recording. The fit replaces it only when clearly better on the "
                   "recording's own evidence.")
@click.option("--gyro-bias", "gyro_bias", metavar="X,Y,Z|zero|auto", default="auto", show_default=True,
              help="Gyro bias in rad/s to remove; auto: from a still period, or without one from the gyro's "
                   "agreement with the magnetometer over the motion.")
@click.option("--earth-field", "earth_field", metavar="STRENGTH_uT,DIP_deg",
              help="The Earth's field where the recording was made: gives a level turn its vertical hard iron.")
@click.option("--location", metavar="LAT,LON[,ALT_km]",
              help="Where the recording was made: the Earth's field from the World Magnetic Model (instead of "
                   "--earth-field); the declination is reported too. Default: a log's GPS position.")
@click.option("--force", is_flag=True,
              help="Fit even when a quality gate fails, and take the fit even when it is not clearly better than "
                   "the current calibration (with a warning; the saved file is marked forced).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@log_options
def fit(recording, method, output, headings, current_path, gyro_bias, earth_field, location, force, as_json,
        log_options):
    """Fit a calibration to a recording: a level turn, or any hand-held motion through many orientations.

    Every method that the motion supports is scored against the gyro; the best replaces the current calibration
    (a log's own calibration in force, identity for a raw recording, or --current) only when it is clearly
    better, and otherwise the current one is saved as the result and the output says so. Where a log has the
    autopilot's attitude, each candidate's agreement with its GPS-aided yaw is shown, and a replacement that
    agrees clearly worse than the flown calibration is not taken. A log with several compasses has each fitted
    (or the one --compass N names), each judged against its own flown calibration, with a table comparing them.
    """
    inputs = [recording] + ([current_path] if current_path else [])
    for path, other in ((output, headings), (headings, output)):
        if path:  # refuse a bad output path before the fit, not after it
            output_path(path, inputs=inputs, others=[other])
    if earth_field and location:
        raise UsageError("give either --earth-field or --location, not both.")
    given_field = parse_earth_field(earth_field) if earth_field else from_location(location) if location else None
    bias = parse_gyro_bias(gyro_bias)
    explicit = Calibration.load(current_path) if current_path else None
    recordings = read_compasses(recording, log_options)
    multi = len(recordings) > 1
    if multi and explicit is not None:
        raise UsageError(f"{recording} holds compasses {', '.join(str(c) for c, _ in recordings)}, each judged "
                         "against its own flown calibration; give --compass N to judge one against --current.")
    paths = [[compass_path(p, compass) if multi and index else p for p in (output, headings)]
             for index, (compass, _) in enumerate(recordings)]
    for path in (p for pair in paths[1:] for p in pair if p):  # every compass's file refused before any fit
        output_path(path, inputs=inputs)
    reports, refusals = [], []
    for (compass, rec), outputs in zip(recordings, paths):
        try:
            if isinstance(rec, MagcalError):
                raise rec
            report = _fit_one(recording, rec, method, force, bias, explicit, given_field, *outputs, inputs)
        except MagcalError as exc:
            if not multi:
                raise
            refusals.append(f"compass {compass}: {exc}")
            reports.append({"compass": compass, "error": str(exc), "exit_code": int(exc.exit_code)})
            continue
        report["compass"] = compass
        reports.append(report)
    if as_json:
        click.echo(json.dumps({"recording": str(recording), "compasses": reports} if multi else reports[0],
                              indent=2, default=float))
    else:
        for report in reports:
            if multi:
                click.echo(f"== compass {report['compass']} ==")
            if "error" in report:
                click.echo(f"refused: {report['error']}")
            else:
                _print_fit(report)
        if multi:
            click.echo("== every compass ==")
            for line in compare_compasses(reports):
                click.echo(line)
    if refusals:
        raise CalibrationRefused("; ".join(refusals) + (" (the other compasses' results were written)"
                                                        if len(refusals) < len(reports) else ""))


def read_compasses(recording, log_options) -> list[tuple[int | None, object]]:
    """[(compass, Recording or the error reading it)]: the one --compass N names, else every compass a log lists
    (metadata `compasses`) with `--compass all` or by default, each read through the reader; a recording CSV is
    one, compass None."""
    chosen = log_options.get("compass")
    first_options = {k: v for k, v in log_options.items() if k != "compass" or v != ALL_COMPASSES}
    rec = read_recording(recording, **first_options)
    listed = [int(c) for c in str(rec.metadata.get("compasses", "")).split(",") if c.strip().isdigit()]
    if chosen not in (None, ALL_COMPASSES) or len(listed) < 2:
        if chosen == ALL_COMPASSES and not listed:
            raise UsageError(f"--compass all needs a log that lists its compasses, and {recording} lists none.")
        number = chosen if isinstance(chosen, int) else (int(rec.metadata["compass"])
                                                        if str(rec.metadata.get("compass", "")).isdigit() else None)
        return [(number, rec)]
    first = int(rec.metadata.get("compass", listed[0])) if str(rec.metadata.get("compass", "")).isdigit() else None
    out = [(first, rec)] if first in listed else []
    for compass in listed:
        if compass != first:
            try:
                out.append((compass, read_recording(recording, **{**first_options, "compass": compass})))
            except MagcalError as exc:  # one unreadable compass does not cost the others their fit
                out.append((compass, exc))
    return out


def compass_path(path, compass):
    """cal.json -> cal-compass2.json."""
    if not path:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}-compass{compass}{p.suffix}"))


def _fit_one(recording, rec, method, force, bias, explicit, given_field, output, headings, inputs) -> dict:
    field = given_field or gps_field(rec)
    outcome = fit_flight(rec, method=method, current=explicit, force=force, gyro_bias=bias, earth_field=field)
    result = outcome.result
    result.warnings[:0] = [rec.metadata["warning"]] if "warning" in rec.metadata else []  # a forced log read
    result.warnings.extend(check_bounds(result.calibration, force=force, source=f"The {result.method} calibration"))
    if result.quality.get("kept_current"):  # nothing new is shipped: a poor current one is said, not refused
        judged, _ = refuse_poor(result.quality, force=True, source=f"The current {result.method} calibration")
        if judged.label == "poor":
            result.warnings.append(f"the current {result.method} calibration is poor ({judged.reason}) and no fit "
                                   "is clearly better; turn the vehicle through every heading and fit again")
    else:
        judged, poor = refuse_poor(result.quality, force=force, source=f"The {result.method} calibration")
        result.warnings.extend(poor)
    cal = outcome.calibration
    if force and result.warnings:
        cal.forced = list(result.warnings)
    if output:
        cal.save(output, inputs=inputs)
    if headings:
        write_headings(headings, result.t, result.heading, inputs=inputs)
    return {
        "recording": str(recording),
        "method": result.method,
        "reason": result.reason,
        "calibration": calibration_summary(cal),
        "quality": result.quality,
        "warnings": result.warnings,
        "forced": bool(cal.forced),
        "kept_current": bool(result.quality.get("kept_current")),
        "earth_field": field.summary() if field else None,
        "gyro_bias": result.gyro_bias.summary() if result.gyro_bias is not None else None,
        "verdict": judged.to_dict(),
        "calibration_file": output,
        "headings_file": headings,
        "log": outcome.report(),
    }


def _print_fit(report: dict) -> None:
    for warning in report["warnings"]:
        click.echo(f"warning: {warning}", err=True)
    cal = report["calibration"]
    if report["kept_current"]:
        click.echo(f"kept the current calibration ({report['log']['current_calibration']}): {report['reason']}")
    else:
        click.echo(f"method: {report['method']}" + (f" ({report['reason']})" if report["reason"] else ""))
    if report["gyro_bias"] is not None:
        dps = ", ".join(f"{v:.3f}" for v in report["gyro_bias"]["gyro_bias_dps"])
        click.echo(f"gyro bias: ({dps}) deg/s, {report['gyro_bias']['gyro_bias_detail']}")
    click.echo(f"hard iron: {cal['hard_iron_uT']} µT")
    click.echo(f"soft iron: {cal['soft_iron']}")
    click.echo(f"deviation A..E: {cal['deviation_deg']} deg; heading mode {cal['heading_mode']}")
    click.echo(f"field: {cal['field_uT']} µT, dip {cal['dip_deg']} deg")
    click.echo(f"quality: {_fmt_quality(report['quality'])}")
    log = report["log"]
    if log["reference_agreement"]:
        for line in format_agreement(log["reference_agreement"], log["reference_level_deg"],
                                     log["reference_constant"]):
            click.echo(line)
    for line in format_motor(log["motor"]):
        click.echo(line)
    click.echo(f"verdict: {report['verdict']['label']}: {report['verdict']['reason']}")
    if report["quality"].get("vertical_undetermined"):
        click.echo("note: a level turn cannot tell the vertical hard iron from the vertical field; --earth-field "
                   "STRENGTH,DIP or --location LAT,LON gives it, or tip the board nose up and down and roll it onto "
                   "each side as well")
    field = report["earth_field"]
    if field is not None and field["declination_deg"] is not None:
        click.echo(f"declination: {field['declination_deg']:.2f}° ({field['source']}); add it to a magnetic heading "
                   "for true north")
    if report["forced"]:
        click.echo("note: this calibration was forced past the checks above; its file says so", err=True)
    if report["calibration_file"]:
        click.echo(f"saved calibration to {report['calibration_file']}")
    if report["headings_file"]:
        click.echo(f"wrote headings to {report['headings_file']}")


@click.command()
@click.argument("recording", type=recording_path)
@click.option("-c", "--calibration", "calibration_path", type=click.Path(dir_okay=False), required=True,
              help="A calibration JSON saved by `magcal fit -o` or `magcal calibrate`.")
@click.option("-o", "--output", type=OutputPath(dir_okay=False),
              help="Write t,heading (degrees) for each magnetometer row (default: print a summary only); a log's "
                   "times are in its own clock, and true_heading is added when the declination is known.")
@click.option("--location", metavar="LAT,LON[,ALT_km]",
              help="Where the recording was made: true heading from the World Magnetic Model's declination "
                   "(default: a log's GPS position).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@log_options
def heading(recording, calibration_path, output, location, as_json, log_options):
    """Heading per reading of any recording, with a calibration.

    Runs an attitude filter over the whole recording (gyro, accelerometer, and the calibrated magnetometer), which
    ignores the magnetometer while the field is disturbed and the accelerometer while the board accelerates. For
    a log, the times are the log's own clock (the recording's t plus its time_zero_s), the heading is also given
    true (declination from --location or the log's GPS position), and it is compared with the autopilot's yaw.
    """
    inputs = [recording, calibration_path]
    if output:
        output_path(output, inputs=inputs)
    given_field = from_location(location) if location else None
    cal = Calibration.load(calibration_path)
    original = read_recording(recording, **log_options)
    check_recording(original, motion=False)  # units, times and axes (magcal.plausibility); a still board has a heading
    rec, motor_input = compensated(original, cal)
    from magcal.heading import track_heading  # here, not at the top: it loads scipy, which `fit` does without
    track = track_heading(rec, cal)
    rows = rec.has_mag
    t, h = track.t[rows], track.heading[rows]
    clock = log_clock(rec)
    field = given_field or gps_field(rec)
    declination = field.declination_deg if field is not None else None
    true = None if declination is None else np.asarray(wrap_360(h + declination))
    if output:
        write_headings(output, t + (clock or 0.0), h, inputs=inputs, true=true,
                       note=heading_file_note(clock, declination, field))
    summary = {"recording": str(recording), "calibration": str(calibration_path), "readings": int(rows.sum()),
               "mag_rejected_fraction": float(track.mag_rejected_fraction),
               "coasted_fraction": float(track.coasted_fraction), "longest_coast_s": float(track.longest_coast_s),
               "field_uT": float(track.field_uT), "dip_deg": float(track.dip_deg), "notes": list(track.notes),
               "body_offsets": [dataclasses.asdict(run) for run in track.body_offsets], "output": output,
               "time_zero_s": clock, "declination_deg": declination, "motor_compensation_from": motor_input,
               "declination_source": field.source if field is not None else None,
               "reference_agreement": heading_agreement(rec, original, cal, h, declination, motor_input)}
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
    if clock is not None:
        click.echo(f"times are the log's own clock: recording t + {clock:g} s")
    if declination is not None:
        click.echo(f"true heading = magnetic + declination {declination:.2f}° ({field.source})")
    if motor_input:
        click.echo(f"motor interference compensated from {motor_input} (the calibration's COMPASS_MOT fit)")
    if "true_rms_deg" in summary:
        click.echo(f"RMS error against heading_true: {summary['true_rms_deg']:.2f} deg")
    if summary["reference_agreement"]:
        for line in format_agreement(summary["reference_agreement"], LEVEL_DEG, constant_text(declination)):
            click.echo(line)
    for note in track.notes:
        click.echo(f"note: {note}")
    if output:
        click.echo(f"wrote headings to {output}")


@click.command()
@click.argument("calibration_path", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(list(EXPORT_FORMATS)), required=True,
              help="ardupilot: COMPASS_* parameters; px4: a kept PX4 calibration's CAL_MAG* parameters; c: a header; "
                   "adafruit: MotionCal/Adafruit sensor_calib.json.")
@click.option("-o", "--output", type=OutputPath(dir_okay=False), help="Write here instead of standard output.")
@click.option("--force", is_flag=True, help="Export even a calibration outside the physical bounds (with a warning).")
@click.option("--compass", type=click.IntRange(1, 3), default=None,
              help="ardupilot: which compass the parameters are for (COMPASS_OFS_X, COMPASS_OFS2_X, ...); default: "
                   "the compass a log's calibration is for, else 1.")
@click.option("--json", "as_json", is_flag=True, help="Print the export and its warnings as JSON.")
def export(calibration_path, fmt, output, force, compass, as_json):
    """Export a calibration for ArduPilot, C or Adafruit.

    A calibration kept from a log (the one the vehicle flew with) is written back with exactly the log's
    parameters. A calibration taken with --force is exported with a warning, on stderr and in the file.
    """
    if output:
        output_path(output, inputs=[calibration_path])
    cal = Calibration.load(calibration_path)
    warnings = check_bounds(cal, force=force, source=str(calibration_path)) + export_warnings(cal)
    from magcal.exports import export as make_export  # here: it loads scipy.linalg, which `fit` does without
    text = make_export(cal, fmt, compass=compass)
    if output:
        write_text(output, text, inputs=[calibration_path])
    if as_json:
        click.echo(json.dumps({"calibration": str(calibration_path), "format": fmt, "forced": bool(cal.forced),
                               "forced_gates": list(cal.forced), "warnings": warnings, "output": output,
                               "text": None if output else text}, indent=2))
        return
    for warning in warnings:
        click.echo(f"warning: {warning}", err=True)
    if output:
        click.echo(f"wrote {fmt} export to {output}", err=True)
    else:
        click.echo(text, nl=not text.endswith("\n"))


@click.command()
@click.argument("recording", type=recording_path)
@click.option("--current", "current_path", type=click.Path(dir_okay=False),
              help="The calibration the board holds now (JSON), scored beside the methods; default: a log's own "
                   "calibration in force, else identity.")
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
    rec = read_recording(recording, **log_options)
    result = compare_methods(rec, parse_gyro_bias(gyro_bias), current if current is not None else rec.current)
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
