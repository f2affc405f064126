"""MAVLink telemetry logs (magcal/logs/tlog.py) from tests/doubles/mavlink_tlog.py, which writes what ArduPilot
and PX4 send, as a ground station records it; and the shared ArduPlane tlog when ../shared is present."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.mavlink import compass as ardupilot  # noqa: E402
from magcal.errors import CalibrationRefused, RecordingError  # noqa: E402
from magcal.logs import read_log, TLOG  # noqa: E402
from magcal.logs.tlog import _decode_param  # noqa: E402
from magcal.recording import read_recording  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402
from tests.doubles.ardupilot_log import compass_params  # noqa: E402
from tests.doubles.mavlink_tlog import ardupilot_tlog, mavlink, px4_tlog, write_tlog  # noqa: E402

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "logs" / "arduplane_vtol.tlog"
PARAMS = {**compass_params((120.0, -80.0, 300.0), diagonals=(1.1, 0.95, 1.02), offdiagonals=(0.02, -0.01, 0.03)),
          "COMPASS_DEV_ID": 97539, "COMPASS_USE": 1}


@pytest.fixture(scope="module")
def turn():
    return simulated_recording(place="A", seed=1, still_s=0.5, turn_s=4.0)


def test_ardupilot_raw_imu_in_si_units_with_the_param_value_calibration_undone(tmp_path, turn):
    path = ardupilot_tlog(tmp_path / "a.tlog", turn, PARAMS)
    rec = read_recording(path)
    assert rec.metadata["autopilot"] == "ardupilot" and rec.metadata["imu_message"] == "RAW_IMU"
    assert len(rec) == len(turn)
    np.testing.assert_allclose(rec.t, turn.t, atol=1e-6)
    np.testing.assert_allclose(rec.accel, turn.accel, atol=GRAVITY_MG_STEP)
    np.testing.assert_allclose(rec.gyro, turn.gyro, atol=0.0006)  # whole mrad/s
    # Whole milligauss in the message: 0.05 µT, over the diagonal.
    np.testing.assert_allclose(rec.mag[rec.has_mag], turn.mag[rec.has_mag], atol=0.06)
    cal = rec.current
    assert cal.method == "flown" and cal.device["autopilot"] == "ardupilot" and cal.device["compass"] == 1
    assert cal.device["params"]["COMPASS_OFS_X"] == 120.0 and cal.device["params"]["COMPASS_DEV_ID"] == 97539
    hard, soft = ardupilot.as_hard_soft(PARAMS, 1)
    np.testing.assert_allclose(cal.hard_iron, hard)
    np.testing.assert_allclose(cal.soft_iron, soft)
    assert np.isfinite(rec.extra["ref_yaw"]).all() and np.isfinite(rec.extra["throttle"][50:]).all()
    assert rec.extra["throttle"][-1] == pytest.approx(0.4)


GRAVITY_MG_STEP = 9.80665 / 1000 * 0.51


def test_scaled_imu2_is_compass_2(tmp_path, turn):
    params = {**compass_params((10.0, 20.0, -30.0), compass=2)}
    path = ardupilot_tlog(tmp_path / "c2.tlog", turn, params, compass=2, version=1)
    with pytest.raises(RecordingError, match="has no RAW_IMU or SCALED_IMU or HIGHRES_IMU messages.*SCALED_IMU2"):
        read_recording(path)
    rec = read_recording(path, compass=2)
    assert rec.metadata["imu_message"] == "SCALED_IMU2"
    np.testing.assert_allclose(rec.current.hard_iron, [-1.0, -2.0, 3.0])
    np.testing.assert_allclose(rec.mag[rec.has_mag], turn.mag[rec.has_mag], atol=0.06)


def test_px4_highres_imu_with_bytewise_int_params(tmp_path, turn):
    params = {"CAL_MAG0_ID": 396825, "CAL_MAG0_XOFF": 0.05, "CAL_MAG0_YOFF": -0.12, "CAL_MAG0_ZOFF": 0.2,
              "CAL_MAG0_XSCALE": 1.05, "CAL_MAG0_YSCALE": 0.97, "CAL_MAG0_ZSCALE": 1.0, "CAL_MAG0_ROT": -1,
              "CAL_MAG_PRIME": 396825, "SENS_BOARD_ROT": 0}
    path = px4_tlog(tmp_path / "p.tlog", turn, params, mag_every=2)
    rec = read_recording(path)
    assert rec.metadata["autopilot"] == "px4" and rec.metadata["imu_message"] == "HIGHRES_IMU"
    assert rec.current.device["params"]["CAL_MAG0_ID"] == 396825  # decoded from its bytes, not 5.6e-40
    np.testing.assert_allclose(rec.current.hard_iron, [5.0, -12.0, 20.0], atol=1e-5)
    assert rec.has_mag.sum() == (len(turn) + 1) // 2  # fields_updated: a new field every other message
    np.testing.assert_allclose(rec.mag[rec.has_mag], turn.mag[rec.has_mag], atol=1e-4)
    np.testing.assert_allclose(rec.accel, turn.accel, atol=1e-5)


def test_param_value_decoding_follows_the_autopilot():
    mav = mavlink(2)
    import struct
    as_bytes = struct.unpack("<f", struct.pack("<i", 396825))[0]
    px4 = mav.param_value_encode(b"CAL_MAG0_ID", as_bytes, 6, 1, 0)
    ardu = mav.param_value_encode(b"COMPASS_DEV_ID", 396825.0, 6, 1, 0)
    real = mav.param_value_encode(b"CAL_MAG0_XOFF", 0.25, 9, 1, 0)
    assert _decode_param(px4, 12) == 396825
    assert _decode_param(ardu, 3) == 396825.0
    assert _decode_param(real, 12) == 0.25
    negative = mav.param_value_encode(b"CAL_MAG0_ROT", struct.unpack("<f", struct.pack("<i", -1))[0], 6, 1, 0)
    assert _decode_param(negative, 12) == -1


def test_duplicates_and_a_ground_clock_step_are_handled(tmp_path, turn):
    path = ardupilot_tlog(tmp_path / "dup.tlog", turn, PARAMS, duplicate=True, step_back_at=300)
    rec = read_recording(path)
    assert len(rec) == len(turn)
    assert rec.metadata["imu_repeated_times_dropped"] == str(len(turn))
    np.testing.assert_allclose(rec.t, turn.t, atol=1e-6)


def test_a_too_slow_imu_converts_but_is_refused_for_a_fit_by_name(tmp_path, turn, run_cli):
    path = ardupilot_tlog(tmp_path / "slow.tlog", turn, PARAMS, rate_hz=4)
    result = run_cli("convert", path, "-o", tmp_path / "slow.csv", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["imu_rate_hz"] == "4" and "`fit` will refuse it" in summary["warnings"][0]
    assert summary["current_calibration"]["params"]["COMPASS_OFS_X"] == 120.0
    thinned = turn.gyro[::25]  # the rows a 4 Hz stream keeps
    rate = np.degrees(np.percentile(np.linalg.norm(thinned, axis=1), 95))
    with pytest.raises(CalibrationRefused, match=rf"IMU at 4 Hz, too slow to fit: it turns at up to {rate:.0f} °/s "
                                                 rf".* {rate / 4:.0f}° per sample.*needs {rate / 5:.0f} Hz or more"):
        read_log(path, TLOG, for_fit=True)
    result = run_cli("fit", path)
    assert result.exit_code == 1
    assert "too slow to fit" in result.stderr and result.stderr.count("\n") == 1
    fast = ardupilot_tlog(tmp_path / "ok.tlog", turn, PARAMS, rate_hz=50)  # under 4° a sample
    read_log(fast, TLOG, for_fit=True)


def test_a_tlog_without_imu_messages_says_so(tmp_path, run_cli):
    mav = mavlink(2)
    hb = mav.heartbeat_encode(2, 3, 81, 0, 4, 3).pack(mav)
    path = tmp_path / "hb.tlog"
    write_tlog(path, [(1_765_000_000_000_000 + i * 1000, hb) for i in range(5)])
    result = run_cli("fit", path)
    assert result.exit_code == 2
    assert "has no IMU messages (RAW_IMU, SCALED_IMU2/3 or HIGHRES_IMU)" in result.stderr
    assert "imu-instance" not in result.stderr


def test_a_tlog_without_parameters_has_no_current_calibration(tmp_path, turn):
    path = ardupilot_tlog(tmp_path / "np.tlog", turn, {})
    rec = read_recording(path)
    assert rec.current is None
    assert "no PARAM_VALUE" in rec.metadata["calibration_source"]


@pytest.mark.slow
def test_the_shared_vtol_tlog_is_read_and_refused_for_its_4_hz(tmp_path, run_cli):
    if not SHARED.exists():
        pytest.skip(f"shared data {SHARED} is not present")
    rec = read_recording(SHARED)
    assert rec.metadata["imu_message"] == "RAW_IMU" and rec.metadata["compasses"] == "2"
    assert 3.5 < rec.rate_hz < 4.5
    assert rec.current.device["params"]["COMPASS_OFS_X"] == pytest.approx(4.528585910797119)
    assert 40 < np.median(np.linalg.norm(rec.mag[rec.has_mag], axis=1)) < 70  # µT
    assert rec.metadata["gps_lat"].startswith("-35.36")
    result = run_cli("fit", SHARED)
    assert result.exit_code == 1 and "too slow to fit" in result.stderr


def test_a_reboot_mid_log_keeps_the_longest_boot_session(tmp_path, turn):
    first = ardupilot_tlog(tmp_path / "a.tlog", turn, PARAMS)
    short = turn.select(slice(0, 100))
    second = ardupilot_tlog(tmp_path / "b.tlog", short, PARAMS, boot_us=3_000_000)  # rebooted: time from 3 s
    path = tmp_path / "both.tlog"
    path.write_bytes(first.read_bytes() + second.read_bytes())
    rec = read_recording(path)
    assert len(rec) == len(turn) and rec.metadata["boot_sessions"] == "2"
    np.testing.assert_allclose(rec.t, turn.t, atol=1e-6)


def test_compass_motor_compensation_is_undone_from_the_logged_throttle(tmp_path, turn):
    params = {**PARAMS, "COMPASS_MOTCT": 1, "COMPASS_MOT_X": 50.0, "COMPASS_MOT_Y": -20.0, "COMPASS_MOT_Z": 80.0}
    rec = read_recording(ardupilot_tlog(tmp_path / "mot.tlog", turn, params))
    assert rec.metadata["motor_compensation"].startswith("undone from the log's throttle")
    np.testing.assert_allclose(rec.mag[rec.has_mag], turn.mag[rec.has_mag], atol=0.06)
