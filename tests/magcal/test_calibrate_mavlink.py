"""The guided calibration of an ArduPilot vehicle over mavlink://, against the fake
vehicle of tests/doubles/ardupilot_vehicle.py on a real pseudo-terminal: it starts with non-zero COMPASS_OFS and
COMPASS_DIA, streams a simulated turn (place B) when asked, and applies its parameters to the field it reports."""

import json

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle  # noqa: E402
from magcal.evaluate import oracle_heading, rms_error, turn_mask  # noqa: E402
from magcal.fit.common import heading_tilt  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402

PLACE, SEED = "B", 0


def _heading_error(hard, soft, rec):
    """RMS heading error over the turn of `rec` with a calibration and the true attitude (as the oracle is)."""
    rows = rec.has_mag
    corrected = (rec.mag[rows] - hard) @ np.asarray(soft).T
    heading = heading_tilt(corrected, np.radians(rec.extra["roll_true"][rows]),
                           np.radians(rec.extra["pitch_true"][rows]))
    turn = turn_mask(rec)
    return rms_error(heading[turn], rec.extra["heading_true"][rows][turn])


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One whole `magcal calibrate mavlink://PTY --yes`, the vehicle and what it held before."""
    from click.testing import CliRunner

    from magcal.cli import cli

    out = tmp_path_factory.mktemp("session")
    vehicle = FakeArduPilotVehicle(link="pty", place=PLACE, seed=SEED, speed=16, script="still:6,turn:360:15")
    start = dict(vehicle.params)
    # the Earth's field of the simulated place (48 µT, dip 62°) gives the level turn its vertical hard iron
    result = CliRunner().invoke(cli, ["calibrate", f"mavlink://{vehicle.address}", "--yes", "--json",
                                      "--earth-field", "48,62", "--out", str(out)])
    yield vehicle, start, result, out
    vehicle.close()


def test_calibrate_writes_a_calibration_as_good_as_the_oracle_allows(calibrated):
    vehicle, start, result, _ = calibrated
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["write"]["written"] and report["write"]["verified"]
    changed = {name for name in start if vehicle.params[name] != start[name]}
    assert changed and changed <= {f"COMPASS_{b}_{a}" for b in ("OFS", "DIA", "ODI") for a in "XYZ"}
    hard, soft = vehicle.calibration()
    rec = simulated_recording(place=PLACE, seed=SEED, rate_hz=50)
    turn = turn_mask(rec)
    oracle = rms_error(oracle_heading(rec)[turn], rec.extra["heading_true"][rec.has_mag][turn])
    before = _heading_error(*_as_hard_soft(start), rec)
    after = _heading_error(hard, soft, rec)
    print(f"heading error over the turn: {after:.2f} deg with the written parameters, {before:.2f} before, "
          f"oracle {oracle:.2f}")
    assert after <= 1.3 * oracle + 0.5, (after, oracle, before)
    assert after < before


def _as_hard_soft(params):
    from devices.mavlink.compass import as_hard_soft

    return as_hard_soft(params)


def test_the_backup_restores_the_starting_parameters_exactly(calibrated, run_cli):
    vehicle, start, result, out = calibrated
    backup = json.loads(result.stdout)["write"]["backup"]
    saved = json.loads(open(backup, encoding="utf-8").read())["device"]["compass_params"]
    assert saved == {k: v for k, v in start.items() if k.startswith("COMPASS_")}
    restored = run_cli("restore", backup, f"mavlink://{vehicle.address}", "--yes")
    assert restored.exit_code == 0, restored.output
    assert vehicle.params == start
    vehicle.reboot()
    assert vehicle.params == start
    shown = run_cli("read", f"mavlink://{vehicle.address}", "--json")
    assert shown.exit_code == 0, shown.output
    assert json.loads(shown.stdout)["parameters"]["COMPASS_OFS_X"] == start["COMPASS_OFS_X"]


def test_an_armed_vehicle_is_refused_with_exit_3_and_nothing_written(tmp_path, run_cli):
    with FakeArduPilotVehicle(link="pty", armed=True) as vehicle:
        result = run_cli("calibrate", f"mavlink://{vehicle.address}", "--yes", "--out", tmp_path)
        assert result.exit_code == 3
        assert "is armed; disarm it first" in result.stderr
        assert vehicle.param_sets == [] and vehicle.sent == []


def test_a_vehicle_armed_during_the_turn_ends_the_session_with_exit_3(tmp_path, run_cli):
    """Arming mid-session (the HEARTBEAT's armed flag) stops everything before any write."""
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
