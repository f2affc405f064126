"""mavlink:// boards against the fake ArduPilot vehicle (tests/doubles/ardupilot_vehicle.py), over a real
pseudo-terminal, over UDP and over TCP on 127.0.0.1. ArduPilot facts are named where they are used in the driver
(devices/mavlink/board.py) and in devices/mavlink/compass.py."""

import time

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from devices.errors import BoardRejected, DeviceError  # noqa: E402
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
        samples = _stream(board, 1.0)
        board.stop_stream()
        assert len(samples) > 100
    finally:
        board.close()
    assert not vehicle.intervals  # stopped with an interval of -1
    _check_units_and_raw_field(vehicle, samples)


def _check_units_and_raw_field(vehicle, samples):
    """Samples come back in SI units and FRD with the vehicle's COMPASS_* calibration undone: the raw field to
    within the milligauss rounding of RAW_IMU, acceleration within half a milli-g, rates within 0.5 mrad/s."""
    times = np.array([t for _, t, *_ in vehicle.sent])
    for s in samples:
        i = int(np.argmin(np.abs(times - times[0] - s.t)))
        assert abs(times[i] - times[0] - s.t) < 1e-5  # the vehicle's clock (µs), from the first sample
        accel, gyro, raw = vehicle.sent[i][2:]
        assert np.allclose(s.accel, accel, atol=0.5e-3 * 9.81 + 1e-9)
        assert np.allclose(s.gyro, gyro, atol=0.5e-3 + 1e-9)
        assert np.allclose(s.mag, raw, atol=0.06)
    assert samples[0].accel[2] == pytest.approx(-9.8, abs=0.3)  # level: z down


def test_falls_back_to_request_data_stream():
    with FakeArduPilotVehicle(link="udp", speed=4, message_interval=False) as vehicle:
        with open_board(f"mavlink://{vehicle.address}") as board:
            board.start_stream()
            assert board.stream_method == "REQUEST_DATA_STREAM"
            assert len(_stream(board, 0.6)) > 30
            board.stop_stream()
        end = time.monotonic() + 1.0  # REQUEST_DATA_STREAM has no answer: give the vehicle a moment
        while vehicle.intervals and time.monotonic() < end:
            time.sleep(0.01)
        assert not vehicle.intervals


def test_compass_two_reads_scaled_imu2():
    params = default_params()
    params.update({"COMPASS_OFS2_X": 40.0, "COMPASS_DIA2_Y": 1.05})
    with FakeArduPilotVehicle(link="udp", speed=4, params=params) as vehicle:
        with open_board(f"mavlink://{vehicle.address}?compass=2") as board:
            assert board.info.uid == "sys1-compass2-dev20322"
            board.start_stream()
            samples = _stream(board, 0.8)
        assert {msg_id for msg_id, *_ in vehicle.sent} == {116}
        _check_units_and_raw_field(vehicle, samples)


def test_an_armed_vehicle_is_refused():
    with FakeArduPilotVehicle(link="udp", armed=True) as vehicle:
        with pytest.raises(DeviceError, match="is armed; disarm it first"):
            open_board(f"mavlink://{vehicle.address}")
        assert vehicle.param_sets == []


def test_a_vehicle_armed_after_connecting_keeps_its_parameters():
    """Armed between connect and write: the vehicle leaves PARAM_SETs alone (echoing the old value), or the driver
    sees the armed HEARTBEAT first; either way the write fails and nothing changes."""
    with FakeArduPilotVehicle(link="udp") as vehicle:
        start = dict(vehicle.params)
        with open_board(f"mavlink://{vehicle.address}") as board:
            vehicle.set_armed(True)
            with pytest.raises(DeviceError):
                board.set_calibration(CalibrationRecord(hard_iron_uT=(1, 2, 3), soft_iron=SOFT))
        assert vehicle.params == start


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
    (CalibrationRecord(hard_iron_uT=(200.0, 0, 0)), r"COMPASS_OFS_X would be -2000 mG, beyond COMPASS_OFFS_MAX"),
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


def test_px4_is_refused_in_one_sentence():
    with FakeArduPilotVehicle(link="udp", autopilot=12) as vehicle:
        with pytest.raises(DeviceError, match=r"runs PX4, whose magnetometer calibration \(CAL_MAG\*\) magcal does "
                                              r"not write yet"):
            open_board(f"mavlink://{vehicle.address}")


def test_no_heartbeat_is_one_sentence():
    with pytest.raises(DeviceError, match=r"No autopilot HEARTBEAT on mavlink://udp:127.0.0.1:\d+ within 0.5 s"):
        open_board("mavlink://udp:127.0.0.1:14999?timeout=0.5")
