"""The fit a `magcal calibrate mavlink://` session makes against the fake ArduPilot vehicle (tests/doubles), whose
compass is ArduPilot's 10 Hz average repeated in every RAW_IMU: the hard-iron error (horizontal and vertical),
the field, the number of compass readings the turn counted, and the heading error of the written parameters.
Run by hand from a checkout (it needs pymavlink): `PYTHONPATH=$PWD python bench/mavlink_cadence.py PLACE [seeds]`."""

import json
import sys
import tempfile

import numpy as np
from click.testing import CliRunner

from magcal.cli import cli
from magcal.simulation import simulated_recording
from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle

def run(place: str, seed: int) -> dict:
    rec0 = simulated_recording(place=place, seed=seed, rate_hz=50)
    with tempfile.TemporaryDirectory() as out, FakeArduPilotVehicle(
            link="pty", place=place, seed=seed, speed=16, script="still:6,turn:360:15") as vehicle:
        earth = f"{rec0.metadata['field_uT']},{rec0.metadata['dip_deg']}"
        result = CliRunner().invoke(cli, ["calibrate", f"mavlink://{vehicle.address}", "--yes", "--dry-run",
                                          "--json", "--earth-field", earth, "--out", out])
    report = json.loads(result.stdout)
    rec = simulated_recording(place=place, seed=seed, rate_hz=50)
    true_hard = np.array([float(v) for v in rec.metadata["hard_iron"].split()])
    cal = report["calibration"]
    hard = np.array(cal["hard_iron_uT"])
    return {"seed": seed, "exit": report["exit_code"], "method": report["method"],
            "hard_error_horizontal_uT": round(float(np.linalg.norm((hard - true_hard)[:2])), 2),
            "hard_error_vertical_uT": round(float(abs((hard - true_hard)[2])), 2),
            "field_uT": cal.get("field_uT"), "true_field_uT": float(rec.metadata["field_uT"]),
            "turn_mag_readings": report["steps"]["turn"]["mag_readings"],
            "turn_s": report["steps"]["turn"]["duration_s"],
            "est_heading_rms_deg": (report["quality"] or {}).get("est_heading_rms_deg")}


if __name__ == "__main__":
    place = sys.argv[1] if len(sys.argv) > 1 else "A"
    for seed in [int(s) for s in sys.argv[2:]] or [0, 1, 2]:
        print(json.dumps({"place": place, **run(place, seed)}))
