"""ROS 1 bags (magcal/logs/rosbag.py through rosbags' AnyReader): synthetic bags from tests/doubles/ros1_bag.py,
their ROS 2 conversions by `rosbags-convert`, the read-time checks (frames, a normalising driver, NaN readings),
and the shared Phidgets bag when ../shared is present."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from magcal.errors import CalibrationRefused, RecordingError, UsageError  # noqa: E402
from magcal.recording import read_recording  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402
from tests.doubles.ros1_bag import write_ros1_bag  # noqa: E402

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "logs" / "phidgets_imu_upside_down.bag"


@pytest.fixture(scope="module")
def turn():
    rec = simulated_recording(place="A", seed=1, still_s=0.5, turn_s=4.0)
    mag = rec.mag.copy()
    mag[1::2] = np.nan  # a magnetometer at half the IMU's rate
    return rec, mag


def _convert(src: Path, dst: Path, storage: str) -> Path:
    tool = shutil.which("rosbags-convert")
    if tool is None:
        pytest.skip("rosbags-convert is not on PATH")
    subprocess.run([tool, "--src", str(src), "--dst", str(dst), "--dst-storage", storage], check=True,
                   capture_output=True, timeout=120)
    return dst


def _same(a, b):
    np.testing.assert_array_equal(a.t, b.t)
    for name in ("accel", "gyro", "mag"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for key in ("time_zero_s", "imu_topic", "mag_topic", "imu_frame", "mag_frame", "clock"):
        assert a.metadata[key] == b.metadata[key]


def test_a_ros1_bag_reads_in_frd_and_uT(tmp_path, turn):
    rec, mag = turn
    path = write_ros1_bag(tmp_path / "a.bag", rec.t, rec.accel, rec.gyro, mag)
    got = read_recording(path)
    assert got.metadata["log"] == "ros1-bag" and got.current is None
    np.testing.assert_allclose(got.t, rec.t, atol=1e-9)
    np.testing.assert_allclose(got.accel, rec.accel, atol=1e-12)
    np.testing.assert_allclose(got.gyro, rec.gyro, atol=1e-12)
    np.testing.assert_allclose(got.mag[::2], rec.mag[::2], atol=1e-9)
    assert np.isnan(got.mag[1::2]).all()


@pytest.mark.slow  # rosbags-convert runs twice as a program, as a user runs it
def test_a_ros1_bag_and_its_ros2_conversions_give_identical_recordings(tmp_path, turn):
    rec, mag = turn
    bag = write_ros1_bag(tmp_path / "a.bag", rec.t, rec.accel, rec.gyro, mag, nan_between=True)
    ros1 = read_recording(bag)
    for storage in ("sqlite3", "mcap"):
        ros2 = read_recording(_convert(bag, tmp_path / f"ros2_{storage}", storage))
        assert ros2.metadata["log"] == "ros2-bag"
        _same(ros1, ros2)


def test_nan_readings_are_dropped_not_fitted(tmp_path, turn):
    rec, mag = turn
    path = write_ros1_bag(tmp_path / "nan.bag", rec.t, rec.accel, rec.gyro, mag, nan_between=True)
    got = read_recording(path)
    assert got.has_mag.sum() == np.isfinite(mag[:, 0]).sum()
    assert got.metadata["mag_non_finite_dropped"] == str(np.isnan(mag[:, 0]).sum())


def test_a_magnetometer_in_another_frame_needs_an_axes_map(tmp_path, turn, run_cli):
    rec, mag = turn
    # The magnetometer's frame is turned 180° about z from the IMU's: its x and y point the other way.
    flipped = mag * [-1, -1, 1]
    path = write_ros1_bag(tmp_path / "frames.bag", rec.t, rec.accel, rec.gyro, flipped, mag_frame_id="mag_link")
    with pytest.raises(RecordingError, match="magnetometer .* in frame 'mag_link' and its IMU .* in frame 'imu'"):
        read_recording(path)
    result = run_cli("fit", path)
    assert result.exit_code == 2 and "--axes imu:MAP;mag:MAP" in result.stderr
    # FLU -> FRD is x,-y,-z; with the mag frame's x and y reversed first: -x,y,-z.
    got = read_recording(path, axes="mag:-x,y,-z")
    np.testing.assert_allclose(got.mag[::2], rec.mag[::2], atol=1e-9)
    np.testing.assert_allclose(got.accel, rec.accel, atol=1e-12)
    assert got.metadata["mag_axes"] == "-x,y,-z" and got.metadata["imu_axes"] == "x,-y,-z"
    same = write_ros1_bag(tmp_path / "slash.bag", rec.t, rec.accel, rec.gyro, mag, frame_id="imu_link",
                          mag_frame_id="/imu_link")  # a ROS 1 tf name with and without its leading slash
    assert read_recording(same).has_mag.sum() == np.isfinite(mag[:, 0]).sum()
    with pytest.raises(UsageError, match="mirrors the frame"):
        read_recording(path, axes="mag:x,y,-z")
    with pytest.raises(UsageError, match="--axes"):
        read_recording(path, axes="mag:q,r,s")


def test_a_normalising_driver_is_refused_or_fitted_with_a_warning_under_force(tmp_path, turn, run_cli):
    rec, mag = turn
    path = write_ros1_bag(tmp_path / "norm.bag", rec.t, rec.accel, rec.gyro, mag, normalise_to_uT=100.0)
    with pytest.raises(CalibrationRefused, match=r"one constant magnitude \(100 µT .*driver normalises the field"):
        read_recording(path, for_fit=False)
    result = run_cli("fit", path)
    assert result.exit_code == 1 and "normalises" in result.stderr
    forced = read_recording(path, allow_constant_field=True)
    assert "fitted only because of --force" in forced.metadata["warning"]
    result = run_cli("convert", path, "-o", tmp_path / "n.csv")  # convert writes what the log holds, and says so
    assert result.exit_code == 0 and "warning: " in result.stderr and "normalises" in result.stderr


def test_a_real_magnetometer_that_is_well_calibrated_is_not_taken_for_a_normalised_one(tmp_path, turn):
    rec, mag = turn
    rng = np.random.default_rng(3)
    unit = mag / np.linalg.norm(mag, axis=1, keepdims=True)
    noisy = unit * 50.0 + rng.normal(0, 0.15, mag.shape)  # a perfect sphere but for one LSB of noise
    path = write_ros1_bag(tmp_path / "good.bag", rec.t, rec.accel, rec.gyro, noisy)
    assert read_recording(path).has_mag.sum() == np.isfinite(mag[:, 0]).sum()


@pytest.mark.slow
def test_the_shared_bag_and_its_ros2_conversions_are_identical(tmp_path):
    if not SHARED.exists():
        pytest.skip(f"shared data {SHARED} is not present")
    ros1 = read_recording(SHARED)
    assert ros1.metadata["log"] == "ros1-bag" and ros1.rate_hz == pytest.approx(250, rel=0.02)
    assert 6900 < ros1.has_mag.sum() < 7000 and int(ros1.metadata["mag_non_finite_dropped"]) > 6900  # half NaN
    assert np.median(ros1.accel[:, 2]) == pytest.approx(9.8, abs=0.3)  # upside down: FRD z points up, +g
    for storage in ("sqlite3", "mcap"):
        _same(ros1, read_recording(_convert(SHARED, tmp_path / f"phidgets_{storage}", storage)))


def test_of_a_driver_topic_and_a_filter_republishing_it_the_raw_one_is_taken(tmp_path, turn):
    from tests.doubles.ros2_bag import write_ros2_bag

    rec, mag = turn
    path = write_ros2_bag(tmp_path / "madgwick", rec.t, rec.accel, rec.gyro, mag, imu_topic="/imu/data_raw",
                          extra_topics=[("/imu/data", "imu")])
    assert read_recording(path).metadata["imu_topic"] == "/imu/data_raw"
