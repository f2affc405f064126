"""The guided calibration of an ArduPilot vehicle over mavlink://, against the fake vehicle of
tests/doubles/ardupilot_vehicle.py on a real pseudo-terminal: it starts with non-zero COMPASS_OFS and COMPASS_DIA,
streams a simulated turn (place B) when asked, averages its compass at 10 Hz and repeats it in every message as
ArduPilot does, and applies its parameters (and, with COMPASS_MOTCT = 2, its motor compensation) to the field.

Each case is one whole `magcal calibrate mavlink://PTY --yes`: compass 1; compass 2 of a one-IMU vehicle (its
SCALED_IMU2 carries zero acceleration and rates); COMPASS_MOTCT = 2 at a disarmed current of 3 A; an ArduPlane
without MAV_CMD_SET_MESSAGE_INTERVAL (REQUEST_DATA_STREAM changes and saves SR1_RAW_SENS)."""

import json

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.mavlink.compass import as_hard_soft  # noqa: E402
from magcal.evaluate import oracle_heading, rms_error, turn_mask  # noqa: E402
from magcal.fit.common import heading_tilt  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402
from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle, default_params  # noqa: E402

PLACE, SEED = "B", 0
MOT = (30.0, -20.0, 45.0)   # mG per A
CASES = {
    "compass1": dict(compass=1, vehicle={}),
    "compass2-one-imu": dict(compass=2, vehicle=dict(imus=1, compass_offsets_uT={2: (6.0, -4.0, 3.0)},
                                                          speed=10),
                             params={"COMPASS_OFS2_X": 30.0, "COMPASS_DIA2_Y": 1.03}),
    "motct2": dict(compass=1, vehicle=dict(current_A=3.0),
                   params={"COMPASS_MOTCT": 2.0, **{f"COMPASS_MOT_{a}": v for a, v in zip("XYZ", MOT)}}),
    # RAW_SENSORS brings SCALED_IMU2 and 3 at the same rate: a slower clock keeps the pty's load what the others have
    "plane-request-data-stream": dict(compass=1, vehicle=dict(plane=True, message_interval=False, speed=6),
                                      params={"SR1_RAW_SENS": 2.0}),
}


def _heading_error(hard, soft, rec, offset_uT=(0.0, 0.0, 0.0)):
    """RMS heading error over the turn of `rec` with a calibration and the true attitude (as the oracle is)."""
    rows = rec.has_mag
    corrected = (rec.mag[rows] + offset_uT - hard) @ np.asarray(soft).T
    heading = heading_tilt(corrected, np.radians(rec.extra["roll_true"][rows]),
                           np.radians(rec.extra["pitch_true"][rows]))
    turn = turn_mask(rec)
    return rms_error(heading[turn], rec.extra["heading_true"][rows][turn])


@pytest.fixture(scope="module", params=[name if name == "compass1" else pytest.param(name, marks=pytest.mark.slow)
                                        for name in CASES])
def calibrated(request, tmp_path_factory):
    """One whole `magcal calibrate mavlink://PTY --yes`, the vehicle, what it held before and the case."""
    from click.testing import CliRunner

    from magcal.cli import cli

    case = CASES[request.param]
    params = default_params()
    params.update(case.get("params", {}))
    out = tmp_path_factory.mktemp("session")
    options = {"speed": 16, **case["vehicle"]}
    vehicle = FakeArduPilotVehicle(link="pty", place=PLACE, seed=SEED, script="still:6,turn:360:15", params=params,
                                   **options)
    start = dict(vehicle.params)
    # the Earth's field of the simulated place (48 µT, dip 62°) gives the level turn its vertical hard iron
    result = CliRunner().invoke(cli, ["calibrate", f"mavlink://{vehicle.address}?compass={case['compass']}", "--yes",
                                      "--json", "--earth-field", "48,62", "--out", str(out)])
    yield vehicle, start, result, case
    vehicle.close()


def _held(vehicle, params, compass):
    """(hard, soft) as the vehicle applies its parameters, motor compensation at its current included."""
    motor = np.zeros(3)
    if params.get("COMPASS_MOTCT") == 2.0:
        motor = np.array([params[f"COMPASS_MOT_{a}"] for a in "XYZ"]) * vehicle.current_A
    return as_hard_soft(params, compass, motor_mG=motor)


def test_calibrate_writes_a_calibration_as_good_as_the_oracle_allows(calibrated):
    vehicle, start, result, case = calibrated
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["write"]["written"] and report["write"]["verified"]
    compass = case["compass"]
    suffix = "" if compass == 1 else str(compass)
    changed = {name for name in start if vehicle.params[name] != start[name]}
    assert changed and changed <= {f"COMPASS_{b}{suffix}_{a}" for b in ("OFS", "DIA", "ODI") for a in "XYZ"}
    rec = simulated_recording(place=PLACE, seed=SEED, rate_hz=50)
    offset = vehicle.compass_offsets_uT.get(compass, np.zeros(3))
    turn = turn_mask(rec)
    oracle = rms_error(oracle_heading(rec)[turn], rec.extra["heading_true"][rec.has_mag][turn])
    before = _heading_error(*_held(vehicle, start, compass), rec, offset)
    after = _heading_error(*_held(vehicle, vehicle.params, compass), rec, offset)
    print(f"{case}: heading error over the turn {after:.2f} deg with the written parameters, {before:.2f} before, "
          f"oracle {oracle:.2f}")
    assert after <= 1.3 * oracle + 0.5, (after, oracle, before)
    assert after < before
    # the compass readings the session took: 10 Hz values once each, not every message's repeat
    turn = report["steps"]["turn"]
    assert turn["mag_readings"] <= 11 * turn["duration_s"], turn


def test_the_backup_restores_the_starting_parameters_exactly(calibrated, run_cli):
    vehicle, start, result, case = calibrated
    assert result.exit_code == 0, result.output
    backup = json.loads(result.stdout)["write"]["backup"]
    saved = json.loads(open(backup, encoding="utf-8").read())["device"]["compass_params"]
    assert saved == {k: v for k, v in start.items() if k.startswith("COMPASS_") or
                     (k.startswith("SR") and k.endswith(("_RAW_SENS", "_EXT_STAT")))}
    assert vehicle.storage == vehicle.params  # nothing only in RAM: what the stream changed was put back
    restored = run_cli("restore", backup, f"mavlink://{vehicle.address}?compass={case['compass']}", "--yes")
    assert restored.exit_code == 0, restored.output
    assert vehicle.params == start
    vehicle.reboot()
    assert vehicle.params == start
    shown = run_cli("read", f"mavlink://{vehicle.address}?compass={case['compass']}", "--json")
    assert shown.exit_code == 0, shown.output
    assert json.loads(shown.stdout)["parameters"]["COMPASS_OFS_X"] == start["COMPASS_OFS_X"]


@pytest.mark.slow
def test_a_compass_mounted_at_yaw_90_is_reported_with_the_compass_orient_that_fixes_it(tmp_path, run_cli):
    """An external compass turned 90° in yaw while COMPASS_ORIENT says 0: the session's warnings say to set 2."""
    params = default_params()
    params.update({"COMPASS_EXTERNAL": 1.0})
    with FakeArduPilotVehicle(link="pty", speed=16, params=params, compass_mount={1: 2}, place="A",
                              script="still:6,turn:360:15") as vehicle:
        result = run_cli("calibrate", f"mavlink://{vehicle.address}", "--yes", "--dry-run", "--json",
                         "--earth-field", "48,62", "--out", tmp_path)
    assert result.exit_code in (0, 1), result.output
    warnings = json.loads(result.stdout)["warnings"]
    assert [w for w in warnings if w["kind"] == "orientation" and "set COMPASS_ORIENT to 2" in w["text"]], warnings


def test_an_armed_vehicle_is_refused_with_exit_3_and_nothing_written(tmp_path, run_cli):
    with FakeArduPilotVehicle(link="pty", armed=True) as vehicle:
        result = run_cli("calibrate", f"mavlink://{vehicle.address}", "--yes", "--out", tmp_path)
        assert result.exit_code == 3
        assert "is armed; disarm it first" in result.stderr
        assert vehicle.param_sets == [] and vehicle.sent == []


def test_a_vehicle_armed_during_the_turn_ends_the_session_with_exit_3(tmp_path, run_cli):
    """Arming mid-session (the HEARTBEAT's armed flag) stops everything before any write; the vehicle itself
    would take the PARAM_SETs (ArduPilot has no armed check on them)."""
    import threading
    import time

    with FakeArduPilotVehicle(link="pty", speed=16) as vehicle:
        def arm_when_streaming():
            end = time.monotonic() + 30
            while not vehicle.sent and time.monotonic() < end:
                time.sleep(0.05)
            time.sleep(0.5)
            vehicle.set_armed(True)

        threading.Thread(target=arm_when_streaming, daemon=True).start()
        result = run_cli("calibrate", f"mavlink://{vehicle.address}", "--yes", "--out", tmp_path)
        assert result.exit_code == 3, result.output
        assert "is armed; disarm it first" in result.stderr
        assert vehicle.param_sets == []
