"""A fake ArduPilot vehicle on a real link (a pseudo-terminal, UDP or TCP on 127.0.0.1), built on pymavlink's MAVLink
codec, holding a simulated board (devices.simulated) that turns once in a distorted room.

It behaves as ArduPilot does for what magcal uses (ArduPilot's GCS_MAVLink: GCS_Param.cpp, GCS_Common.cpp;
AP_Compass_Backend::correct_field):
- a HEARTBEAT every second: MAV_AUTOPILOT_ARDUPILOTMEGA, the vehicle type, MAV_MODE_FLAG_SAFETY_ARMED when armed;
- parameters: PARAM_REQUEST_LIST sends every one, PARAM_REQUEST_READ one by name or index, PARAM_SET stores the
  value (kept across `reboot()`) and echoes PARAM_VALUE; while armed it leaves the value alone (and echoes it);
- streams only when asked: MAV_CMD_SET_MESSAGE_INTERVAL for RAW_IMU / SCALED_IMU2 / SCALED_IMU3 (acknowledged by
  COMMAND_ACK; interval -1 stops it), or REQUEST_DATA_STREAM for MAV_DATA_STREAM_RAW_SENSORS;
- the field it reports has its COMPASS_* calibration applied (tests.doubles.ardupilot_log.vehicle_field), in
  milligauss; acceleration in milli-g and rates in mrad/s, body frame FRD.

    with FakeArduPilotVehicle(link="pty") as vehicle:
        board = open_board(f"mavlink://{vehicle.address}")

`speed` runs the vehicle's clock (and the simulated turn) faster than the wall clock, so a 30 s turn streams in
a few seconds; timestamps are the vehicle's.
"""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np

from devices.mavlink import compass as ardupilot
from devices.simulated.board import SimulatedSource, VirtualHand, parse_script
from devices.simulated.simulate import BoardSimulator
from tests.doubles.ardupilot_log import vehicle_field
from tests.doubles.pseudo_terminal import close_fds, open_raw_pty

GRAVITY = 9.80665
MAV_TYPE_QUADROTOR = 2
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
MAV_STATE_STANDBY = 3
MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED = 0, 3
MAV_PARAM_TYPE_REAL32 = 9
STREAM_IDS = {27: 1, 116: 2, 129: 3}  # RAW_IMU, SCALED_IMU2, SCALED_IMU3 -> the compass (and IMU) they carry


def default_params(offsets_mG=(85.0, -60.0, 35.0), diagonals=(1.04, 0.97, 1.01), offdiagonals=(0.01, -0.015, 0.0),
                   scale=0.0) -> dict:
    """A vehicle's parameters: compass 1 calibrated (non-zero OFS and DIA), compass 2 present, and a few others."""
    params = {name: float(v) for name, v in zip(ardupilot.calibration_params(1),
                                                [*offsets_mG, *diagonals, *offdiagonals, scale])}
    params.update({name: float(v) for name, v in zip(ardupilot.calibration_params(2),
                                                     [0, 0, 0, 1, 1, 1, 0, 0, 0, 0])})
    params.update({"COMPASS_DEV_ID": 97539.0, "COMPASS_DEV_ID2": 131874.0, "COMPASS_USE": 1.0, "COMPASS_USE2": 1.0,
                   "COMPASS_ORIENT": 0.0, "COMPASS_EXTERNAL": 0.0, "COMPASS_OFFS_MAX": 1800.0, "COMPASS_MOTCT": 0.0,
                   "COMPASS_MOT_X": 0.0, "COMPASS_MOT_Y": 0.0, "COMPASS_MOT_Z": 0.0, "COMPASS_LEARN": 0.0,
                   "COMPASS_ENABLE": 1.0, "SYSID_THISMAV": 1.0, "FRAME_CLASS": 1.0, "INS_ACCEL_FILTER": 20.0,
                   "AHRS_ORIENTATION": 0.0, "LOG_BITMASK": 176126.0})
    return params


class FakeArduPilotVehicle:
    """See the module text. `link`: "pty", "udp" or "tcp"; `address` is what follows mavlink:// to reach it."""

    def __init__(self, link: str = "pty", *, params: dict | None = None, armed: bool = False, place: str = "B",
                 seed: int = 0, rate_hz: float = 50.0, speed: float = 1.0, script: str = "still:5,turn:360:15",
                 message_interval: bool = True, lose_param_sets=(), corrupt_param: str | None = None,
                 system: int = 1, autopilot: int = 3):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink  # optional extra: only these tests need it

        self.mavlink = mavlink
        # What survives a reboot; ArduPilot's parameters are binary32.
        self.storage = {k: float(np.float32(v)) for k, v in (default_params() if params is None else params).items()}
        self.params = dict(self.storage)
        self.armed = armed
        self.autopilot = autopilot                 # MAV_AUTOPILOT_ARDUPILOTMEGA; 12 plays a PX4 vehicle
        self.speed = float(speed)
        self.message_interval = message_interval
        self.lose_param_sets = set(lose_param_sets)  # ordinals (from 1) of PARAM_SETs lost on the way (a lossy link)
        self.corrupt_param = corrupt_param         # store this parameter wrongly (a vehicle that alters a value)
        self.param_sets = []                       # (name, value) of every PARAM_SET received
        self.intervals = {}                        # message id -> seconds of vehicle time, while streaming
        self.commands = []
        self.sent = []                             # (msg id, t, accel, gyro, raw field µT) of every IMU message
        self.simulator = BoardSimulator(place, seed=seed, rate_hz=rate_hz, mag_rate_hz=rate_hz)
        self._board_t = 0.0
        self.hand = VirtualHand(self.simulator.script, lambda: self._board_t, parse_script(script))
        self.source = SimulatedSource(self.simulator, self.hand)
        self._next_send = {}
        self._clock_started = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._out = bytearray()
        self._names = list(self.params)
        self._setup_link(link)
        self.mav = mavlink.MAVLink(self, srcSystem=system, srcComponent=1)
        self._thread = threading.Thread(target=self._run, name="fake-ardupilot", daemon=True)
        self._thread.start()

    # --- link ---------------------------------------------------------------------------------------------

    def _setup_link(self, link):
        self.link = link
        if link == "pty":
            self._master, self._slave = open_raw_pty()
            os.set_blocking(self._master, False)
            self.address = os.ttyname(self._slave)
        elif link == "udp":
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            probe.bind(("127.0.0.1", 0))
            self._gcs = ("127.0.0.1", probe.getsockname()[1])
            probe.close()  # the ground station binds this port (udpin); the vehicle sends to it
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1", 0))
            self._sock.setblocking(False)
            self.address = f"udp:{self._gcs[0]}:{self._gcs[1]}"
        elif link == "tcp":  # as SITL listens on 5760: the ground station connects
            self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._server.bind(("127.0.0.1", 0))
            self._server.listen(1)
            self._server.setblocking(False)
            self._client = None
            self.address = f"tcp:127.0.0.1:{self._server.getsockname()[1]}"
        else:
            raise ValueError(f"link must be pty, udp or tcp, not {link!r}")

    def write(self, data: bytes):  # pymavlink's MAVLink object writes its packed messages here
        if self.link in ("pty", "tcp"):
            self._out += data
        else:
            try:
                self._sock.sendto(data, self._gcs)
            except OSError:
                pass  # nobody listens yet: UDP drops it, as on a real link

    def _flush(self):
        if self.link == "tcp" and self._client is None:
            self._out.clear()  # nobody connected: what a vehicle sends to no one is lost
        while self._out:
            try:
                chunk = bytes(self._out[:4096])
                n = os.write(self._master, chunk) if self.link == "pty" else self._client.send(chunk)
            except BlockingIOError:
                return
            except OSError:
                self._out.clear()
                return
            del self._out[:n]

    def _read(self) -> bytes:
        try:
            if self.link == "pty":
                return os.read(self._master, 4096)
            if self.link == "tcp":
                if self._client is None:
                    self._client, _ = self._server.accept()
                    self._client.setblocking(False)
                return self._client.recv(4096)
            data, _ = self._sock.recvfrom(4096)
            return data
        except (BlockingIOError, OSError):
            return b""

    # --- the vehicle's loop -------------------------------------------------------------------------------

    def _run(self):
        next_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                for _ in range(20):
                    data = self._read()
                    if not data:
                        break
                    for msg in self.mav.parse_buffer(data) or []:
                        self._handle(msg)
                if now >= next_heartbeat:
                    self._heartbeat()
                    next_heartbeat = now + 1.0
                self._stream(now)
                if self.link != "udp":
                    self._flush()
            time.sleep(0.002)

    def _heartbeat(self):
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.mav.heartbeat_send(MAV_TYPE_QUADROTOR, self.autopilot, mode, 0, MAV_STATE_STANDBY)

    def _handle(self, msg):
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for index in range(len(self._names)):
                self._send_param(index)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id
            if msg.param_index >= 0:
                self._send_param(msg.param_index)
            elif name in self.params:
                self._send_param(self._names.index(name))
        elif kind == "PARAM_SET":
            self._param_set(msg.param_id, msg.param_value)
        elif kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "REQUEST_DATA_STREAM":
            if msg.req_stream_id in (0, 1):  # MAV_DATA_STREAM_ALL, MAV_DATA_STREAM_RAW_SENSORS
                for msg_id in STREAM_IDS:
                    if msg.start_stop and msg.req_message_rate > 0:
                        self._start(msg_id, 1.0 / msg.req_message_rate)
                    else:
                        self.intervals.pop(msg_id, None)

    def _send_param(self, index):
        if 0 <= index < len(self._names):
            name = self._names[index]
            self.mav.param_value_send(name.encode(), self.params[name], MAV_PARAM_TYPE_REAL32, len(self._names),
                                      index)

    def _param_set(self, name, value):
        self.param_sets.append((name, value))
        if name not in self.params:
            return  # ArduPilot ignores unknown parameters (no PARAM_VALUE comes back)
        if len(self.param_sets) in self.lose_param_sets:
            return
        if not self.armed:
            stored = float(np.float32(value * 1.01 if name == self.corrupt_param else value))
            self.params[name] = self.storage[name] = stored
        self._send_param(self._names.index(name))

    def _command(self, msg):
        self.commands.append((msg.command, msg.param1, msg.param2))
        result = MAV_RESULT_UNSUPPORTED
        if msg.command == 511 and self.message_interval and int(msg.param1) in STREAM_IDS:
            if msg.param2 < 0:
                self.intervals.pop(int(msg.param1), None)
            else:
                self._start(int(msg.param1), msg.param2 * 1e-6 if msg.param2 > 0 else 0.02)
            result = MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(msg.command, result)

    def _start(self, msg_id, interval_s):
        if self._clock_started is None:  # the simulated hand's script starts when data is first asked for
            self._clock_started = time.monotonic()
        self.intervals[msg_id] = interval_s
        self._next_send.setdefault(msg_id, self._board_t)

    # --- sensors --------------------------------------------------------------------------------------------

    def _stream(self, now):
        if self._clock_started is None:
            return
        target = (now - self._clock_started) * self.speed
        t, accel, gyro, mag = self.source.read_until(target)
        self._board_t = target
        if not len(t) or not self.intervals:
            self._last = (t, accel, gyro, mag) if len(t) else getattr(self, "_last", None)
            return
        for msg_id, interval in list(self.intervals.items()):
            compass = STREAM_IDS[msg_id]
            for i in range(len(t)):
                if t[i] + 1e-9 < self._next_send.get(msg_id, 0.0):
                    continue
                self._next_send[msg_id] = t[i] + interval
                self._send_imu(msg_id, compass, t[i], accel[i], gyro[i], mag[i])

    def _send_imu(self, msg_id, compass, t, accel, gyro, mag_uT):
        self.sent.append((msg_id, float(t), tuple(accel), tuple(gyro), tuple(mag_uT)))
        acc = [int(round(v / GRAVITY * 1000.0)) for v in accel]
        rate = [int(round(v * 1000.0)) for v in gyro]
        field = vehicle_field(np.asarray(mag_uT)[None, :] * 10.0, self.params, compass=compass)[0]
        mag = [int(np.clip(round(v), -32768, 32767)) for v in field]
        if msg_id == 27:
            self.mav.raw_imu_send(int(t * 1e6), *acc, *rate, *mag)
        elif msg_id == 116:
            self.mav.scaled_imu2_send(int(t * 1e3), *acc, *rate, *mag)
        else:
            self.mav.scaled_imu3_send(int(t * 1e3), *acc, *rate, *mag)

    # --- control --------------------------------------------------------------------------------------------

    def reboot(self):
        """Power-cycle: parameters come back from storage, streams stop."""
        with self._lock:
            self.params = dict(self.storage)
            self.intervals.clear()

    def set_armed(self, armed: bool):
        with self._lock:
            self.armed = armed

    def calibration(self, compass: int = 1):
        """(hard µT, soft) of the COMPASS_* values it holds, in magcal's form."""
        with self._lock:
            return ardupilot.as_hard_soft(self.params, compass)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        if self.link == "pty":
            close_fds(self._master, self._slave)
        elif self.link == "tcp":
            for sock in (self._client, self._server):
                if sock is not None:
                    sock.close()
        else:
            self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
