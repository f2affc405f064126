"""mavlink:// boards against the fake PX4 vehicle (tests/doubles/px4_vehicle.py) over UDP and a pty. PX4 facts are
named in devices/mavlink/px4_board.py, px4_compass.py, rotations.py and in the fake."""

import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.errors import DeviceError  # noqa: E402
from devices.mavlink import px4_compass as px4  # noqa: E402
from devices.mavlink.link import decode_bytewise, encode_bytewise  # noqa: E402
from devices.mavlink.rotations import px4_rotation  # noqa: E402
from devices.registry import open_board  # noqa: E402
from firmware_protocol.record import CalibrationRecord  # noqa: E402
from tests.devices.test_mavlink import _stream  # noqa: E402  (the same read loop)
from tests.doubles.px4_vehicle import FakePx4Vehicle, default_params  # noqa: E402

SOFT = (1.02, 0.01, 0.0, 0.01, 0.98, -0.02, 0.0, -0.02, 1.0)


def test_bytewise_encoding_round_trips_integers_and_floats():
    for value in (0, 1, -1, 396825, 2 ** 31 - 1, -(2 ** 31)):
        assert decode_bytewise(encode_bytewise(value, 6), 6) == value
    assert decode_bytewise(encode_bytewise(1.25, 9), 9) == 1.25


def test_rotation_table_is_pxs_body_from_sensor():
    """ROTATION_YAW_90 (2) turns the sensor's x into the body's y; ROLL_180 (8) flips y and z."""
    assert np.allclose(px4_rotation(2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(px4_rotation(8), np.diag([1, -1, -1]), atol=1e-12)
    assert np.allclose(px4_rotation(38) @ px4_rotation(38).T, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError):
        px4_rotation(48)


@pytest.mark.parametrize("link", ["udp", "pty"])
def test_identifies_decodes_integers_and_streams_the_raw_field_in_the_body_frame(link):
    """CAL_MAG0_ROT = 2 (yaw 90, external): SCALED_IMU carries sensor_mag in the sensor frame, uncalibrated; the
    board turns it into the body frame, each reading once, at the message's IMU."""
    with FakePx4Vehicle(link=link, speed=4, params=default_params(external_rot=2)) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            assert board.info.kind == "px4" and board.info.name == "PX4 quadrotor (system 1) compass 1"
            assert board.bytewise  # AUTOPILOT_VERSION's PARAM_ENCODE_BYTEWISE
            assert board.params["CAL_MAG0_ID"] == 396825 and board.params["CAL_MAG1_ROT"] == -1
            assert board.info.uid == "sys1-mag0-dev60e19"
            time.sleep(0.3)
            assert vehicle.sent == []
            board.start_stream(50)
            assert (511, 26.0, 20000.0) in vehicle.commands
            samples = _stream(board, 1.5)
            origin = board.clock_origin_s
            board.stop_stream()
            assert (511, 26.0, 0.0) in vehicle.commands and not vehicle.intervals
    mags = [s for s in samples if s.mag is not None]
    assert len(mags) > 100
    readings = vehicle.mag_readings[1]
    times = np.array([r[0] for r in readings])
    for s in mags:  # the reading shown first in the message at or before the sample (50 Hz sensor, 50 Hz stream)
        near = np.flatnonzero(np.abs(times - origin - s.t) <= 0.021)
        assert min(np.abs(np.array(s.mag) - readings[i][1]).max() for i in near) < 0.11
    assert mags[0].accel[2] == pytest.approx(-9.8, abs=0.3)


def test_compass_two_of_a_one_imu_vehicle_takes_the_attitude_from_scaled_imu():
    with FakePx4Vehicle(link="udp", speed=4, imus=1) as vehicle:
        with open_board(f"mavlink://{vehicle.address}?compass=2") as board:
            assert board.info.uid == "sys1-mag1-dev60e09"
            board.start_stream()
            samples = _stream(board, 1.2)
        assert (511, 116.0, 20000.0) in vehicle.commands and (511, 26.0, 20000.0) in vehicle.commands
    imu = [s for s in samples if s.mag is None]
    assert len(imu) > 50 and all(abs(s.accel[2]) > 9 for s in imu)
    assert len([s for s in samples if s.mag is not None]) > 50


def test_write_back_reads_back_and_persists_with_power_compensation():
    """CAL_MAG_COMP_TYP 2: PX4 adds current (kA) × COMP before taking OFF off, so the offset written holds the
    turn's current: OFF = Rᵀ · hard + power · COMP, at the 2.5 A the vehicle reports."""
    params = default_params(external_rot=4)
    params["CAL_MAG_COMP_TYP"] = (6, 2)
    for axis, value in zip("XYZ", (0.05, -0.02, 0.1)):
        params[f"CAL_MAG0_{axis}COMP"] = (9, value)
    with FakePx4Vehicle(link="udp", params=params, current_A=2.5, speed=4) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            assert board.turn_current_A == pytest.approx(2.5)
            board.set_calibration(CalibrationRecord(hard_iron_uT=(-12.5, 3.25, 40.0), soft_iron=SOFT))
            held = board.get_calibration("active")
        assert np.allclose(held.hard_iron_uT, (-12.5, 3.25, 40.0), atol=1e-5)
        vehicle.reboot()
        r = px4_rotation(4)
        want = r.T @ np.array([-12.5, 3.25, 40.0]) * 0.01 + 2.5e-3 * np.array([0.05, -0.02, 0.1])
        got = [vehicle.value(f"CAL_MAG0_{a}OFF") for a in "XYZ"]
        assert np.allclose(got, want, atol=1e-6)
        s = r.T @ np.reshape(SOFT, (3, 3)) @ r
        assert vehicle.value("CAL_MAG0_XSCALE") == pytest.approx(s[0, 0], abs=1e-6)
        assert vehicle.value("CAL_MAG0_ID") == 396825 and vehicle.value("CAL_MAG0_ROT") == 4  # untouched
        hard, soft = px4.as_hard_soft(vehicle.plain_params(), 0, r, power=2.5e-3)
        assert np.allclose(hard, (-12.5, 3.25, 40.0), atol=1e-4) and np.allclose(soft, np.reshape(SOFT, (3, 3)),
                                                                                 atol=1e-6)


def test_restore_sets_integer_parameters_bytewise():
    with FakePx4Vehicle(link="udp") as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            saved = board.backup_state()["compass_params"]
            assert saved["CAL_MAG0_PRIO"] == 75 and saved["CAL_MAG0_ROT"] == -1
            vehicle.params["CAL_MAG0_PRIO"] = (6, 50)
            vehicle.params["CAL_MAG0_XOFF"] = (9, 0.5)
            board._fetch_params()
            assert sorted(board.restore_parameters(saved)) == ["CAL_MAG0_PRIO", "CAL_MAG0_XOFF"]
        assert vehicle.value("CAL_MAG0_PRIO") == 75 and vehicle.value("CAL_MAG0_XOFF") == pytest.approx(0.05)
        assert [t for name, _, t in vehicle.param_sets if name == "CAL_MAG0_PRIO"] == [6]  # MAV_PARAM_TYPE_INT32


def test_an_armed_px4_vehicle_is_refused_and_one_armed_later_gets_nothing_written():
    with FakePx4Vehicle(link="udp", armed=True) as vehicle:
        with pytest.raises(DeviceError, match="is armed; disarm it first"):
            open_board(f"mavlink://{vehicle.address}")
    with FakePx4Vehicle(link="udp") as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            vehicle.set_armed(True)
            with pytest.raises(DeviceError, match="is armed"):
                board.set_calibration(CalibrationRecord(hard_iron_uT=(1, 2, 3), soft_iron=SOFT))
        assert vehicle.param_sets == []


def test_a_custom_euler_rotation_is_read_from_roll_pitch_yaw():
    """CAL_MAGn_ROT 100 ("Custom Euler Angle") takes CAL_MAGn_ROLL, _PITCH and _YAW (degrees)."""
    from devices.mavlink.rotations import euler_matrix

    params = default_params(external_rot=100)
    params.update({"CAL_MAG0_ROLL": (9, 10.0), "CAL_MAG0_PITCH": (9, -5.0), "CAL_MAG0_YAW": (9, 30.0)})
    with FakePx4Vehicle(link="udp", params=params) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            assert np.allclose(board.rotation(), euler_matrix(10.0, -5.0, 30.0))
