"""A fake ArduPilot vehicle on a real link (a pseudo-terminal, UDP or TCP on 127.0.0.1), built on pymavlink's MAVLink
codec, holding a simulated board (devices.simulated) that turns once in a distorted room.

It behaves as ArduPilot does for what magcal uses, each fact from ArduPilot's source:
- a HEARTBEAT every second: MAV_AUTOPILOT_ARDUPILOTMEGA, the vehicle type, MAV_MODE_FLAG_SAFETY_ARMED when armed
  (GCS_MAVLINK::send_heartbeat);
- parameters (GCS_Param.cpp): PARAM_REQUEST_LIST sends every one, PARAM_REQUEST_READ one by name or index,
  PARAM_SET stores the value (kept across `reboot()`) and echoes PARAM_VALUE, armed or not (ArduPilot has no
  armed check on PARAM_SET: magcal's own refusal is the only guard); INT32 values are sent cast to float
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST);
- the compass cadence (AP_Compass_Backend::accumulate_sample / drain_accumulated_samples; Copter::update_batt_compass
  in the 10 Hz scheduler task): the backend corrects each sensor reading (correct_field) and accumulates it at the
  sensor rate; every 100 ms the frontend's field becomes the average of what accumulated since the last read. The
  battery is read just before (update_batt_compass), so the current of the motor compensation is the 10 Hz one;
- rotate_field: the sensor's reading is turned by COMPASS_ORIENTn when the compass is external (by the board's
  AHRS_ORIENTATION otherwise, as the IMU is; this fake's board is level, AHRS_ORIENTATION 0);
- correct_field: field = M · (scale · (raw + OFS)) + motor, motor = COMPASS_MOT × current with COMPASS_MOTCT = 2
  (AP_COMPASS_MOT_COMP_CURRENT), × throttle with 1 (0 here: disarmed); applied whether armed or not;
- RAW_IMU (GCS_MAVLINK::send_raw_imu) carries IMU 0 and compass.get_field(0), SCALED_IMU2/3 (send_scaled_imu)
  IMU n and compass n, each vector zero when the vehicle has no such sensor (a one-IMU vehicle sends SCALED_IMU2
  with zero acceleration and rates but a real compass); every message repeats the last 10 Hz compass value;
- streams only when asked: MAV_CMD_SET_MESSAGE_INTERVAL (GCS_MAVLINK::set_message_interval: interval -1 stops a
  message, 0 resets it to its stream's default rate; not saved), or REQUEST_DATA_STREAM, which sets the link's
  SRn_<stream> parameter, and saves it on ArduPlane (persist_streamrates() is true there, not on Copter);
- SYS_STATUS carries the battery current in cA, -1 when unknown (EXTENDED_STATUS stream, or its own interval).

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
from devices.mavlink.rotations import ardupilot_rotation
from devices.simulated.board import SimulatedSource, VirtualHand, parse_script
from devices.simulated.simulate import BoardSimulator
from tests.doubles.ardupilot_log import vehicle_field
from tests.doubles.pseudo_terminal import close_fds, open_raw_pty

GRAVITY = 9.80665
MAV_TYPE_QUADROTOR, MAV_TYPE_FIXED_WING = 2, 1
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
MAV_STATE_STANDBY = 3
MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED = 0, 4, 3
MAV_PARAM_TYPE_REAL32 = 9
RAW_IMU, SCALED_IMU2, SCALED_IMU3, SYS_STATUS, BATTERY_STATUS = 27, 116, 129, 1, 147
IMU_MESSAGES = {RAW_IMU: 1, SCALED_IMU2: 2, SCALED_IMU3: 3}   # message id -> the IMU and compass (1-based) it carries
# ArduPilot's streams (GCS_MAVLINK all_stream_entries): RAW_SENSORS holds the IMU messages, EXTENDED_STATUS SYS_STATUS
STREAM_OF = {RAW_IMU: "RAW_SENS", SCALED_IMU2: "RAW_SENS", SCALED_IMU3: "RAW_SENS", SYS_STATUS: "EXT_STAT",
             BATTERY_STATUS: "EXT_STAT"}
MAV_DATA_STREAM = {1: "RAW_SENS", 2: "EXT_STAT"}              # MAV_DATA_STREAM_RAW_SENSORS, _EXTENDED_STATUS
COMPASS_READ_HZ = 10.0                                          # the 10 Hz scheduler task that calls compass.read()


def default_params(offsets_mG=(85.0, -60.0, 35.0), diagonals=(1.04, 0.97, 1.01), offdiagonals=(0.01, -0.015, 0.0),
                   scale=0.0) -> dict:
    """A vehicle's parameters: compass 1 calibrated (non-zero OFS and DIA), compass 2 present, and a few others."""
    params = {name: float(v) for name, v in zip(ardupilot.calibration_params(1),
                                                [*offsets_mG, *diagonals, *offdiagonals, scale])}
    params.update({name: float(v) for name, v in zip(ardupilot.calibration_params(2),
                                                     [0, 0, 0, 1, 1, 1, 0, 0, 0, 0])})
    params.update({"COMPASS_DEV_ID": 97539.0, "COMPASS_DEV_ID2": 131874.0, "COMPASS_USE": 1.0, "COMPASS_USE2": 1.0,
                   "COMPASS_ORIENT": 0.0, "COMPASS_EXTERNAL": 0.0, "COMPASS_OFFS_MAX": 1800.0, "COMPASS_MOTCT": 0.0,
                   "COMPASS_MOT_X": 0.0, "COMPASS_MOT_Y": 0.0, "COMPASS_MOT_Z": 0.0, "COMPASS_MOT2_X": 0.0,
                   "COMPASS_MOT2_Y": 0.0, "COMPASS_MOT2_Z": 0.0, "COMPASS_LEARN": 0.0,
                   "COMPASS_PRIO1_ID": 97539.0, "COMPASS_PRIO2_ID": 131874.0,
                   "COMPASS_ENABLE": 1.0, "SYSID_THISMAV": 1.0, "FRAME_CLASS": 1.0, "INS_ACCEL_FILTER": 20.0,
                   "AHRS_ORIENTATION": 0.0, "LOG_BITMASK": 176126.0})
    for n in range(3):  # the stream rates of serial ports 0..2 (GCS_MAVLINK_Parameters: SRn_RAW_SENS, ...)
        params.update({f"SR{n}_RAW_SENS": 0.0, f"SR{n}_EXT_STAT": 0.0})
    return params


class VehicleLink:
    """The link of a fake vehicle: a pty, UDP (the vehicle sends to the ground station's port) or TCP (as SITL,
    the ground station connects). Subclasses parse what `_read` returns and write through `write`, and give
    `_handle` (one message from the ground station), `_heartbeat` (1 Hz) and `_stream` (the telemetry due now);
    `_run` is the vehicle's loop, in its own thread."""

    def _start(self, link, dialect, system: int, name: str) -> None:
        """Open the link and start the vehicle's loop: the last step of a vehicle's constructor."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._names = list(self.params)
        self._setup_link(link)
        self.mav = dialect.MAVLink(self, srcSystem=system, srcComponent=1)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):  # both autopilots: read what came in, a HEARTBEAT each second, the streams, send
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
                self._flush()
            time.sleep(0.002)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self._close_link()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _setup_link(self, link):
        self.link = link
        self._out = bytearray()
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
        elif link == "tcp":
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
        if self.link == "udp":
            return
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

    def _close_link(self):
        if self.link == "pty":
            close_fds(self._master, self._slave)
        elif self.link == "tcp":
            for sock in (self._client, self._server):
                if sock is not None:
                    sock.close()
        else:
            self._sock.close()


class FakeArduPilotVehicle(VehicleLink):
    """See the module text. `link`: "pty", "udp" or "tcp"; `address` is what follows mavlink:// to reach it.

    `imus`, `compasses`: how many the vehicle has; `sensor_rate_hz`: the rate its IMU and compass backends sample
    (the simulator's rows); `current_A`: the battery current (disarmed, the avionics' draw); `plane`: an ArduPlane,
    which saves the stream rates REQUEST_DATA_STREAM sets; `channel`: the serial port the link is (SR<channel>_*);
    `compass_offsets_uT`: a hard iron of its own added to a compass's raw field (compass number -> µT)."""

    def __init__(self, link: str = "pty", *, params: dict | None = None, armed: bool = False, place: str = "B",
                 seed: int = 0, sensor_rate_hz: float = 100.0, speed: float = 1.0,
                 script: str = "still:5,turn:360:15", message_interval: bool = True, lose_param_sets=(),
                 corrupt_param: str | None = None, system: int = 1, autopilot: int = 3, imus: int = 3,
                 compasses: int = 2, current_A: float = 0.0, plane: bool = False, channel: int = 1,
                 compass_offsets_uT: dict | None = None, compass_mount: dict | None = None):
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
        self.imus, self.compasses = int(imus), int(compasses)
        self.current_A, self.plane, self.channel = float(current_A), bool(plane), int(channel)
        self.compass_offsets_uT = {int(k): np.asarray(v, float) for k, v in (compass_offsets_uT or {}).items()}
        self.compass_mount = {int(k): int(v) for k, v in (compass_mount or {}).items()}
        self.param_sets = []                       # (name, value) of every PARAM_SET received
        self.commands = []
        self.data_stream_requests = []             # (stream id, rate, start_stop) of every REQUEST_DATA_STREAM
        self.sent = []                             # (msg id, t, accel, gyro, field mG as sent) of every IMU message
        self.compass_updates = {c: [] for c in range(1, self.compasses + 1)}  # (t read, window centre, raw µT mean)
        self.simulator = BoardSimulator(place, seed=seed, rate_hz=sensor_rate_hz, mag_rate_hz=sensor_rate_hz)
        self._board_t = 0.0
        self.hand = VirtualHand(self.simulator.script, lambda: self._board_t, parse_script(script))
        self.source = SimulatedSource(self.simulator, self.hand)
        self._explicit = {}                        # msg id -> interval s (0: stopped), set by SET_MESSAGE_INTERVAL
        self._next_send = {}
        self._clock_started = None
        self._accum = {c: [np.zeros(3), np.zeros(3), 0, 0.0] for c in self.compass_updates}  # corrected, raw, n, Σt
        self._field = {c: np.zeros(3) for c in self.compass_updates}   # the frontend's field (mG), 10 Hz
        self._next_read = 0.0
        self._battery_A = self._read_battery()
        self._start(link, mavlink, system, "fake-ardupilot")

    # --- the vehicle's loop -------------------------------------------------------------------------------

    def _heartbeat(self):
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        kind = MAV_TYPE_FIXED_WING if self.plane else MAV_TYPE_QUADROTOR
        self.mav.heartbeat_send(kind, self.autopilot, mode, 0, MAV_STATE_STANDBY)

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
            self._request_data_stream(msg)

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
        # GCS_Param.cpp handle_param_set: no armed check; the value is set and saved, then echoed.
        stored = float(np.float32(value * 1.01 if name == self.corrupt_param else value))
        self.params[name] = self.storage[name] = stored
        self._send_param(self._names.index(name))

    def _command(self, msg):
        self.commands.append((msg.command, msg.param1, msg.param2))
        result = MAV_RESULT_UNSUPPORTED
        msg_id = int(msg.param1)
        if msg.command == 511 and self.message_interval:
            result = MAV_RESULT_FAILED
            if msg_id in STREAM_OF:
                if msg.param2 == 0:    # "reset to default rate": the stream's SRn rate again
                    self._explicit.pop(msg_id, None)
                elif msg.param2 < 0:   # "stop sending"
                    self._explicit[msg_id] = 0.0
                else:
                    self._explicit[msg_id] = max(msg.param2, 1000.0) * 1e-6
                self._start_clock()
                result = MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(msg.command, result)

    def _request_data_stream(self, msg):
        """GCS_MAVLINK::handle_request_data_stream: the rate becomes SR<channel>_<stream> (saved on Plane)."""
        self.data_stream_requests.append((msg.req_stream_id, msg.req_message_rate, msg.start_stop))
        rate = msg.req_message_rate if msg.start_stop == 1 else 0 if msg.start_stop == 0 else None
        if rate is None:
            return
        streams = list(MAV_DATA_STREAM.values()) if msg.req_stream_id == 0 else \
            [MAV_DATA_STREAM[msg.req_stream_id]] if msg.req_stream_id in MAV_DATA_STREAM else []
        for stream in streams:
            name = f"SR{self.channel}_{stream}"
            self.params[name] = float(rate)
            if self.plane:
                self.storage[name] = float(rate)
        self._start_clock()

    def _start_clock(self):
        if self._clock_started is None:  # the simulated hand's script starts when data is first asked for
            self._clock_started = time.monotonic()

    def interval(self, msg_id) -> float | None:
        """Seconds between two sends of a message now, None when it is not sent."""
        if msg_id in self._explicit:
            return self._explicit[msg_id] or None
        rate = self.params.get(f"SR{self.channel}_{STREAM_OF[msg_id]}", 0.0)
        return 1.0 / rate if rate > 0 else None

    @property
    def intervals(self) -> dict:
        """msg id -> seconds, of every message streaming now."""
        return {msg_id: iv for msg_id in STREAM_OF if (iv := self.interval(msg_id)) is not None}

    # --- sensors --------------------------------------------------------------------------------------------

    def _read_battery(self) -> float:
        """AP_BattMonitor::read: the current it measures (a little noise on the avionics' draw)."""
        if self.current_A == 0.0:
            return 0.0
        return float(self.current_A + np.random.default_rng().normal(0.0, 0.02))

    def _motor_mG(self, compass) -> np.ndarray:
        """correct_field's motor_offset: COMPASS_MOT<n> × current (MOTCT 2) or × throttle (1, 0 disarmed)."""
        mot = np.array([self.params.get(ardupilot.param_name("MOT", compass, a), 0.0) for a in "XYZ"])
        if int(self.params.get("COMPASS_MOTCT", 0)) == 2:
            return mot * self._battery_A
        return np.zeros(3)

    def _raw_uT(self, compass, mag_uT) -> np.ndarray:
        """The backend's reading after rotate_field: the sensor's own (the body field turned by how the compass is
        really mounted, `compass_mount`, v_sensor = Rᵀ v_body) turned by COMPASS_ORIENTn for an external compass
        (AP_Compass_Backend::rotate_field), plus its own hard iron."""
        body = np.asarray(mag_uT, float)
        if compass in self.compass_mount:
            sensor = body @ ardupilot_rotation(self.compass_mount[compass])   # rows: (Rᵀ v)ᵀ = vᵀ R
            orient = int(self.params.get(ardupilot.param_name("ORIENT", compass), 0))
            external = int(self.params.get(ardupilot.param_name("EXTERNAL", compass), 0))
            body = sensor @ ardupilot_rotation(orient).T if external else sensor
        return body + self.compass_offsets_uT.get(compass, 0.0)

    def _stream(self, now):
        if self._clock_started is None:
            return
        target = (now - self._clock_started) * self.speed
        t, accel, gyro, mag = self.source.read_until(target)
        self._board_t = target
        i = 0
        while i < len(t):
            # the rows up to the next 10 Hz compass read share one battery current: accumulate them at once
            j = int(np.searchsorted(t, self._next_read - 1e-9, side="left"))
            if j <= i:
                self._compass_read(float(t[i]))
                continue
            j = min(j, len(t))
            self._accumulate(t[i:j], mag[i:j])
            for k in range(i, j):
                self._send_due(float(t[k]), accel[k], gyro[k])
            i = j

    def _accumulate(self, t, mag_uT):
        """Backend readings (accumulate_sample): each corrected (correct_field) and summed, for every compass."""
        ok = np.all(np.isfinite(mag_uT), axis=1)
        t, mag_uT = t[ok], mag_uT[ok]
        if not len(t):
            return
        for c, acc in self._accum.items():
            raw = self._raw_uT(c, mag_uT)
            corrected = vehicle_field(raw * 10.0, self.params, self._motor_mG(c), compass=c)
            acc[0] = acc[0] + corrected.sum(axis=0)
            acc[1] = acc[1] + raw.sum(axis=0)
            acc[2] += len(t)
            acc[3] += float(t.sum())

    def _compass_read(self, t):
        """update_batt_compass at 10 Hz: battery.read(), then compass.read() publishes each average."""
        self._battery_A = self._read_battery()
        for c, acc in self._accum.items():
            if acc[2]:
                self._field[c] = acc[0] / acc[2]
                self.compass_updates[c].append((t, acc[3] / acc[2], acc[1] / acc[2]))
            self._accum[c] = [np.zeros(3), np.zeros(3), 0, 0.0]
        self._next_read += 1.0 / COMPASS_READ_HZ

    def _send_due(self, t, accel, gyro):
        for msg_id in STREAM_OF:
            interval = self.interval(msg_id)
            if interval is None:
                self._next_send.pop(msg_id, None)
                continue
            due = self._next_send.setdefault(msg_id, t)
            if t + 1e-9 >= due:
                self._next_send[msg_id] = max(due + interval, t)
                self._send(msg_id, t, accel, gyro)

    def _send(self, msg_id, t, accel, gyro):
        if msg_id == SYS_STATUS:
            current = int(round(self._battery_A * 100)) if self.current_A else -1
            self.mav.sys_status_send(0, 0, 0, 0, 12600, current, 90, 0, 0, 0, 0, 0, 0)
            return
        if msg_id == BATTERY_STATUS:
            current = int(round(self._battery_A * 100)) if self.current_A else -1
            self.mav.battery_status_send(0, 0, 0, 3000, [4200] * 3 + [65535] * 7, current, 0, 0, 90)
            return
        n = IMU_MESSAGES[msg_id]
        have_imu = n <= self.imus
        acc = [int(v / GRAVITY * 1000.0) if have_imu else 0 for v in accel]   # float -> int16 truncates, as C
        rate = [int(v * 1000.0) if have_imu else 0 for v in gyro]
        field = self._field[n] if n <= self.compasses else np.zeros(3)
        mag = [int(np.clip(v, -32768, 32767)) for v in field]
        self.sent.append((msg_id, t, tuple(accel) if have_imu else None, tuple(gyro) if have_imu else None,
                          tuple(mag)))
        if msg_id == RAW_IMU:
            self.mav.raw_imu_send(int(t * 1e6), *acc, *rate, *mag)
        elif msg_id == SCALED_IMU2:
            self.mav.scaled_imu2_send(int(t * 1e3), *acc, *rate, *mag)
        else:
            self.mav.scaled_imu3_send(int(t * 1e3), *acc, *rate, *mag)

    # --- control --------------------------------------------------------------------------------------------

    def reboot(self):
        """Power-cycle: parameters come back from storage, streams stop."""
        with self._lock:
            self.params = dict(self.storage)
            self._explicit.clear()

    def set_armed(self, armed: bool):
        with self._lock:
            self.armed = armed

    def calibration(self, compass: int = 1):
        """(hard µT, soft) of the COMPASS_* values it holds, in magcal's form."""
        with self._lock:
            return ardupilot.as_hard_soft(self.params, compass)
