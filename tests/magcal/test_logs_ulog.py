"""PX4 ULog logs (magcal/logs/ulog.py): the excerpt of PX4/pyulog's sample log in fixtures/logs, logs rewritten
from it with pyulog's writer (tests/doubles/ulog_file.py), and the whole sample when ../shared is present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyulog")

from devices.mavlink import px4_compass  # noqa: E402
from magcal.errors import RecordingError  # noqa: E402
from magcal.logs.ulog import _magnetometer, rotation_matrix  # noqa: E402
from magcal.recording import read_recording  # noqa: E402
from tests.doubles.ulog_file import rewrite  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
EXCERPT = REPO / "fixtures" / "logs" / "px4_sample_excerpt.ulg"
SHARED = REPO.parent / "shared" / "data" / "logs" / "px4_sample.ulg"


def _logged_field_uT(path):
    """sensor_combined's magnetometer_ga at each new reading, in µT: what PX4 applied its calibration to get."""
    from pyulog import ULog

    data = ULog(str(path), ["sensor_combined"]).get_dataset("sensor_combined").data
    return np.column_stack([data[f"magnetometer_ga[{i}]"] for i in range(3)]) * 100.0


def _assert_each_is_logged(corrected, logged):
    """Every corrected reading is one of the logged fields (to float32 precision)."""
    distance = np.linalg.norm(corrected[:, None, :] - logged[None, ::1, :], axis=2).min(axis=1)
    assert distance.max() < 1e-4


def test_the_excerpt_reads_in_uT_with_cal_mag0_as_its_current_calibration():
    rec = read_recording(EXCERPT)
    assert rec.metadata["log"] == "px4-ulog" and rec.metadata["mag_topic"] == "sensor_combined"
    assert rec.rate_hz == pytest.approx(250, rel=0.01)
    assert np.median(np.linalg.norm(rec.accel, axis=1)) == pytest.approx(9.8, abs=0.3)
    cal = rec.current
    assert cal.method == "flown" and cal.heading_mode == "tilt"
    assert cal.device["autopilot"] == "px4" and cal.device["compass"] == 1
    params = cal.device["params"]
    assert params["CAL_MAG0_XOFF"] == pytest.approx(0.02824728563427925)
    # CAL_MAG0_ROT is -1 (internal) and SENS_BOARD_ROT 0: hard iron is the offsets, in µT.
    np.testing.assert_allclose(cal.hard_iron, [2.824728563427925, -20.02083659172058, -13.690485060214996])
    np.testing.assert_allclose(cal.soft_iron, np.eye(3))
    # The readings are raw: the calibration in force turns them back into exactly what PX4 logged.
    raw = rec.mag[rec.has_mag]
    logged = _logged_field_uT(EXCERPT)
    _assert_each_is_logged(cal.correct(raw), np.unique(logged, axis=0))
    assert 30 < np.median(np.linalg.norm(logged, axis=1)) < 60  # the Earth's field, in µT
    assert np.isfinite(rec.extra["ref_yaw"]).mean() > 0.99  # vehicle_attitude held onto the rows
    assert ((rec.extra["ref_yaw"][np.isfinite(rec.extra["ref_yaw"])] >= 0)
            & (rec.extra["ref_yaw"][np.isfinite(rec.extra["ref_yaw"])] < 360)).all()
    assert float(rec.metadata["time_zero_s"]) > 0


def test_scale_odiag_and_rotation_are_undone(tmp_path):
    params = {"CAL_MAG0_XSCALE": 1.1, "CAL_MAG0_YSCALE": 0.9, "CAL_MAG0_ZSCALE": 1.05, "CAL_MAG0_XODIAG": 0.03,
              "CAL_MAG0_YODIAG": -0.02, "CAL_MAG0_ZODIAG": 0.01, "CAL_MAG0_ROT": 2}  # external, yaw 90°
    path = rewrite(EXCERPT, tmp_path / "rot.ulg", params=params)
    rec = read_recording(path)
    r = rotation_matrix(2)
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    offset, scale, _ = px4_compass.correction_of(rec.current.device["params"], 0)
    np.testing.assert_allclose(rec.current.hard_iron, r @ offset * 100)
    np.testing.assert_allclose(rec.current.soft_iron, r @ scale @ r.T)
    raw = rec.mag[rec.has_mag]
    logged = _logged_field_uT(path)
    _assert_each_is_logged(rec.current.correct(raw), np.unique(logged, axis=0))


def test_a_calibration_changed_in_flight_is_undone_by_the_one_in_force_at_each_reading(tmp_path):
    from pyulog import ULog

    start = ULog(str(EXCERPT), ["sensor_combined"]).get_dataset("sensor_combined").data["timestamp"][0]
    change_at = int(start) + 4_000_000
    path = rewrite(EXCERPT, tmp_path / "changed.ulg", changes=[(change_at, "CAL_MAG0_XOFF", 0.5)])
    rec = read_recording(path)
    assert rec.current.device["params"]["CAL_MAG0_XOFF"] == 0.5  # the one in force at the end
    before = read_recording(EXCERPT)
    t_change = (change_at - start) / 1e6
    late, early = rec.has_mag & (rec.t > t_change + 0.02), rec.has_mag & (rec.t < t_change - 0.02)
    np.testing.assert_allclose(rec.mag[early], before.mag[early])
    np.testing.assert_allclose(rec.mag[late, 0] - before.mag[late, 0], (0.5 - 0.02824728563427925) * 100, atol=1e-4)


def test_an_uncalibrated_slot_is_the_identity(tmp_path):
    path = rewrite(EXCERPT, tmp_path / "uncal.ulg", params={"CAL_MAG0_ID": 0, "CAL_MAG_PRIME": 0})
    rec = read_recording(path)
    assert rec.current.method == "identity"
    np.testing.assert_allclose(rec.current.hard_iron, 0)


def test_a_log_without_the_imu_topic_names_what_it_holds(tmp_path):
    path = rewrite(EXCERPT, tmp_path / "noimu.ulg", drop_topics=("sensor_combined",))
    with pytest.raises(RecordingError, match=r"has no sensor_combined messages .*it holds the topics vehicle_attitude"):
        read_recording(path)


def test_a_log_without_a_magnetometer_says_which_topics_it_looked_for(tmp_path):
    def no_mag(name, data):
        if name == "sensor_combined":
            data["magnetometer_timestamp_relative"][:] = 2147483647  # PX4's "no sample"

    path = rewrite(EXCERPT, tmp_path / "nomag.ulg", edit=no_mag)
    with pytest.raises(RecordingError, match="has a sensor_combined topic but no magnetometer readings in it"):
        read_recording(path)
    with pytest.raises(RecordingError, match="has no vehicle_magnetometer or sensor_mag topic and no magnetometer"):
        _magnetometer(path, {("sensor_combined", 0): {"timestamp": np.arange(3)}}, 1)


def test_compass_2_of_a_one_magnetometer_log_is_refused(run_cli, tmp_path):
    result = run_cli("convert", EXCERPT, "-o", tmp_path / "x.csv", "--compass", "2")
    assert result.exit_code == 2
    assert "logs one magnetometer" in result.stderr and "Traceback" not in result.output


def _topics(n, name, **columns):
    t = np.arange(n, dtype=np.uint64) * 10_000 + 1_000_000
    data = {"timestamp": t, **columns}
    return {(name, 0): data, ("sensor_combined", 0): {"timestamp": t}}


def test_vehicle_magnetometer_is_calibrated_and_sensor_mag_raw_in_new_px4():
    n = 5
    field = {f"magnetometer_ga[{i}]": np.full(n, 0.1 * (i + 1)) for i in range(3)}
    name, _, values, device, count, raw = _magnetometer("x.ulg", _topics(n, "vehicle_magnetometer", device_id=np.full(
        n, 396825), **field), 1)
    assert (name, device, count, raw) == ("vehicle_magnetometer", 396825, 1, False)
    np.testing.assert_allclose(values[0], [0.1, 0.2, 0.3])
    xyz = {a: np.full(n, 0.2) for a in "xyz"}
    name, _, _, _, _, raw = _magnetometer("x.ulg", _topics(n, "sensor_mag", device_id=np.full(n, 7), **xyz), 1)
    assert (name, raw) == ("sensor_mag", True)
    old = _topics(n, "sensor_mag", x_raw=np.zeros(n), **xyz)  # PX4 before 1.11: the driver calibrated it
    assert _magnetometer("x.ulg", old, 1)[5] is False
    with pytest.raises(RecordingError, match="has 1 sensor_mag instance"):
        _magnetometer("x.ulg", old, 2)


def test_a_damaged_ulog_is_one_sentence(tmp_path, run_cli):
    path = tmp_path / "cut.ulg"
    path.write_bytes(EXCERPT.read_bytes()[:3000])
    result = run_cli("fit", path)
    assert result.exit_code in (1, 2) and "Traceback" not in result.output
    assert result.stderr.count("\n") == 1


@pytest.mark.slow
def test_the_whole_shared_sample_converts_with_its_calibration(tmp_path, run_cli):
    if not SHARED.exists():
        pytest.skip(f"shared data {SHARED} is not present")
    result = run_cli("convert", SHARED, "-o", tmp_path / "x.csv", "--json")
    assert result.exit_code == 0, result.output
    rec = read_recording(tmp_path / "x.csv")
    assert len(rec) > 17000 and rec.has_mag.sum() > 5000  # ~87 Hz of new readings
    direct = read_recording(SHARED)
    assert direct.current.device["params"]["CAL_MAG0_ZOFF"] == pytest.approx(-0.13690485060214996)
    logged = _logged_field_uT(SHARED)
    raw = direct.mag[direct.has_mag]
    _assert_each_is_logged(direct.current.correct(raw), np.unique(logged, axis=0))


class _Topic:
    def __init__(self, name, data, multi_id=0):
        self.name, self.data, self.multi_id = name, data, multi_id


class _Log:
    """What pyulog's ULog gives the reader (data_list, parameters, info), for layouts of PX4 versions whose logs
    pyulog's writer cannot make from the fixture (topics it does not hold): msg/*.msg field names of PX4 1.12+."""

    def __init__(self, topics, params):
        self.data_list, self.initial_parameters, self.changed_parameters = topics, params, []
        self.msg_info_dict = {"ver_sw": "test"}

    def get_version_info_str(self):
        return "v1.14.0"


def _new_px4_log(rec, params, n_mags=2):
    t_us = (1_000_000 + np.round(rec.t * 1e6)).astype(np.uint64)
    combined = {"timestamp": t_us, "accelerometer_timestamp_relative": np.zeros(len(t_us), np.int32)}
    for i in range(3):
        combined[f"gyro_rad[{i}]"], combined[f"accelerometer_m_s2[{i}]"] = rec.gyro[:, i], rec.accel[:, i]
    topics = [_Topic("sensor_combined", combined)]
    has = rec.has_mag
    for instance in range(n_mags):
        slot = 1 - instance  # instance 0 is calibrated in slot 1 (PX4 sorts slots by priority, not instance)
        offset, scale, _ = px4_compass.correction_of(params, slot)
        r = rotation_matrix(int(params[f"CAL_MAG{slot}_ROT"]))
        sensor = rec.mag[has] @ r  # raw in the sensor frame: body = R · sensor
        field = px4_compass.apply(sensor * 0.01, offset, scale, r)
        data = {"timestamp": t_us[has], "timestamp_sample": t_us[has] - 500,
                "device_id": np.full(has.sum(), params[f"CAL_MAG{slot}_ID"])}
        data.update({f"magnetometer_ga[{i}]": field[:, i] for i in range(3)})
        topics.append(_Topic("vehicle_magnetometer", data, instance))
    return _Log(topics, params)


def test_vehicle_magnetometer_of_new_px4_by_device_id_and_rotation(monkeypatch):
    from magcal.logs import ulog
    from magcal.simulation import simulated_recording

    rec = simulated_recording(place="A", seed=2, still_s=0.5, turn_s=3.0)
    params = {"CAL_MAG0_ID": 111, "CAL_MAG0_ROT": 4, "CAL_MAG0_XOFF": 0.1, "CAL_MAG0_YOFF": 0.0, "CAL_MAG0_ZOFF": 0.0,
              "CAL_MAG1_ID": 222, "CAL_MAG1_ROT": 8, "CAL_MAG1_XOFF": -0.05, "CAL_MAG1_YOFF": 0.2,
              "CAL_MAG1_ZOFF": -0.1, "CAL_MAG1_XSCALE": 1.1, "CAL_MAG1_YODIAG": 0.02, "SENS_BOARD_ROT": 0}
    monkeypatch.setattr(ulog, "_open", lambda path, topics: _new_px4_log(rec, params))
    got = ulog.read_ulog("new.ulg", compass=1)
    assert got["metadata"]["mag_calibration_slot"] == "1" and got["metadata"]["compasses"] == "2"
    np.testing.assert_allclose(got["mag"][rec.has_mag], rec.mag[rec.has_mag], atol=1e-9)  # raw, body frame
    cal = got["current"]
    r = rotation_matrix(8)
    offset, scale, _ = px4_compass.correction_of(params, 1)
    np.testing.assert_allclose(cal.hard_iron, r @ offset * 100)
    np.testing.assert_allclose(cal.soft_iron, r @ scale @ r.T)
    second = ulog.read_ulog("new.ulg", compass=2)
    assert second["metadata"]["mag_calibration_slot"] == "0"
    np.testing.assert_allclose(second["mag"][rec.has_mag], rec.mag[rec.has_mag], atol=1e-9)
    with pytest.raises(RecordingError, match="has 2 vehicle_magnetometer instance"):
        ulog.read_ulog("new.ulg", compass=3)


def test_a_sensor_combined_of_unknown_fields_is_named(monkeypatch):
    from magcal.logs import ulog

    log = _Log([_Topic("sensor_combined", {"timestamp": np.arange(3, dtype=np.uint64), "gyro_rad_s[0]": np.zeros(3)})],
               {})
    monkeypatch.setattr(ulog, "_open", lambda path, topics: log)
    with pytest.raises(RecordingError, match="without gyro_rad or accelerometer_m_s2 .*its fields are gyro_rad_s"):
        ulog.read_ulog("old.ulg")


def test_a_log_on_which_pyulog_would_loop_forever_is_refused():
    import threading

    outcome = []

    def read():
        try:
            read_recording(REPO / "fixtures" / "logs" / "px4_sample_damaged.ulg")
        except RecordingError as exc:
            outcome.append(str(exc))

    worker = threading.Thread(target=read, daemon=True)  # a daemon: a regression fails here instead of hanging
    worker.start()
    worker.join(30)
    assert outcome and "it is damaged" in outcome[0]
