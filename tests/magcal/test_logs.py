"""Logs as recordings: ArduPilot DataFlash (.bin, pymavlink's DFReader) and ROS 2 bags (rosbags), through every
command that reads a recording, and `magcal convert`.

The logs are written from one simulated turn by tests/doubles/ardupilot_log.py (ArduPilot's documented DataFlash
layout, with the vehicle's COMPASS_* calibration applied to the field as AP_Compass_Backend::correct_field does)
and tests/doubles/ros2_bag.py (rosbags' writer, FLU frame and tesla as REP-103 / sensor_msgs define them).
"""

import json

import numpy as np
import pytest

pytest.importorskip("pymavlink")
pytest.importorskip("rosbags")

from tests.doubles.ardupilot_log import compass_params, write_dataflash  # noqa: E402
from tests.doubles.ros2_bag import write_ros2_bag  # noqa: E402
from magcal.errors import RecordingError, UsageError  # noqa: E402
from magcal.recording import read_recording, write_recording  # noqa: E402

# DataFlash logs MAG fields as int16 milligauss: the turn is made at that resolution (0.1 µT), so the log's
# rounding loses nothing and every format must give the same calibration.
OFFSETS_MG = (120.0, -85.0, 43.0)


@pytest.fixture(scope="module")
def turn(tmp_path_factory):
    """One simulated turn (place B, magnetometer at half the IMU rate) written as CSV, DataFlash and two bags."""
    from magcal.simulation import simulated_recording

    rec = simulated_recording(place="B", seed=2, mag_rate_hz=50)
    rec.mag = np.round(rec.mag * 10.0) / 10.0
    folder = tmp_path_factory.mktemp("turn")
    paths = {"csv": folder / "turn.csv", "bin": folder / "turn.bin", "bag": folder / "bag",
             "mcap": folder / "bag_mcap" / "bag_mcap.mcap"}
    write_recording(paths["csv"], rec)
    write_dataflash(paths["bin"], rec.t, rec.accel, rec.gyro, rec.mag, compass_params(OFFSETS_MG), mag_lead_us=400)
    write_ros2_bag(paths["bag"], rec.t, rec.accel, rec.gyro, rec.mag)
    write_ros2_bag(folder / "bag_mcap", rec.t, rec.accel, rec.gyro, rec.mag, mcap=True)
    return rec, paths


def _fit_json(run_cli, path):
    result = run_cli("fit", path, "--json", "--force")  # place B fits "poor" (5.4°): the formats must agree anyway
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def csv_fit(turn):
    from click.testing import CliRunner

    from magcal.cli import cli

    return _fit_json(lambda *a: CliRunner().invoke(cli, [str(x) for x in a]), turn[1]["csv"])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["bin", "bag", "mcap"])
def test_every_format_gives_the_csvs_calibration(turn, csv_fit, run_cli, kind):
    """`magcal fit` on the DataFlash log, the bag folder and the lone .mcap gives the CSV's calibration (0.1 µT)."""
    results = {"csv": csv_fit, kind: _fit_json(run_cli, turn[1][kind])}
    csv, log = results["csv"]["calibration"], results[kind]["calibration"]
    assert results[kind]["method"] == results["csv"]["method"]
    assert np.allclose(log["hard_iron_uT"], csv["hard_iron_uT"], atol=0.1)
    assert np.allclose(log["soft_iron"], csv["soft_iron"], atol=2e-3)


@pytest.mark.parametrize("kind", ["bin", "bag", "db3"])
def test_logs_read_as_the_same_rows(turn, kind):
    """Same rows, the IMU's clock from zero, the magnetometer at its own rate on the IMU rows, FRD and µT."""
    rec, paths = turn
    log = read_recording(paths[kind] if kind != "db3" else paths["bag"] / "bag.db3")  # a lone sqlite3 file too
    assert len(log) == len(rec)
    assert np.array_equal(log.has_mag, rec.has_mag)
    assert np.allclose(log.t, rec.t - rec.t[0], atol=1e-9)
    assert np.allclose(log.accel, rec.accel, atol=1e-5)  # DataFlash logs float32
    assert np.allclose(log.gyro, rec.gyro, atol=1e-6)
    assert np.allclose(log.mag[log.has_mag], rec.mag[rec.has_mag], atol=1e-6)
    assert log.accel[0, 2] < -9  # level and still: FRD, z down
    assert float(log.metadata["imu_rate_hz"]) == pytest.approx(100)
    assert float(log.metadata["mag_rate_hz"]) == pytest.approx(50)
    if kind != "bin":
        assert log.metadata["imu_frame"] == log.metadata["mag_frame"] == "base_link"


def test_dataflash_undoes_the_whole_applied_calibration(tmp_path, sim_recording):
    """Offsets, COMPASS_DIA/ODI, COMPASS_SCALE and the logged motor compensation are all undone: the raw field
    comes back to within the log's milligauss rounding amplified by the inverse correction (pymavlink's
    tools/magfit_WMM.py remove_offsets undoes the same terms)."""
    rec = sim_recording
    params = compass_params((-210.0, 95.0, 330.0), (1.08, 0.93, 1.01), (0.03, -0.02, 0.015), scale=1.12)
    path = tmp_path / "cal.bin"
    write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, params, motor_mG=(4, -3, 6))
    log = read_recording(path)
    error = np.abs(log.mag[log.has_mag] - rec.mag[rec.has_mag])
    assert error.max() < 0.05 * 1.2 / 1.12 + 1e-9  # half a milligauss, through M^-1 (norm < 1.2) and the scale
    assert error.mean() < 0.03


def test_dataflash_picks_the_chosen_compass_and_imu(tmp_path, sim_recording):
    rec = sim_recording
    path = tmp_path / "two.bin"
    write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, compass_params((50, 60, 70), compass=2),
                    compass=2, imu_instance=1)
    log = read_recording(path, compass=2, imu_instance=2)
    assert np.allclose(log.mag[log.has_mag], rec.mag[rec.has_mag], atol=0.06)
    with pytest.raises(RecordingError, match=r"no MAG messages of compass 1; it holds IMU of instance 2; "
                                             r"MAG of instance 2"):
        read_recording(path, imu_instance=2)
    with pytest.raises(RecordingError, match="no IMU messages of IMU 1"):
        read_recording(path, compass=2)


def test_dataflash_of_arducopter_3_names_instances_imu2_and_mag2(tmp_path, sim_recording):
    rec = sim_recording
    path = tmp_path / "old.bin"
    write_dataflash(path, rec.t, rec.accel, rec.gyro, rec.mag, compass_params((-30, 20, 10), compass=2),
                    compass=2, imu_instance=1, old_names=True)
    log = read_recording(path, compass=2, imu_instance=2)
    assert np.allclose(log.mag[log.has_mag], rec.mag[rec.has_mag], atol=0.06)
    assert np.allclose(log.gyro, rec.gyro, atol=1e-6)


def test_dataflash_without_mag_names_what_it_has(tmp_path, sim_recording, run_cli):
    rec = sim_recording
    path = tmp_path / "nomag.bin"
    write_dataflash(path, rec.t, rec.accel, rec.gyro, np.full_like(rec.mag, np.nan), {})
    result = run_cli("fit", path)
    assert result.exit_code == 2
    assert "has no MAG messages of compass 1; it holds IMU of instance 1" in result.stderr
    assert result.stderr.count("\n") == 1


def test_a_bag_chooses_its_topics(tmp_path, sim_recording, run_cli):
    """The only matching topic is taken; two of one type need --imu-topic, and a wrong name lists the topics."""
    rec = sim_recording
    path = tmp_path / "two_imus"
    write_ros2_bag(path, rec.t[:400], rec.accel[:400], rec.gyro[:400], rec.mag[:400],
                   extra_topics=[("/camera/imu", "imu")])
    with pytest.raises(RecordingError, match=r"has 2 sensor_msgs/msg/Imu topics \(/camera/imu, /imu/data\); "
                                             "pick one with --imu-topic"):
        read_recording(path)
    assert len(read_recording(path, imu_topic="/camera/imu")) == 400
    result = run_cli("convert", path, "-o", tmp_path / "x.csv", "--imu-topic", "/imu/data", "--mag-topic", "/mag")
    assert result.exit_code == 2
    assert "has no topic /mag; its topics are: /camera/imu (sensor_msgs/msg/Imu), /imu/data" in result.stderr


@pytest.mark.parametrize("what, options, message", [
    ("no magnetometer", {"mag_topic": None},
     r"has no sensor_msgs/msg/MagneticField topic; its topics are: /imu/data \(sensor_msgs/msg/Imu\)"),
    ("an IMU without gyro", {"no_gyro": True},
     r"topic /imu/data carries no angular velocity \(gyro\) \(angular_velocity_covariance\[0\] is -1"),
])
def test_a_bag_that_lacks_a_sensor_is_refused(tmp_path, sim_recording, what, options, message):
    rec = sim_recording
    path = tmp_path / "bag"
    write_ros2_bag(path, rec.t[:50], rec.accel[:50], rec.gyro[:50], rec.mag[:50], **options)
    with pytest.raises(RecordingError, match=message):
        read_recording(path)


def test_unset_header_stamps_fall_back_to_bag_times(tmp_path, sim_recording):
    rec = sim_recording
    path = tmp_path / "nostamp"
    write_ros2_bag(path, rec.t[:300], rec.accel[:300], rec.gyro[:300], rec.mag[:300], start_ns=0, zero_stamps=True)
    log = read_recording(path)
    assert log.metadata["clock"].startswith("bag receive times")
    assert np.allclose(log.t, rec.t[:300], atol=1e-9)


def test_convert_writes_a_recording_with_the_logs_details(turn, run_cli, tmp_path):
    rec, paths = turn
    out = tmp_path / "from_bin.csv"
    result = run_cli("convert", paths["bin"], "-o", out)
    assert result.exit_code == 0, result.output
    assert f"{len(rec)} rows, {rec.has_mag.sum()} magnetometer readings" in result.stdout
    again = read_recording(out)
    assert again.metadata["log"] == "ardupilot-dataflash"
    assert again.metadata["logged_offsets_mG"] == "120 -85 43"
    assert np.allclose(again.mag[again.has_mag], rec.mag[rec.has_mag], atol=1e-5)


@pytest.mark.slow
def test_heading_compare_and_plot_read_logs(turn, run_cli, tmp_path):
    rec, paths = turn
    cal = tmp_path / "cal.json"
    assert run_cli("fit", paths["bag"], "-o", cal, "--force").exit_code == 0  # place B fits "poor" (5.4°)
    result = run_cli("heading", paths["bin"], "-c", cal, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["readings"] == rec.has_mag.sum()
    result = run_cli("compare", paths["mcap"], "--json")
    assert result.exit_code == 0, result.output
    pytest.importorskip("matplotlib")
    result = run_cli("plot", paths["bag"], "-o", tmp_path / "fig.png")
    assert result.exit_code == 0, result.output


def test_log_options_that_do_not_apply_are_refused(turn, run_cli):
    _, paths = turn
    result = run_cli("fit", paths["csv"], "--imu-topic", "/imu")
    assert result.exit_code == 2
    assert "--imu-topic applies to ROS bags only" in result.stderr
    with pytest.raises(UsageError, match="--compass applies to ArduPilot DataFlash logs, PX4 ULogs and MAVLink"):
        read_recording(paths["bag"], compass=2)


def test_a_broken_log_is_one_sentence(tmp_path, run_cli):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    result = run_cli("fit", path)
    assert result.exit_code == 2
    assert "cannot be read as a ROS 2 bag" in result.stderr
