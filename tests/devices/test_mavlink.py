"""mavlink:// boards against the fake ArduPilot vehicle (tests/doubles/ardupilot_vehicle.py), over a real
pseudo-terminal, over UDP and over TCP on 127.0.0.1. ArduPilot facts are named where they are used in the driver
(devices/mavlink/board.py, link.py, cadence.py, compass.py) and in the fake."""

import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.errors import BoardRejected, DeviceError  # noqa: E402
from devices.mavlink import compass as ardupilot  # noqa: E402
from devices.registry import open_board  # noqa: E402
from firmware_protocol.record import CalibrationRecord  # noqa: E402
from tests.doubles.ardupilot_vehicle import FakeArduPilotVehicle, default_params  # noqa: E402

SOFT = (1.02, 0.01, 0.0, 0.01, 0.98, -0.02, 0.0, -0.02, 1.0)


@pytest.fixture(params=["pty", "udp", "tcp"])
def vehicle(request):
    with FakeArduPilotVehicle(link=request.param, speed=4) as v:
        yield v


def _stream(board, seconds):
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples += board.read_samples(0.3)
    return samples


def test_identifies_and_streams_only_when_asked(vehicle):
    board = open_board(f"mavlink://{vehicle.address}")
    try:
        assert board.info.kind == "ardupilot"
        assert board.info.name == "ArduPilot quadrotor (system 1) compass 1"
        assert board.info.uid == "sys1-compass1-dev17d03"  # COMPASS_DEV_ID 97539
        time.sleep(0.3)
        assert vehicle.sent == [] and board.read_samples(0.2) == []
        board.start_stream(50)
        assert board.stream_method == "SET_MESSAGE_INTERVAL"
        assert (511, 27.0, 20000.0) in vehicle.commands  # RAW_IMU every 20 ms
        samples = _stream(board, 1.5)
        origin = board.clock_origin_s
        board.stop_stream()
        assert (511, 27.0, 0.0) in vehicle.commands  # back to its stream's default rate, not "stop" (-1)
        assert len(samples) > 100
    finally:
        board.close()
    assert not vehicle.intervals  # SR1_RAW_SENS is 0: the default is not to send it
    _check_imu(vehicle, samples, origin, msg_id=27)
    _check_compass_cadence(vehicle, samples, origin, compass=1, message_interval=0.02)


def _check_imu(vehicle, samples, origin, msg_id):
    """IMU samples come back in SI units and FRD at the vehicle's clock: acceleration within a milli-g (int16
    truncation), rates within a mrad/s."""
    sent = [s for s in vehicle.sent if s[0] == msg_id]
    times = np.array([s[1] for s in sent])
    imu = [s for s in samples if s.mag is None]
    assert imu
    for s in imu:
        i = int(np.argmin(np.abs(times - origin - s.t)))
        assert abs(times[i] - origin - s.t) < 1.5e-3  # SCALED_IMUn carry milliseconds
        accel, gyro = sent[i][2:4]
        assert np.allclose(s.accel, accel, atol=1e-3 * 9.81)
        assert np.allclose(s.gyro, gyro, atol=1e-3)
    assert imu[0].accel[2] == pytest.approx(-9.8, abs=0.3)  # level: z down


def _check_compass_cadence(vehicle, samples, origin, compass, message_interval, atol=0.12):
    """ArduPilot's compass is a 10 Hz average that every message repeats (AP_Compass_Backend::drain_accumulated_
    samples from the 10 Hz task): the board gives each update once, as the raw field (calibration and motor
    compensation undone) within the milligauss rounding, stamped at the centre of its averaging window within
    half a message interval (the time of the update is known to one message) and the window's own spread."""
    mags = [s for s in samples if s.mag is not None]
    updates = vehicle.compass_updates[compass]
    centres = np.array([u[1] for u in updates])
    first, last = mags[0].t + origin, mags[-1].t + origin
    expected = [u for u in updates if first - 0.03 <= u[1] <= last + 0.03]
    assert len(mags) <= len(expected) and len(mags) >= 0.9 * len(expected), (len(mags), len(expected))
    for s in mags:
        i = int(np.argmin(np.abs(centres - origin - s.t)))
        assert abs(centres[i] - origin - s.t) <= 0.5 * message_interval + 0.012, (centres[i] - origin, s.t)
        assert np.allclose(s.mag, updates[i][2], atol=atol), (s.mag, updates[i][2])
    gaps = np.diff([s.t for s in mags])
    assert np.median(gaps) == pytest.approx(0.1, abs=0.011)  # 10 Hz, whatever the stream rate


@pytest.mark.parametrize("rate_hz", [4.0, 25.0, 200.0])
def test_each_compass_value_is_taken_once_whatever_the_stream_rate(rate_hz):
    with FakeArduPilotVehicle(link="udp", speed=4) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.start_stream(rate_hz)
            samples = _stream(board, 2.0)
            origin = board.clock_origin_s
            board.stop_stream()
    interval = 1.0 / rate_hz
    mags = [s for s in samples if s.mag is not None]
    assert len(mags) >= 0.7 * min(rate_hz, 10.0) * 8  # 8 s of vehicle time, at 10 Hz or the stream's rate
    if rate_hz > 10:
        _check_compass_cadence(vehicle, samples, origin, 1, interval)
    else:  # slower than the compass: every message is new, the value at most one period old
        updates = vehicle.compass_updates[1]
        centres = np.array([u[1] for u in updates])
        for s in mags:
            i = int(np.argmin(np.abs(centres - origin - s.t)))
            assert abs(centres[i] - origin - s.t) <= 0.051
            assert np.allclose(s.mag, updates[i][2], atol=0.12)
    assert all(b.t > a.t for a, b in zip(samples, samples[1:]))


def test_falls_back_to_request_data_stream_and_puts_arduplanes_saved_rate_back():
    """ArduPlane saves the rate REQUEST_DATA_STREAM sets (persist_streamrates): SR1_RAW_SENS must be 3 again in
    its storage when the stream stops, and the backup keeps the rate it had when magcal connected."""
    params = default_params()
    params["SR1_RAW_SENS"] = 3.0
    with FakeArduPilotVehicle(link="udp", speed=4, message_interval=False, plane=True, params=params) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.start_stream()
            assert board.stream_method == "REQUEST_DATA_STREAM"
            assert vehicle.storage["SR1_RAW_SENS"] == 50.0   # what ArduPlane saved
            assert len([s for s in _stream(board, 1.0) if s.mag is not None]) > 20
            board.stop_stream()
            assert board.backup_state()["compass_params"]["SR1_RAW_SENS"] == 3.0
        assert vehicle.params["SR1_RAW_SENS"] == 3.0 and vehicle.storage["SR1_RAW_SENS"] == 3.0
        assert vehicle.data_stream_requests[-1] == (1, 3, 1)


@pytest.mark.parametrize("imus", [1, 2])
def test_compass_two_with_or_without_a_second_imu(imus):
    """ArduPilot sends SCALED_IMU2 with zero acceleration and rates when it has one IMU (send_scaled_imu): then
    the attitude comes from RAW_IMU and the field from SCALED_IMU2; with a second IMU both come from SCALED_IMU2."""
    params = default_params()
    params.update({"COMPASS_OFS2_X": 40.0, "COMPASS_DIA2_Y": 1.05})
    with FakeArduPilotVehicle(link="udp", speed=4, params=params, imus=imus,
                              compass_offsets_uT={2: (5.0, -3.0, 2.0)}) as vehicle:
        with open_board(f"mavlink://{vehicle.address}?compass=2") as board:
            assert board.info.uid == "sys1-compass2-dev20322"
            board.start_stream()
            samples = _stream(board, 1.5)
            origin = board.clock_origin_s
            board.stop_stream()
        assert (511, 116.0, 20000.0) in vehicle.commands
        _check_imu(vehicle, samples, origin, msg_id=27 if imus == 1 else 116)
        _check_compass_cadence(vehicle, samples, origin, compass=2, message_interval=0.02)


def test_motor_compensation_is_undone_and_kept_in_the_written_offsets():
    """COMPASS_MOTCT = 2 adds COMPASS_MOT × current to the field even while disarmed (correct_field): the samples
    are raw again, and the offsets written make the field centred at the turn's current."""
    params = default_params()
    params.update({"COMPASS_MOTCT": 2.0, "COMPASS_MOT_X": 30.0, "COMPASS_MOT_Y": -20.0, "COMPASS_MOT_Z": 45.0})
    with FakeArduPilotVehicle(link="udp", speed=4, params=params, current_A=2.5) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.start_stream()
            samples = _stream(board, 1.5)
            origin = board.clock_origin_s
            board.stop_stream()
            assert board.turn_current_A == pytest.approx(2.5, abs=0.05)
            # the current the driver undoes with is the last SYS_STATUS's, not quite the one of the 10 Hz value's
            # own battery read (the fake's reads scatter by 0.02 A): 45 mG/A x 0.06 A more
            _check_compass_cadence(vehicle, samples, origin, compass=1, message_interval=0.02, atol=0.12 + 0.27)
            board.set_calibration(CalibrationRecord(hard_iron_uT=(-12.5, 3.25, 40.0), soft_iron=SOFT))
            held = board.get_calibration("active")
        ofs = np.array([vehicle.params[f"COMPASS_OFS_{a}"] for a in "XYZ"])
        motor = np.array([30.0, -20.0, 45.0]) * board.turn_current_A
        want = np.array([125.0, -32.5, -400.0]) - np.linalg.solve(np.reshape(SOFT, (3, 3)), motor)
        assert np.allclose(ofs, want, atol=0.01)
        assert np.allclose(held.hard_iron_uT, (-12.5, 3.25, 40.0), atol=1e-4)
        # what the vehicle reports at that current for a raw reading at the hard iron is zero
        raw = np.array([-12.5, 3.25, 40.0]) * 10
        _, matrix, scale = ardupilot.correction_of(vehicle.params)
        assert np.allclose(ardupilot.apply([raw], ofs, matrix, scale, motor)[0], 0.0, atol=0.01)


def test_an_armed_vehicle_is_refused():
    with FakeArduPilotVehicle(link="udp", armed=True) as vehicle:
        with pytest.raises(DeviceError, match="is armed; disarm it first"):
            open_board(f"mavlink://{vehicle.address}")
        assert vehicle.param_sets == []


def test_the_fake_takes_a_param_set_while_armed_as_ardupilot_does():
    """GCS_Param.cpp handle_param_set has no armed check: the fake must not be a safety net magcal leans on."""
    from pymavlink import mavutil

    with FakeArduPilotVehicle(link="udp", armed=True) as vehicle:
        gcs = mavutil.mavlink_connection(f"udpin:{vehicle.address[4:]}", source_system=255)
        try:
            assert gcs.wait_heartbeat(timeout=5) is not None
            gcs.mav.param_set_send(1, 1, b"COMPASS_OFS_X", 12.0, 9)
            echo = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        finally:
            gcs.close()
        assert echo is not None and echo.param_value == 12.0 and vehicle.params["COMPASS_OFS_X"] == 12.0


def test_a_vehicle_armed_after_connecting_gets_nothing_written():
    """Armed between connect and write: the vehicle would take every PARAM_SET, so the driver looks at a fresh
    HEARTBEAT before the first one and refuses."""
    with FakeArduPilotVehicle(link="udp") as vehicle:
        start = dict(vehicle.params)
        with open_board(f"mavlink://{vehicle.address}") as board:
            vehicle.set_armed(True)
            with pytest.raises(DeviceError, match="is armed"):
                board.set_calibration(CalibrationRecord(hard_iron_uT=(1, 2, 3), soft_iron=SOFT))
        assert vehicle.params == start and vehicle.param_sets == []


def test_write_back_reads_back_and_persists(vehicle):
    with open_board(f"mavlink://{vehicle.address}") as board:
        board.set_calibration(CalibrationRecord(hard_iron_uT=(-12.5, 3.25, 40.0), soft_iron=SOFT))
        held = board.get_calibration("active")
    assert np.allclose(held.hard_iron_uT, (-12.5, 3.25, 40.0), rtol=1e-6)
    assert np.allclose(held.soft_iron, SOFT, rtol=1e-6)
    vehicle.reboot()
    assert vehicle.params["COMPASS_OFS_X"] == pytest.approx(125.0)  # ArduPilot adds offsets: OFS = -hard
    assert vehicle.params["COMPASS_ODI_Z"] == pytest.approx(-0.02)
    assert vehicle.params["COMPASS_SCALE"] == 0.0  # untouched


def test_a_mismatched_echo_puts_the_previous_values_back():
    """A vehicle that stores COMPASS_DIA_Y wrongly: the values written before it are put back, and since putting
    DIA_Y back fails the same way, the error says so rather than claiming the vehicle is as it was."""
    with FakeArduPilotVehicle(link="udp", corrupt_param="COMPASS_DIA_Y") as vehicle:
        start = dict(vehicle.params)
        with open_board(f"mavlink://{vehicle.address}") as board:
            with pytest.raises(DeviceError, match=r"Writing COMPASS_DIA_Y failed \(the vehicle echoed COMPASS_DIA_Y "
                                                  r"= 0.9898, not 0.98\); putting the previous values back failed "
                                                  r"for COMPASS_DIA_Y, so check them with `magcal read`"):
                board.set_calibration(CalibrationRecord(hard_iron_uT=(1, 2, 3), soft_iron=SOFT))
        for name in ("COMPASS_OFS_X", "COMPASS_OFS_Y", "COMPASS_OFS_Z", "COMPASS_DIA_X"):
            assert vehicle.params[name] == start[name]
        assert vehicle.params["COMPASS_DIA_Y"] == pytest.approx(start["COMPASS_DIA_Y"] * 1.01)


def test_no_answer_after_retries_puts_the_previous_values_back():
    with FakeArduPilotVehicle(link="udp", lose_param_sets={2, 3, 4}) as vehicle:  # OFS_X set, OFS_Y's 3 tries lost
        start = dict(vehicle.params)
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.reply_timeout = 0.2
            with pytest.raises(DeviceError, match=r"Writing COMPASS_OFS_Y failed \(no PARAM_VALUE came back for "
                                                  r"COMPASS_OFS_Y after 3 tries\); the previous values were put back"):
                board.set_calibration(CalibrationRecord(hard_iron_uT=(1, 2, 3), soft_iron=SOFT))
        assert vehicle.params == start
        assert [name for name, _ in vehicle.param_sets] == ["COMPASS_OFS_X"] + ["COMPASS_OFS_Y"] * 3 + [
            "COMPASS_OFS_X", "COMPASS_OFS_Y"]  # then the values it replaced were put back


@pytest.mark.parametrize("record, problem", [
    (CalibrationRecord(hard_iron_uT=(200.0, 0, 0)), r"2000 mG long, beyond COMPASS_OFFS_MAX \(1800\)"),
    # each axis within COMPASS_OFFS_MAX, the vector's length (AP_Arming compass_checks) beyond it
    (CalibrationRecord(hard_iron_uT=(-110.0, -110.0, -110.0)),
     r"COMPASS_OFS_X/COMPASS_OFS_Y/COMPASS_OFS_Z would be \(1100, 1100, 1100\) mG, 1905 mG long, beyond "
     r"COMPASS_OFFS_MAX \(1800\), so the vehicle would refuse to arm"),
    (CalibrationRecord(soft_iron=(6.0, 0, 0, 0, 1, 0, 0, 0, 1)), r"COMPASS_DIA_X would be 6.000, outside"),
    (CalibrationRecord(soft_iron=(1, 1.2, 0, 1.2, 1, 0, 0, 0, 1)), r"COMPASS_ODI_X would be 1.200, beyond"),
    (CalibrationRecord(soft_iron=(1, 0.1, 0, 0, 1, 0, 0, 0, 1)), r"soft-iron matrix is not symmetric"),
    (CalibrationRecord(deviation_deg=(1.0, 0, 0, 0, 0)), r"no parameter for a heading deviation curve"),
])
def test_calibrations_beyond_ardupilots_limits_are_refused(record, problem):
    with FakeArduPilotVehicle(link="udp") as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            with pytest.raises(BoardRejected, match=problem):
                board.set_calibration(record)
        assert vehicle.param_sets == []


def test_no_heartbeat_is_one_sentence():
    with pytest.raises(DeviceError, match=r"No autopilot HEARTBEAT on mavlink://udp:127.0.0.1:\d+ within 0.5 s"):
        open_board("mavlink://udp:127.0.0.1:14999?timeout=0.5")


def test_every_compass_in_one_turn_is_refused_in_one_sentence(run_cli, tmp_path):
    with FakeArduPilotVehicle(link="udp") as vehicle:
        result = run_cli("calibrate", f"mavlink://{vehicle.address}?compass=all", "--yes", "--out", tmp_path)
        assert result.exit_code == 2
        assert "compass=all (every compass in one turn) is not supported yet" in result.stderr
        assert vehicle.param_sets == []


@pytest.mark.parametrize("mounted, orient, says", [
    (8, 0, "set COMPASS_ORIENT to 8"),      # an external compass upside down, COMPASS_ORIENT still 0
    (2, 0, "set COMPASS_ORIENT to 2"),      # turned 90° in yaw
    (2, 2, "turns as COMPASS_ORIENT = 2 says"),
])
def test_the_compass_mounting_is_checked_against_the_gyro(mounted, orient, says):
    """COMPASS_AUTO_ROT's check (CompassCalibrator::calculate_orientation): the field's rotation over the turn
    against the gyro's names the COMPASS_ORIENT that fixes a wrong one."""
    params = default_params()
    params.update({"COMPASS_EXTERNAL": 1.0, "COMPASS_ORIENT": float(orient)})
    with FakeArduPilotVehicle(link="udp", speed=12, params=params, compass_mount={1: mounted},
                              script="still:2,turn:360:15,still:1") as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.start_stream()
            _stream(board, 2.6)
            board.stop_stream()
            assert says in board.orientation_check()
