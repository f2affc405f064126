"""DataFlash logs as recordings (magcal/logs/dataflash.py): both layouts, the compass cadence, the calibration the
vehicle flew with, the autopilot's own columns, refusals that name what is missing, and the real log171.

Synthetic logs come from tests/doubles/ardupilot_log.py (ArduPilot 4.x and ArduCopter 3.3 layouts, the field
corrected as AP_Compass_Backend::correct_field does, each reading the mean of the compass period before its read).
"""

import json

import numpy as np
import pytest

from magcal.errors import RecordingError
from magcal.logs.dataflash_format import read_dataflash_log
from magcal.recording import read_recording
from tests.conftest import REPO
from tests.doubles.ardupilot_log import DataFlashWriter, compass_params, write_dataflash

LOG171 = REPO.parent / "shared" / "data" / "logs" / "log171.bin"
EXCERPT = REPO / "fixtures" / "logs" / "log171_excerpt.bin"
PARAMS = compass_params((-210.0, 95.5, 330.25), (1.08, 0.93, 1.01), (0.03, -0.02, 0.015))
GPS = (-35.3632621, 149.1652374, 584.21)


@pytest.fixture(scope="module")
def turn():
    from magcal.simulation import simulated_recording

    rec = simulated_recording(place="B", seed=3, still_s=0.5, turn_s=6.0, mag_rate_hz=10)
    n = len(rec)
    context = dict(attitude=(np.linspace(-5, 5, n), np.linspace(2, -2, n), np.linspace(0, 359, n)),
                   battery_A=np.linspace(1.5, 21.25, n), throttle=np.linspace(0.0, 0.7, n), gps=GPS)
    return rec, context


def write(path, turn, layout, **options):
    rec, context = turn
    params = options.pop("params", PARAMS)
    write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, params, layout=layout, **{**context, **options})
    return path


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_both_layouts_read_as_the_same_raw_rows(tmp_path, turn, layout):
    """TimeUS or TimeMS, I fields or IMU2/MAG2 names, MOX or MOfsX: the same rows, the field made raw again."""
    rec = turn[0]
    log = read_recording(write(tmp_path / "a.bin", turn, layout, vehicle="ArduCopter V4.5.7 (2a3dc4b7)"))
    assert len(log) == len(rec) and np.array_equal(log.has_mag, rec.has_mag)
    assert np.allclose(log.gyro, rec.gyro, atol=1e-6) and np.allclose(log.accel, rec.accel, atol=1e-5)
    # raw again to within the log's milligauss rounding through M^-1
    assert np.abs(log.mag[log.has_mag] - rec.mag[rec.has_mag]).max() < 0.06
    assert log.metadata["vehicle"] == "ArduCopter V4.5.7 (2a3dc4b7)"
    assert (log.metadata["gps_lat"], log.metadata["gps_lon"], log.metadata["gps_alt_m"]) == \
        ("-35.3632621", "149.1652374", "584.21")
    assert log.metadata["compasses"] == "1" and log.metadata["imus"] == "1"
    assert float(log.metadata["time_zero_s"]) == pytest.approx(20.0)


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_the_autopilots_own_columns(tmp_path, turn, layout):
    """ATT roll/pitch/yaw (deg), the battery current (A; 3.3's centiamps) and the throttle (0..1; 3.3's 0..1000),
    each on the first IMU row at or after its message, NaN elsewhere."""
    rec, context = turn
    log = read_recording(write(tmp_path / "a.bin", turn, layout))
    rows = np.arange(0, len(rec), 5)  # the writer logs them on every 5th row
    for name, truth, atol in (("ref_roll", context["attitude"][0], 0.006), ("ref_pitch", context["attitude"][1], 0.006),
                              ("ref_yaw", context["attitude"][2], 0.006), ("batt_current", context["battery_A"], 0.006),
                              ("throttle", context["throttle"], 0.0011)):
        column = log.extra[name]
        assert np.isfinite(column).sum() == len(rows), name
        assert np.allclose(column[rows], truth[rows], atol=atol), name


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_a_repeated_reading_is_taken_once(tmp_path, turn, layout):
    """A compass read with no new sample logs the same value (and S) again: it is not a new reading."""
    rec = turn[0]
    log = read_recording(write(tmp_path / "a.bin", turn, layout, repeats=(2, 5, 11)))
    assert log.metadata["mag_repeats_dropped"] == "3"
    assert np.array_equal(log.has_mag, rec.has_mag)


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_each_reading_is_stamped_at_the_centre_of_its_window(tmp_path, layout):
    """IMU at 1 kHz, compass at 10 Hz: a reading logged at T is the mean over (T - 100 ms, T], so it lands on the
    row 50 ms before its log time."""
    from magcal.simulation import simulated_recording

    rec = simulated_recording(place="A", seed=5, still_s=0.2, turn_s=1.8, rate_hz=1000, mag_rate_hz=10)
    path = tmp_path / "fast.bin"
    write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, PARAMS, layout=layout)
    log = read_recording(path)
    assert np.array_equal(log.has_mag, rec.has_mag)
    assert float(log.metadata["mag_window_s"]) == pytest.approx(0.1)
    logged = read_dataflash_log(path, ["MAG"])["MAG"]
    logged_s = (logged["TimeUS"] * 1e-6 if "TimeUS" in logged else logged["TimeMS"] * 1e-3) - 20.0
    assert np.allclose(logged_s - log.t[log.has_mag], 0.05, atol=0.0011)


def test_the_flown_calibration_is_current(tmp_path, turn):
    path = write(tmp_path / "a.bin", turn, "4.x", params={**PARAMS, "COMPASS_MOTCT": 2.0, "COMPASS_ORIENT": 0.0,
                                                         "COMPASS_MOT_X": 0.5, "COMPASS_OFS2_X": 7.0})
    current = read_recording(path).current
    assert current.method == "flown" and current.heading_mode == "tilt"
    assert np.allclose(current.hard_iron, [21.0, -9.55, -33.025])
    assert np.allclose(current.soft_iron, [[1.08, 0.03, -0.02], [0.03, 0.93, 0.015], [-0.02, 0.015, 1.01]])
    assert np.array_equal(current.deviation, np.zeros(5))
    params = current.device["params"]
    assert current.device["autopilot"] == "ardupilot" and current.device["compass"] == 1
    assert params["COMPASS_MOTCT"] == 2.0 and params["COMPASS_MOT_X"] == 0.5 and "COMPASS_OFS2_X" not in params
    assert set(params) >= {"COMPASS_OFS_X", "COMPASS_DIA_Z", "COMPASS_ODI_Y", "COMPASS_SCALE", "COMPASS_ORIENT"}


def test_a_log_without_compass_params_has_the_identity(tmp_path, turn):
    log = read_recording(write(tmp_path / "a.bin", turn, "3.3", params={}))
    assert log.current.method == "identity" and log.metadata["compass_params_in_log"] == "no"


def test_a_calibration_changed_during_the_log(tmp_path, turn):
    """Each reading is made raw with the values in force at its time; the last values are the current ones."""
    rec = turn[0]
    later = compass_params((-150.0, 40.0, 300.0), (1.02, 0.97, 1.0), (0.0, 0.01, 0.0))
    log = read_recording(write(tmp_path / "a.bin", turn, "4.x", params_later=later))
    assert np.abs(log.mag[log.has_mag] - rec.mag[rec.has_mag]).max() < 0.06
    assert np.allclose(log.current.hard_iron, [15.0, -4.0, -30.0])
    assert log.metadata["compass_calibration_changes"].startswith("9 ")


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_the_chosen_instances(tmp_path, turn, layout):
    rec = turn[0]
    path = write(tmp_path / "a.bin", turn, layout, imu_instance=1, compass=2, old_names=layout == "4.x",
                 params=compass_params((50, 60, 70), compass=2))
    log = read_recording(path, compass=2, imu_instance=2)
    assert np.abs(log.mag[log.has_mag] - rec.mag[rec.has_mag]).max() < 0.06
    assert log.current.device["compass"] == 2 and np.allclose(log.current.hard_iron, [-5, -6, -7])
    with pytest.raises(RecordingError, match=r"has no IMU messages of IMU 1 and no MAG messages of compass 1; "
                                             r"it holds IMU of instance 2; MAG of instance 2 "
                                             r"\(pick another with --imu-instance or --compass\)"):
        read_recording(path)


def _log_of(tmp_path, *names):
    log = DataFlashWriter(names)
    log.add("PARM", 1000, "COMPASS_OFS_X", 1.0, 1.0)
    for i in range(20):
        if "IMU" in names:
            log.add("IMU", 20_000 * i, 0, 0.0, 0.0, 0.0, 0.0, 0.0, -9.8, 0, 0, 25.0, 1, 1, 400, 400)
        if "MAG" in names:
            log.add("MAG", 20_000 * i, 0, 200, 10, 400, 1, 0, 0, 0, 0, 0, 1, 20_000 * i)
        if "ATT" in names:
            log.add("ATT", 20_000 * i, 0, 0, 0, 0, 0, 0, 0, 0, 3)
    path = tmp_path / "part.bin"
    path.write_bytes(log.to_bytes())
    return path


def test_a_log_without_any_imu_says_what_it_holds(tmp_path, run_cli):
    result = run_cli("convert", _log_of(tmp_path, "PARM", "MAG", "ATT"), "-o", tmp_path / "x.csv")
    assert result.exit_code == 2
    assert ("has no IMU messages of IMU 1; it holds no IMU messages at all; MAG of instance 1; its messages are "
            "MAG, ATT, PARM") in result.stderr
    assert "--imu-instance" not in result.stderr and result.stderr.count("\n") == 1


def test_a_log_with_imu_but_no_mag_says_what_it_holds(tmp_path):
    with pytest.raises(RecordingError, match=r"has no MAG messages of compass 1; it holds IMU of instance 1; "
                                             r"no MAG messages at all; its messages are IMU, ATT, PARM$"):
        read_recording(_log_of(tmp_path, "PARM", "IMU", "ATT"))


def test_a_log_of_only_formats(tmp_path):
    path = tmp_path / "empty.bin"
    path.write_bytes(DataFlashWriter(("IMU", "MAG")).to_bytes())
    with pytest.raises(RecordingError, match="no IMU messages at all; no MAG messages at all; no messages besides"):
        read_recording(path)


def test_joined_logs_read_the_longest_boot(tmp_path, turn):
    rec = turn[0]
    short = write(tmp_path / "short.bin", (rec.select(slice(0, 200)), {}), "4.x")
    long = write(tmp_path / "long.bin", turn, "4.x")
    joined = tmp_path / "joined.bin"
    joined.write_bytes(short.read_bytes() + long.read_bytes())
    log = read_recording(joined)
    assert len(log) == len(rec) and log.metadata["log_boots"].startswith("2 ")
    assert np.abs(log.mag[log.has_mag] - rec.mag[rec.has_mag]).max() < 0.06


def test_a_damaged_log_is_read_and_says_so(tmp_path, turn):
    data = write(tmp_path / "a.bin", turn, "4.x").read_bytes()
    cut = len(data) // 2
    damaged = tmp_path / "damaged.bin"
    damaged.write_bytes(data[:cut] + b"\x00" * 300 + data[cut:-5])
    log = read_recording(damaged)
    assert log.metadata["log_damaged_bytes_skipped"].endswith("in 1 place(s)")
    assert log.metadata["log_trailing_bytes"] != "0"
    assert len(log) >= len(turn[0]) - 2


def test_a_log_is_read_by_its_content_not_its_name(tmp_path, run_cli):
    """A ULog named .bin is read as the ULog it is (and this empty one refused as such), a firmware image named
    .bin is refused for what it is: the suffix decides nothing (magcal.logs.log_kind)."""
    path = tmp_path / "flight.bin"
    path.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(64))
    result = run_cli("convert", path, "-o", tmp_path / "x.csv")
    assert result.exit_code == 2
    assert "sensor_combined" in result.stderr and "PX4" in result.stderr
    firmware = tmp_path / "firmware.bin"
    firmware.write_bytes(b"\x7fELF" + bytes(200))
    result = run_cli("convert", firmware, "-o", tmp_path / "y.csv")
    assert result.exit_code == 2
    assert "ELF" in result.stderr and "Traceback" not in result.output


def test_the_real_excerpt(run_cli, tmp_path):
    """The log171 excerpt (ArduCopter 3.3, a 14 s turn): 50 Hz IMU rows, the 10 Hz compass raw again, the flown
    calibration (COMPASS_OFS_X = -97.79 mG) current, ATT, current and throttle beside."""
    result = run_cli("convert", EXCERPT, "-o", tmp_path / "x.csv", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert (summary["rows"], summary["mag_readings"], summary["compasses"], summary["imus"]) == (695, 138, "1,2", "1,2")
    assert summary["vehicle"] == "APM:Copter V3.3-dev (ae3192b8)" and summary["gps_lat"] == "-35.3622564"
    log = read_recording(EXCERPT)
    assert log.current.method == "flown"
    assert log.current.hard_iron[0] == pytest.approx(9.779155731201172)
    assert set(log.extra) == {"ref_roll", "ref_pitch", "ref_yaw", "batt_current", "throttle"}
    assert 0 <= np.nanmin(log.extra["throttle"]) and np.nanmax(log.extra["throttle"]) <= 1
    # the raw field, corrected by the flown calibration, is the field ArduPilot logged (to its int16 rounding)
    logged = read_dataflash_log(EXCERPT, ["MAG"])["MAG"]
    field = np.column_stack([logged[c] for c in ("MagX", "MagY", "MagZ")]) * 0.1
    corrected = log.current.correct(log.mag[log.has_mag])
    assert np.abs(corrected - field[-len(corrected):]).max() < 0.101


@pytest.mark.slow
def test_log171(run_cli, tmp_path):
    if not LOG171.exists():
        pytest.skip(f"shared data {LOG171} is not present")
    result = run_cli("convert", LOG171, "-o", tmp_path / "x.csv", "--json", "--compass", "2")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["rows"] == 11916 and summary["compasses"] == "1,2,3" and summary["imus"] == "1,2,3"
    assert int(summary["mag_repeats_dropped"]) > 0
    current = read_recording(LOG171, compass=2).current
    assert current.device["params"]["COMPASS_OFS2_X"] == pytest.approx(-141.84335327148438)
