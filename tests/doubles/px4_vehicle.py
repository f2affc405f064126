"""A fake PX4 vehicle on a real link (pty, UDP or TCP on 127.0.0.1), built on pymavlink's MAVLink codec and the
simulated board of devices.simulated, turning once in a distorted room. It behaves as PX4-Autopilot does for what
magcal uses, each fact from PX4's source:

- HEARTBEAT once a second with autopilot MAV_AUTOPILOT_PX4 and MAV_MODE_FLAG_SAFETY_ARMED when armed
  (src/modules/mavlink/streams/HEARTBEAT.hpp);
- AUTOPILOT_VERSION on MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or MAV_CMD_REQUEST_MESSAGE, its capabilities
  including MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE (streams/AUTOPILOT_VERSION.hpp);
- parameters (src/modules/mavlink/mavlink_parameters.cpp): INT32 ones (CAL_MAGn_ID, _ROT, _PRIO,
  CAL_MAG_COMP_TYP, SENS_BOARD_ROT, ...) have their bytes copied into PARAM_VALUE's float; PARAM_SET takes the
  value (bytewise for INT32), saves it and echoes PARAM_VALUE, armed or not;
- SCALED_IMUn (streams/SCALED_IMU*.hpp) only once asked (MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops, 0 the default
  rate, none in this fake's mode): vehicle_imu instance n-1 (milli-g and mrad/s, zero when there is no such IMU)
  and sensor_mag instance n-1 as `x * 1000.0f` gauss into int16 (truncated), the driver's reading in the
  sensor frame with no calibration applied (PX4Magnetometer::update), repeated until the next reading;
- the compass mounted as CAL_MAGn_ROT says (external) or as the board is (SENS_BOARD_ROT, internal: ROT -1),
  so its sensor-frame field is Rᵀ times the body-frame one (v_body = R · v_sensor, src/lib/conversion/rotation.h);
- BATTERY_STATUS: battery 0's current in cA (streams/BATTERY_STATUS.hpp).
"""

from __future__ import annotations

import struct
import time

import numpy as np

from devices.mavlink import px4_compass as px4
from devices.mavlink.rotations import euler_matrix, px4_rotation
from devices.simulated.board import SimulatedSource, VirtualHand, parse_script
from devices.simulated.simulate import BoardSimulator
from tests.doubles.ardupilot_vehicle import VehicleLink

GRAVITY = 9.80665
MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR = 12, 2
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9
MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED = 0, 4, 3
SCALED_IMU_IDS = {26: 1, 116: 2, 129: 3}
BATTERY_STATUS = 147
CAPABILITIES = 0x4 | 0x8 | 0x2 | 16 | 32 | 0x2000   # MISSION_INT, COMMAND_INT, PARAM_FLOAT, BYTEWISE, FTP, MAVLINK2
INT_PARAMS = ("ID", "ROT", "PRIO")


def default_params(slots=2, external_rot=None) -> dict:
    """A PX4 vehicle's parameters (name -> (MAV_PARAM_TYPE, value)): slot 0 calibrated, slot 1 present."""
    params = {}
    cals = [((0.05, -0.03, 0.12), (1.03, 0.98, 1.01), (0.01, -0.02, 0.005)), ((0, 0, 0), (1, 1, 1), (0, 0, 0))]
    for slot in range(4):
        off, scale, odiag = cals[min(slot, 1)]
        present = slot < slots
        rot = -1 if external_rot is None or slot else external_rot
        params[px4.param_name(slot, "ID")] = (MAV_PARAM_TYPE_INT32, [396825, 396809, 0, 0][slot] if present else 0)
        params[px4.param_name(slot, "ROT")] = (MAV_PARAM_TYPE_INT32, rot)
        params[px4.param_name(slot, "PRIO")] = (MAV_PARAM_TYPE_INT32, [75, 50, -1, -1][slot])
        for name, values in (("OFF", off), ("SCALE", scale), ("ODIAG", odiag), ("COMP", (0, 0, 0))):
            for axis, value in zip("XYZ", values):
                params[px4.param_name(slot, name, axis)] = (MAV_PARAM_TYPE_REAL32, float(np.float32(value)))
    params.update({"CAL_MAG_COMP_TYP": (MAV_PARAM_TYPE_INT32, 0), "SENS_BOARD_ROT": (MAV_PARAM_TYPE_INT32, 0),
                   "SYS_AUTOSTART": (MAV_PARAM_TYPE_INT32, 4001), "MAV_SYS_ID": (MAV_PARAM_TYPE_INT32, 1),
                   "COM_ARM_MAG_STR": (MAV_PARAM_TYPE_INT32, 1), "EKF2_MAG_TYPE": (MAV_PARAM_TYPE_INT32, 0),
                   "SENS_BOARD_X_OFF": (MAV_PARAM_TYPE_REAL32, 0.0)})
    return params


def _wire(kind, value) -> float:
    """PARAM_VALUE's float for a value: INT32's bytes copied (bytewise), REAL32 as it is."""
    if kind == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def _unwire(kind, value) -> float:
    if kind == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", value))[0]
    return float(np.float32(value))


class FakePx4Vehicle(VehicleLink):
    """See the module text. `imus`, `mags`: how many it has; `mag_rate_hz`: its magnetometer driver's rate;
    `compass_offsets_uT`: a hard iron of a compass's own added to its (body-frame) raw field; `current_A`."""

    def __init__(self, link: str = "pty", *, params: dict | None = None, armed: bool = False, place: str = "B",
                 seed: int = 0, imu_rate_hz: float = 100.0, mag_rate_hz: float = 50.0, speed: float = 1.0,
                 script: str = "still:5,turn:360:15", imus: int = 2, mags: int = 2, current_A: float = 0.0,
                 compass_offsets_uT: dict | None = None, system: int = 1, message_interval: bool = True):
        from pymavlink.dialects.v20 import common as mavlink

        self.storage = dict(default_params() if params is None else params)
        self.params = dict(self.storage)
        self.armed, self.speed, self.imus, self.mags = armed, float(speed), int(imus), int(mags)
        self.current_A = float(current_A)
        self.message_interval = message_interval
        self.compass_offsets_uT = {int(k): np.asarray(v, float) for k, v in (compass_offsets_uT or {}).items()}
        self.param_sets, self.commands, self.sent = [], [], []
        self.mag_readings = {n: [] for n in range(1, self.mags + 1)}   # (t, raw body µT) of each sensor_mag
        self.simulator = BoardSimulator(place, seed=seed, rate_hz=imu_rate_hz, mag_rate_hz=mag_rate_hz)
        self._board_t = 0.0
        self.hand = VirtualHand(self.simulator.script, lambda: self._board_t, parse_script(script))
        self.source = SimulatedSource(self.simulator, self.hand)
        self._intervals: dict[int, float] = {}
        self._next_send: dict[int, float] = {}
        self._mag = {n: np.zeros(3) for n in self.mag_readings}   # the last sensor_mag (gauss, sensor frame)
        self._clock_started = None
        self._start(link, mavlink, system, "fake-px4")

    # --- loop -----------------------------------------------------------------------------------------------

    def _heartbeat(self):
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, mode, 0, 3)

    def _handle(self, msg):
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for index in range(len(self._names)):
                self._send_param(index)
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                self._send_param(msg.param_index)
            elif msg.param_id in self.params:
                self._send_param(self._names.index(msg.param_id))
        elif kind == "PARAM_SET":
            self.param_sets.append((msg.param_id, msg.param_value, msg.param_type))
            if msg.param_id in self.params:
                ptype = self.params[msg.param_id][0]
                value = _unwire(ptype, msg.param_value)
                self.params[msg.param_id] = self.storage[msg.param_id] = (ptype, value)
                self._send_param(self._names.index(msg.param_id))
        elif kind == "COMMAND_LONG":
            self._command(msg)

    def _send_param(self, index):
        if 0 <= index < len(self._names):
            name = self._names[index]
            ptype, value = self.params[name]
            self.mav.param_value_send(name.encode(), _wire(ptype, value), ptype, len(self._names), index)

    def _command(self, msg):
        self.commands.append((msg.command, msg.param1, msg.param2))
        result = MAV_RESULT_UNSUPPORTED
        if msg.command in (520, 512) and (msg.command == 520 or int(msg.param1) == 148):
            self.mav.autopilot_version_send(CAPABILITIES, 0x010F00FF, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
            result = MAV_RESULT_ACCEPTED
        elif msg.command == 511 and self.message_interval:
            msg_id = int(msg.param1)
            result = MAV_RESULT_FAILED
            if msg_id in SCALED_IMU_IDS or msg_id == BATTERY_STATUS:
                if msg.param2 > 0:
                    self._intervals[msg_id] = msg.param2 * 1e-6
                else:  # -1 stops it, 0 its default rate: none in this mode
                    self._intervals.pop(msg_id, None)
                if self._clock_started is None:
                    self._clock_started = time.monotonic()
                result = MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(msg.command, result)

    @property
    def intervals(self) -> dict:
        return dict(self._intervals)

    # --- sensors --------------------------------------------------------------------------------------------

    def value(self, name):
        return self.params[name][1]

    def rotation(self, slot) -> np.ndarray:
        """CAL_MAGn_ROT's matrix; SENS_BOARD_ROT's when -1 (internal); 100: CAL_MAGn_ROLL/PITCH/YAW in degrees."""
        rot = int(self.value(px4.param_name(slot, "ROT")))
        if rot == 100:
            return euler_matrix(*(self.value(px4.param_name(slot, n)) for n in ("ROLL", "PITCH", "YAW")))
        return px4_rotation(int(self.value("SENS_BOARD_ROT")) if rot < 0 else rot)

    def _stream(self, now):
        if self._clock_started is None:
            return
        target = (now - self._clock_started) * self.speed
        t, accel, gyro, mag = self.source.read_until(target)
        self._board_t = target
        for i in range(len(t)):
            if np.all(np.isfinite(mag[i])):
                for n in self._mag:  # each sensor_mag instance publishes a new reading
                    body = mag[i] + self.compass_offsets_uT.get(n, 0.0)
                    self.mag_readings[n].append((float(t[i]), body))
                    self._mag[n] = self.rotation(n - 1).T @ body * px4.GAUSS_PER_UT
            for msg_id, interval in list(self._intervals.items()):
                due = self._next_send.setdefault(msg_id, t[i])
                if t[i] + 1e-9 >= due:
                    self._next_send[msg_id] = max(due + interval, t[i])
                    self._send(msg_id, float(t[i]), accel[i], gyro[i])

    def _send(self, msg_id, t, accel, gyro):
        if msg_id == BATTERY_STATUS:
            current = int(self.current_A * 100) if self.current_A else -1
            self.mav.battery_status_send(0, 0, 0, 3000, [4200] * 3 + [65535] * 7, current, 0, 0, 90)
            return
        n = SCALED_IMU_IDS[msg_id]
        have_imu = n <= self.imus
        acc = [int(v / GRAVITY * 1000.0) if have_imu else 0 for v in accel]
        rate = [int(v * 1000.0) if have_imu else 0 for v in gyro]
        field = [int(v * 1000.0) for v in self._mag[n]] if n <= self.mags else [0, 0, 0]
        self.sent.append((msg_id, t, tuple(accel) if have_imu else None, tuple(gyro) if have_imu else None,
                          tuple(field)))
        send = {26: self.mav.scaled_imu_send, 116: self.mav.scaled_imu2_send, 129: self.mav.scaled_imu3_send}[msg_id]
        send(int(t * 1e3), *acc, *rate, *field)

    # --- control --------------------------------------------------------------------------------------------

    def calibration(self, slot=0):
        """(hard µT, soft) of the CAL_MAGn_* values it holds, in magcal's body-frame form."""
        with self._lock:
            values = {name: v for name, (_, v) in self.params.items()}
            return px4.as_hard_soft(values, slot, self.rotation(slot))

    def plain_params(self) -> dict:
        return {name: v for name, (_, v) in self.params.items()}

    def set_armed(self, armed: bool):
        with self._lock:
            self.armed = armed

    def reboot(self):
        with self._lock:
            self.params = dict(self.storage)
            self._intervals.clear()
