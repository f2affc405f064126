"""Reading logs as recordings from the command line: the options every recording-reading command takes, and
`magcal convert`, which writes any log as a magcal recording CSV."""

from __future__ import annotations

import functools
import json

import click

from magcal.cli_paths import OutputPath
from magcal.outputs import output_path
from magcal.recording import read_recording, write_recording

_LOG_OPTIONS = (
    click.option("--imu-topic", default=None, metavar="TOPIC",
                 help="ROS 2 bag: the sensor_msgs/msg/Imu topic (default: the only one)."),
    click.option("--mag-topic", default=None, metavar="TOPIC",
                 help="ROS 2 bag: the sensor_msgs/msg/MagneticField topic (default: the only one)."),
    click.option("--compass", type=click.IntRange(1, 3), default=None,
                 help="DataFlash log: which compass's MAG messages, 1-3 (default 1)."),
    click.option("--imu-instance", type=click.IntRange(1, 3), default=None,
                 help="DataFlash log: which IMU's messages, 1-3 (default 1)."),
)


def log_options(command):
    """Add the log options to a command; it receives them as one `log_options` dict for read_recording."""

    @functools.wraps(command)
    def wrapper(*args, imu_topic, mag_topic, compass, imu_instance, **kwargs):
        chosen = {"imu_topic": imu_topic, "mag_topic": mag_topic, "compass": compass, "imu_instance": imu_instance}
        return command(*args, log_options={k: v for k, v in chosen.items() if v is not None}, **kwargs)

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
    """Write a log (ArduPilot DataFlash .bin, ROS 2 bag folder or .mcap) as a magcal recording CSV.

    DataFlash: the IMU and MAG messages of one instance, with the logged offsets and COMPASS_* calibration undone
    so the magnetometer columns are raw. ROS 2: sensor_msgs Imu and MagneticField, mapped from FLU to FRD and
    from tesla to µT. The log's own details (topics, instance, clock, rates) go in the CSV's metadata lines.
    """
    output_path(output, inputs=[log])  # refuse a bad output before reading the log
    rec = read_recording(log, **log_options)
    write_recording(output, rec, inputs=[log])
    summary = {**{k: v for k, v in rec.metadata.items() if k != "log_file"},
               "log": str(log), "recording": str(output), "rows": len(rec), "mag_readings": int(rec.has_mag.sum()),
               "duration_s": round(float(rec.t[-1] - rec.t[0]), 3) if len(rec) else 0.0}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    click.echo(f"wrote {output}: {summary['rows']} rows, {summary['mag_readings']} magnetometer readings, "
               f"{summary['duration_s']:.1f} s (IMU {rec.metadata.get('imu_rate_hz')} Hz, "
               f"magnetometer {rec.metadata.get('mag_rate_hz')} Hz)")
