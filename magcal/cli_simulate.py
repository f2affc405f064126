"""`magcal simulate -o rec.csv`: a recording of a simulated board turning in a distorted room (magcal.simulation)."""

from __future__ import annotations

import json

import click

from magcal.cli_paths import OutputPath
from magcal.outputs import output_path
from magcal.simulation import simulate_to_file


@click.command()
@click.option("-o", "--output", type=OutputPath(dir_okay=False, writable=True), required=True,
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
    output_path(output)  # refuse a device, FIFO or folder before simulating
    summary = simulate_to_file(
        output, place=place.upper(), seed=seed, rate_hz=rate_hz, mag_rate_hz=mag_rate_hz, turns=turns,
        turn_s=None if turn_s is None else turn_s * turns, still_s=still_s, distortion_scale=distortion_scale,
        start_heading_deg=start_heading_deg,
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
