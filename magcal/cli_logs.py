"""Reading logs as recordings from the command line: the options every recording-reading command takes, and
`magcal convert`, which writes any log as a magcal recording CSV."""

from __future__ import annotations

import functools
import json

import click

from magcal.errors import UsageError
from magcal.logs import current_metadata
from magcal.logs.checks import imu_rate_problem
from magcal.cli_paths import OutputPath
from magcal.outputs import output_path
from magcal.progress import quiet
from magcal.recording import read_recording, write_recording

ALL_COMPASSES = "all"


class _CompassChoice(click.ParamType):
    """A compass number 1-4, or `all` (every compass the log holds; only `fit` takes it)."""

    name = "N|all"

    def convert(self, value, param, ctx):
        if isinstance(value, int) or value == ALL_COMPASSES:
            return value
        text = str(value).strip().lower()
        if text == ALL_COMPASSES:
            return ALL_COMPASSES
        if text.isdigit() and 1 <= int(text) <= 4:
            return int(text)
        self.fail(f"{value!r} is not a compass number 1-4 or 'all'.", param, ctx)


_LOG_OPTIONS = (
    click.option("--imu-topic", default=None, metavar="TOPIC",
                 help="ROS bag: the sensor_msgs/Imu topic (default: the only one)."),
    click.option("--mag-topic", default=None, metavar="TOPIC",
                 help="ROS bag: the sensor_msgs/MagneticField topic (default: the only one)."),
    click.option("--axes", default=None, metavar="MAP",
                 help="ROS bag: each topic's axes as the body's (FRD), as for boards: one map, or imu:MAP;mag:MAP "
                      "(default x,-y,-z, REP-103's FLU). Needed when the topics' frame_ids differ."),
    click.option("--compass", type=_CompassChoice(), default=None,
                 help="DataFlash, ULog or tlog: which compass, from 1 (default 1). PX4: instance N-1 of "
                      "vehicle_magnetometer/sensor_mag; tlog: 1 RAW_IMU/HIGHRES_IMU, 2 SCALED_IMU2, 3 SCALED_IMU3. "
                      "`fit` takes `all` too (its default for a log with several compasses)."),
    click.option("--imu-instance", type=click.IntRange(1, 3), default=None,
                 help="DataFlash log: which IMU's messages, 1-3 (default 1)."),
)


def log_options(command):
    """Add the log options to a command; it receives them as one `log_options` dict for read_recording.

    The command's own --force (if it has one) also lets a log with a normalised magnetometer be read, with a
    warning; `fit` and `compare` also refuse a log whose IMU is too slow to fit."""

    @functools.wraps(command)
    def wrapper(*args, imu_topic, mag_topic, axes, compass, imu_instance, **kwargs):
        chosen = {"imu_topic": imu_topic, "mag_topic": mag_topic, "axes": axes, "compass": compass,
                  "imu_instance": imu_instance}
        if compass == ALL_COMPASSES and command.__name__ != "fit":
            raise UsageError("--compass all applies to `magcal fit` only; name one compass, 1-4.")
        options = {k: v for k, v in chosen.items() if v is not None}
        if kwargs.get("force") or command.__name__ == "convert":  # convert writes what the log holds, warning
            options["allow_constant_field"] = True
        if command.__name__ in ("fit", "compare"):
            options["for_fit"] = True
        return command(*args, log_options=options, **kwargs)

    for option in reversed(_LOG_OPTIONS):
        wrapper = option(wrapper)
    return wrapper


@click.command("convert")
@click.argument("log", type=click.Path(exists=False))
@click.option("-o", "--output", type=OutputPath(dir_okay=False, writable=True), required=True,
              help="Where to write the recording (CSV).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@log_options
def convert(log, output, as_json, log_options):
    """Write a log as a magcal recording CSV; its kind is told by its content.

    ArduPilot DataFlash (.bin): the IMU and MAG messages of one instance, with the logged offsets and COMPASS_*
    calibration undone so the magnetometer columns are raw. PX4 ULog (.ulg): sensor_combined and the
    magnetometer in gauss, with CAL_MAGn_* undone. MAVLink telemetry logs (.tlog): RAW_IMU/SCALED_IMU2/3 or
    HIGHRES_IMU, with the PARAM_VALUE calibration undone. ROS 1 and ROS 2 bags: sensor_msgs Imu and MagneticField,
    mapped from FLU to FRD and from tesla to µT. The log's own details (topics, instance, clock, rates) go in the
    CSV's metadata lines.
    """
    output_path(output, inputs=[log])  # refuse a bad output before reading the log
    with quiet(as_json):  # a progress bar only for a person watching (magcal.progress)
        rec = read_recording(log, **log_options)
        warnings = [rec.metadata["warning"]] if "warning" in rec.metadata else []
        slow = imu_rate_problem(rec.t, rec.gyro)
        if slow:
            warnings.append(f"{log} {slow}; `fit` will refuse it")
        for warning in warnings:
            click.echo(f"warning: {warning}", err=True)
        if rec.current is not None:  # the flown calibration goes with the rows, so a fit of the CSV judges the same
            rec.metadata[current_metadata.KEY] = current_metadata.to_metadata(rec.current)
        write_recording(output, rec, inputs=[log])
    current = rec.current
    summary = {**{k: v for k, v in rec.metadata.items() if k not in ("log_file", current_metadata.KEY)},
               "log": str(log), "recording": str(output), "rows": len(rec), "mag_readings": int(rec.has_mag.sum()),
               "duration_s": round(float(rec.t[-1] - rec.t[0]), 3) if len(rec) else 0.0,
               "current_calibration": None if current is None else {
                   "method": current.method, "hard_iron_uT": [round(float(v), 4) for v in current.hard_iron],
                   "params": (current.device or {}).get("params", {})},
               "warnings": warnings}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    click.echo(f"wrote {output}: {summary['rows']} rows, {summary['mag_readings']} magnetometer readings, "
               f"{summary['duration_s']:.1f} s (IMU {rec.metadata.get('imu_rate_hz')} Hz, "
               f"magnetometer {rec.metadata.get('mag_rate_hz')} Hz)")
    if current is not None:
        click.echo(f"calibration in force per the log: {current.method}, hard iron "
                   f"{', '.join(f'{v:.2f}' for v in current.hard_iron)} µT")
