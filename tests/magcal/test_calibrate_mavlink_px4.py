"""The guided calibration of a PX4 vehicle over mavlink://, against the fake of tests/doubles/px4_vehicle.py on a
real pseudo-terminal: its external compass is mounted at yaw 90° (CAL_MAG0_ROT = 2) and starts with a
calibration in CAL_MAG0_*; SCALED_IMU carries the raw sensor-frame field, which PX4 corrects with those
parameters (sensor_calibration/Magnetometer)."""

import json

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.mavlink import px4_compass as px4  # noqa: E402
from magcal.evaluate import oracle_heading, rms_error, turn_mask  # noqa: E402
from magcal.fit.common import heading_tilt  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402
from tests.doubles.px4_vehicle import FakePx4Vehicle, default_params  # noqa: E402

PLACE, SEED = "B", 0


def _heading_error(hard, soft, rec):
    rows = rec.has_mag
    corrected = (rec.mag[rows] - hard) @ np.asarray(soft).T
    heading = heading_tilt(corrected, np.radians(rec.extra["roll_true"][rows]),
                           np.radians(rec.extra["pitch_true"][rows]))
    turn = turn_mask(rec)
    return rms_error(heading[turn], rec.extra["heading_true"][rows][turn])


@pytest.fixture(scope="module", params=[1, pytest.param(2, marks=pytest.mark.slow)])
def calibrated(request, tmp_path_factory):
    """Compass 1 (external, CAL_MAG0_ROT 2), or compass 2 (internal, ROT -1) of a one-IMU vehicle, whose
    SCALED_IMU2 carries zero acceleration and rates."""
    from click.testing import CliRunner

    from magcal.cli import cli

    compass = request.param
    out = tmp_path_factory.mktemp("session")
    vehicle = FakePx4Vehicle(link="pty", place=PLACE, seed=SEED, speed=12 if compass == 1 else 8,
                             script="still:6,turn:360:15", params=default_params(external_rot=2),
                             imus=1 if compass == 2 else 2)
    start = dict(vehicle.params)
    before = vehicle.calibration(compass - 1)
    result = CliRunner().invoke(cli, ["calibrate", f"mavlink://{vehicle.address}?compass={compass}", "--yes",
                                      "--json", "--earth-field", "48,62", "--out", str(out)])
    yield vehicle, start, before, result, compass
    vehicle.close()


def test_calibrate_writes_cal_mag_parameters_as_good_as_the_oracle_allows(calibrated):
    vehicle, start, before_cal, result, compass = calibrated
    slot = compass - 1
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["write"]["written"] and report["write"]["verified"]
    changed = {name for name in start if vehicle.params[name] != start[name]}
    assert changed and changed <= set(px4.calibration_params(slot)) - {f"CAL_MAG{slot}_{a}COMP" for a in "XYZ"}
    rec = simulated_recording(place=PLACE, seed=SEED, rate_hz=50)
    turn = turn_mask(rec)
    oracle = rms_error(oracle_heading(rec)[turn], rec.extra["heading_true"][rec.has_mag][turn])
    before = _heading_error(*before_cal, rec)
    after = _heading_error(*vehicle.calibration(slot), rec)
    print(f"PX4 compass {compass}: heading error over the turn {after:.2f} deg with the written parameters, "
          f"{before:.2f} before, oracle {oracle:.2f}")
    assert after <= 1.3 * oracle + 0.5, (after, oracle, before)
    assert after < before
    # PX4's own limits: S positive definite (symmetric by construction)
    s = px4.correction_of(vehicle.plain_params(), slot)[1]
    assert np.all(np.linalg.eigvalsh(s) > 0)


def test_the_backup_restores_every_cal_mag_parameter_exactly(calibrated, run_cli):
    vehicle, start, _, result, compass = calibrated
    assert result.exit_code == 0, result.output
    backup = json.loads(result.stdout)["write"]["backup"]
    saved = json.loads(open(backup, encoding="utf-8").read())["device"]["compass_params"]
    assert saved == {name: v for name, (_, v) in start.items() if name.startswith("CAL_MAG")}
    restored = run_cli("restore", backup, f"mavlink://{vehicle.address}?compass={compass}", "--yes")
    assert restored.exit_code == 0, restored.output
    assert vehicle.params == start
    vehicle.reboot()
    assert vehicle.params == start


def test_an_armed_px4_vehicle_is_refused_with_exit_3_and_nothing_written(tmp_path, run_cli):
    with FakePx4Vehicle(link="pty", armed=True) as vehicle:
        result = run_cli("calibrate", f"mavlink://{vehicle.address}", "--yes", "--out", tmp_path)
        assert result.exit_code == 3
        assert "is armed; disarm it first" in result.stderr
        assert vehicle.param_sets == [] and vehicle.sent == []
