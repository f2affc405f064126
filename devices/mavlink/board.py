"""`mavlink://` boards: an ArduPilot flight controller's IMU and compass, through pymavlink, as ground stations
talk to it (ArduPilot's MAVLink docs, "Requesting Data From The Autopilot" and "Parameters"; the MAVLink
common message set):

- connect: wait for the autopilot's HEARTBEAT (not another ground station's), name the autopilot and vehicle type,
  refuse an armed vehicle (base_mode's MAV_MODE_FLAG_SAFETY_ARMED), fetch the parameters (PARAM_REQUEST_LIST,
  missing indices asked again with PARAM_REQUEST_READ);
- stream: MAV_CMD_SET_MESSAGE_INTERVAL for RAW_IMU (compass 1) or SCALED_IMU2 / SCALED_IMU3 (compasses 2, 3),
  falling back to REQUEST_DATA_STREAM (MAV_DATA_STREAM_RAW_SENSORS) when the command is not accepted; those carry
  acceleration in milli-g, angular rate in mrad/s and the field in milligauss, in ArduPilot's body frame (FRD);
- the field arrives with the vehicle's COMPASS_* calibration applied; it is undone (devices.mavlink.compass) so
  the samples are raw, as every other board's are;
- write-back: each value with PARAM_SET, confirmed by the PARAM_VALUE echo; a mismatch or silence after retries
  puts the previous values back and says so. ArduPilot saves a PARAM_SET at once, so nothing is staged.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from devices.board import Backend, Board, BoardInfo, Capability, Sample
from devices.errors import AddressError, BoardRejected, DeviceDisconnected, DeviceError, DeviceTimeout
from devices.mavlink import compass as ardupilot
from firmware_protocol.record import METHOD_IDS, CalibrationRecord

GRAVITY = 9.80665
STREAMS = {1: ("RAW_IMU", 27), 2: ("SCALED_IMU2", 116), 3: ("SCALED_IMU3", 129)}
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_DATA_STREAM_RAW_SENSORS = 1
MAV_PARAM_TYPE_REAL32 = 9
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_PX4 = 3, 8, 12
MAV_TYPE_GCS = 6
MAV_RESULT_ACCEPTED = 0
SOURCE_SYSTEM, SOURCE_COMPONENT = 255, 190  # a ground station's ids (MAV_COMP_ID_MISSIONPLANNER)
DEFAULT_RATE_HZ = 50.0


def _float32(value: float) -> float:
    return float(np.float32(value))


def _vehicle_name(heartbeat) -> str:
    from pymavlink import mavutil

    entry = mavutil.mavlink.enums["MAV_TYPE"].get(heartbeat.type)
    kind = entry.name.removeprefix("MAV_TYPE_").replace("_", " ").lower() if entry else f"type {heartbeat.type}"
    return kind


class MavlinkBoard(Board):
    """One compass (and the IMU reported beside it) of a flight controller. Open with `open_mavlink`."""

    def __init__(self, connection, name: str, compass: int = 1, *, heartbeat_timeout: float = 5.0,
                 reply_timeout: float = 1.0, retries: int = 3):
        if compass not in STREAMS:
            raise AddressError(f"mavlink:// compass must be 1, 2 or 3, not {compass!r}.")
        self.conn = connection
        self.compass = compass
        self.reply_timeout = reply_timeout
        self.retries = retries
        self.params: dict[str, float] = {}
        self._param_count = None
        self._streaming = False
        self._rate_hz = DEFAULT_RATE_HZ
        self._t0 = None
        self._previous: dict | None = None
        self._closed = False
        self._seen_index: set[int] = set()
        self.stream_method: str | None = None
        self.where = name
        self._connect(name, heartbeat_timeout)

    # --- connect ------------------------------------------------------------------------------------------

    def _connect(self, name, timeout):
        heartbeat = self._wait_heartbeat(name, timeout)
        self.system, self.component = heartbeat.get_srcSystem(), heartbeat.get_srcComponent()
        vehicle = _vehicle_name(heartbeat)
        if heartbeat.autopilot == MAV_AUTOPILOT_PX4:
            raise DeviceError(f"{name} runs PX4, whose magnetometer calibration (CAL_MAG*) magcal does not write "
                              "yet; use an ArduPilot vehicle, or record with QGroundControl's log and fit it.")
        if heartbeat.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise DeviceError(f"{name} answers as autopilot type {heartbeat.autopilot}, not ArduPilot; magcal "
                              "talks to ArduPilot vehicles only.")
        self._refuse_armed(heartbeat, f"The {vehicle} on {name}")
        self._fetch_params()
        dev_id = int(self.params.get(ardupilot.param_name("DEV_ID", self.compass), 0))
        self.info = BoardInfo(
            name=f"ArduPilot {vehicle} (system {self.system}) compass {self.compass}", kind="ardupilot",
            firmware="ArduPilot", uid=f"sys{self.system}-compass{self.compass}-dev{dev_id:x}",
            rates_hz={"accel": self._rate_hz, "gyro": self._rate_hz, "mag": self._rate_hz}, can_store=True,
            capabilities=(Capability.NO_STAGING, Capability.NO_DEVIATION_TERMS, Capability.SYMMETRIC_SOFT_IRON_ONLY,
                          Capability.KEEPS_IRON_ONLY),
        )
        self.vehicle = vehicle

    def _wait_heartbeat(self, name, timeout):
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(["HEARTBEAT"], left)
            if msg is not None and msg.type != MAV_TYPE_GCS and msg.autopilot != MAV_AUTOPILOT_INVALID:
                return msg
        raise DeviceTimeout(f"No autopilot HEARTBEAT on {name} within {timeout:g} s; check the port, baud rate "
                            "or UDP/TCP address, and that the flight controller is powered.")

    @staticmethod
    def _refuse_armed(heartbeat, what):
        if heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
            raise DeviceError(f"{what} is armed; disarm it first: magcal neither calibrates nor writes to an armed "
                              "vehicle.")

    def _recv(self, types, timeout):
        try:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=max(timeout, 0.0))
        except OSError as exc:
            raise DeviceDisconnected(f"The MAVLink link went away ({exc.strerror or exc}).") from None
        if msg is not None and msg.get_type() == "HEARTBEAT" and msg.type != MAV_TYPE_GCS and \
                getattr(self, "info", None) is not None:
            self._refuse_armed(msg, self.info.name)
        if msg is not None and msg.get_type() == "PARAM_VALUE":
            self._note_param(msg)
        return msg

    def _note_param(self, msg):
        self.params[msg.param_id] = float(msg.param_value)
        self._param_count = msg.param_count
        self._seen_index.add(msg.param_index)

    def _fetch_params(self):
        self._seen_index = set()
        self.conn.mav.param_request_list_send(self.system, self.component)
        for _ in range(self.retries + 1):
            quiet_until = time.monotonic() + self.reply_timeout
            while time.monotonic() < quiet_until:
                if self._recv(["PARAM_VALUE"], quiet_until - time.monotonic()) is not None:
                    quiet_until = time.monotonic() + self.reply_timeout
                if self._param_count is not None and len(self._seen_index) >= self._param_count:
                    return
            if self._param_count is None:
                break
            for index in sorted(set(range(self._param_count)) - self._seen_index):
                self.conn.mav.param_request_read_send(self.system, self.component, b"", index)
        if not self.params:
            raise DeviceTimeout(f"The vehicle on {self.where} sent no "
                                "parameters; check that the link is two-way (a read-only telemetry port cannot "
                                "be calibrated).")
        if self._param_count is not None and len(self._seen_index) < self._param_count:
            raise DeviceTimeout(f"The vehicle sent {len(self._seen_index)} of its {self._param_count} parameters; "
                                "the link loses messages, try again or use a faster link.")

    # --- Board: identify and stream -----------------------------------------------------------------------

    def identify(self) -> BoardInfo:
        return self.info

    def _start_stream(self, rate_hz: float | None) -> None:
        self._rate_hz = float(rate_hz or DEFAULT_RATE_HZ)
        self._refresh_correction()
        name, msg_id = STREAMS[self.compass]
        if self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / self._rate_hz):
            self.stream_method = "SET_MESSAGE_INTERVAL"
        else:
            self.conn.mav.request_data_stream_send(self.system, self.component, MAV_DATA_STREAM_RAW_SENSORS,
                                                   int(round(self._rate_hz)), 1)
            self.stream_method = "REQUEST_DATA_STREAM"
        self._streaming = True

    def _stop_stream(self) -> None:
        if not self._streaming:
            return
        name, msg_id = STREAMS[self.compass]
        if self.stream_method == "SET_MESSAGE_INTERVAL":
            self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)  # -1: stop sending it
        else:
            self.conn.mav.request_data_stream_send(self.system, self.component, MAV_DATA_STREAM_RAW_SENSORS, 0, 0)

    def _command(self, command, *params) -> bool:
        """COMMAND_LONG, waiting for its COMMAND_ACK; True when accepted, False when refused or unanswered."""
        values = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(self.retries):
            self.conn.mav.command_long_send(self.system, self.component, command, confirmation, *values)
            deadline = time.monotonic() + self.reply_timeout
            while (left := deadline - time.monotonic()) > 0:
                msg = self._recv(["COMMAND_ACK"], left)
                if msg is not None and msg.command == command:
                    return msg.result == MAV_RESULT_ACCEPTED
        return False

    def _read_samples(self, timeout: float) -> list[Sample]:
        name, _ = STREAMS[self.compass]
        samples: list[Sample] = []
        deadline = time.monotonic() + timeout
        while True:
            wait = deadline - time.monotonic() if not samples else 0.0
            msg = self._recv([name, "HEARTBEAT", "PARAM_VALUE"], wait)
            if msg is None:
                if samples or time.monotonic() >= deadline:
                    return samples
                continue
            if msg.get_type() == name:
                samples.append(self._sample(msg))

    def _sample(self, msg) -> Sample:
        stamp = msg.time_usec * 1e-6 if hasattr(msg, "time_usec") else msg.time_boot_ms * 1e-3
        if self._t0 is None:
            self._t0 = stamp
        accel = (float(msg.xacc) * GRAVITY / 1000.0, float(msg.yacc) * GRAVITY / 1000.0,
                 float(msg.zacc) * GRAVITY / 1000.0)
        gyro = (float(msg.xgyro) / 1000.0, float(msg.ygyro) / 1000.0, float(msg.zgyro) / 1000.0)
        field = (msg.xmag, msg.ymag, msg.zmag)
        raw = ardupilot.undo([field], *self._correction)[0] / ardupilot.MILLIGAUSS_PER_UT
        return Sample(stamp - self._t0, accel, gyro, (float(raw[0]), float(raw[1]), float(raw[2])))

    def _refresh_correction(self):
        self._correction = ardupilot.correction_of(self.params, self.compass)

    # --- Board: calibration -------------------------------------------------------------------------------

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        """What the vehicle holds now (re-read from it): ArduPilot keeps one calibration, so every slot is it."""
        for name in ardupilot.calibration_params(self.compass):
            self._read_param(name)
        hard, soft = ardupilot.as_hard_soft(self.params, self.compass)
        # The vehicle keeps no method or date: its calibration reads as "external" (METHOD_IDS).
        return CalibrationRecord(method=METHOD_IDS["external"], hard_iron_uT=tuple(float(v) for v in hard),
                                 soft_iron=tuple(float(v) for v in soft.ravel()))

    def _set_calibration(self, record: CalibrationRecord) -> None:
        if any(record.deviation_deg):
            raise BoardRejected("ArduPilot has no parameter for a heading deviation curve (A..E), so this "
                                "calibration cannot be written to it; fit with an ellipsoid or conventional "
                                "method.", code="OUT_OF_RANGE")
        hard, soft = np.array(record.hard_iron_uT), np.array(record.soft_iron).reshape(3, 3)
        found = ardupilot.problems(hard, soft, self.params, self.compass)
        if found:
            raise BoardRejected(f"ArduPilot would refuse this calibration: {'; '.join(found)}.", code="OUT_OF_RANGE")
        values = ardupilot.params_for(hard, soft, self.params.get(ardupilot.param_name("SCALE", self.compass), 0.0),
                                      self.compass)
        self.write_params(values)

    def write_params(self, values: dict) -> None:
        """Set each parameter and confirm its echo; on any failure put back the previous values, then raise."""
        previous = {name: self.params[name] for name in values if name in self.params}
        missing = [name for name in values if name not in self.params]
        if missing:
            raise BoardRejected(f"The vehicle has no parameter {missing[0]}; is compass {self.compass} "
                                "configured?", code="OUT_OF_RANGE")
        self._previous = previous
        done = []
        try:
            for name, value in values.items():
                self._set_param(name, value)
                done.append(name)
        except DeviceError as exc:
            restored = self._put_back({n: previous[n] for n in [*done, name]})
            raise DeviceError(f"Writing {name} failed ({str(exc).rstrip('.')}); {restored}.") from None
        finally:
            self._refresh_correction()

    def _put_back(self, previous: dict) -> str:
        failed = []
        for name, value in previous.items():
            try:
                self._set_param(name, value)
            except DeviceError:
                failed.append(name)
        self._refresh_correction()
        if failed:
            return (f"putting the previous values back failed for {', '.join(failed)}, so check them with "
                    "`magcal read`")
        return "the previous values were put back"

    def _set_param(self, name: str, value: float) -> None:
        want = _float32(value)
        last = None
        for _ in range(self.retries):
            self.conn.mav.param_set_send(self.system, self.component, name.encode(), want, MAV_PARAM_TYPE_REAL32)
            echo = self._wait_param(name)
            if echo is None:
                continue
            last = echo
            if _float32(echo) == want:
                return
        if last is None:
            raise DeviceTimeout(f"no PARAM_VALUE came back for {name} after {self.retries} tries")
        raise BoardRejected(f"the vehicle echoed {name} = {last:.7g}, not {want:.7g}", code="MISMATCH")

    def _read_param(self, name: str) -> float:
        for _ in range(self.retries):
            self.conn.mav.param_request_read_send(self.system, self.component, name.encode(), -1)
            value = self._wait_param(name)
            if value is not None:
                return value
        raise DeviceTimeout(f"The vehicle did not answer a read of {name} after {self.retries} tries.")

    def _wait_param(self, name: str):
        deadline = time.monotonic() + self.reply_timeout
        while (left := deadline - time.monotonic()) > 0:
            msg = self._recv(["PARAM_VALUE"], left)
            if msg is not None and msg.param_id == name:
                return float(msg.param_value)
        return None

    def commit(self) -> None:
        """Nothing to do: ArduPilot saves each PARAM_SET to its storage as it takes it."""

    def revert(self) -> None:
        """Put back the values the last write replaced (a failed read-back asks for this)."""
        if self._previous:
            previous, self._previous = self._previous, None
            for name, value in previous.items():
                self._set_param(name, value)
            self._refresh_correction()

    # --- backup and restore of every COMPASS_* parameter ----------------------------------------------------

    def compass_parameters(self) -> dict:
        """Every COMPASS_* parameter the vehicle has, as fetched (and as written since)."""
        return {name: value for name, value in sorted(self.params.items()) if name.startswith("COMPASS_")}

    def backup_state(self) -> dict:
        """What a backup keeps beyond the calibration record: all COMPASS_* parameters."""
        return {"compass_params": self.compass_parameters()}

    def restore_parameters(self, saved: dict) -> list[str]:
        """Set every saved COMPASS_* parameter that differs now (read-back confirmed); the names it changed."""
        unknown = [name for name in saved if name not in self.params]
        if unknown:
            raise BoardRejected(f"The vehicle has no parameter {unknown[0]}, so this backup is not from it.",
                                code="OUT_OF_RANGE")
        changed = {name: float(value) for name, value in saved.items()
                   if _float32(self.params[name]) != _float32(value)}
        if changed:
            self.write_params(changed)
        return list(changed)

    # --- close ---------------------------------------------------------------------------------------------

    def _close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


def connection_string(target: str) -> str:
    """pymavlink's name for the link of a mavlink:// address: a serial path, udp:/udpin:/udpout:, tcp:."""
    target = target.strip()
    if not target:
        raise AddressError("A mavlink:// address names a link, like mavlink:///dev/ttyACM0?baud=115200, "
                           "mavlink://udp:0.0.0.0:14550 or mavlink://tcp:HOST:5760.")
    return target


def open_mavlink(target: str, baud: int = 115200, compass: int = 1, timeout: float | None = None,
                 _connection: Any = None) -> MavlinkBoard:
    """mavlink://LINK[?baud=115200&compass=1|2|3&timeout=S]."""
    try:
        from pymavlink import mavutil
    except ImportError:
        raise DeviceError("mavlink:// boards need pymavlink; install it with `pip install 'magcal-board[drones]'`.") \
            from None
    device = connection_string(target)
    if compass not in STREAMS:
        raise AddressError(f"mavlink:// compass must be 1, 2 or 3, not {compass}.")
    try:
        conn = _connection or mavutil.mavlink_connection(device, baud=baud, source_system=SOURCE_SYSTEM,
                                                         source_component=SOURCE_COMPONENT, autoreconnect=False)
    except Exception as exc:  # pymavlink raises serial, socket and its own errors alike
        raise DeviceError(f"Cannot open the MAVLink link {device} ({exc}); check the port or address.") from None
    try:
        if timeout:
            return MavlinkBoard(conn, f"mavlink://{device}", compass, heartbeat_timeout=timeout)
        return MavlinkBoard(conn, f"mavlink://{device}", compass)
    except BaseException:
        conn.close()
        raise


class MavlinkBackend(Backend):
    """mavlink://LINK: an ArduPilot flight controller's compass and IMU."""

    scheme = "mavlink"
    form = ("mavlink:///dev/ttyACM0?baud=115200, mavlink://udp:0.0.0.0:14550 or mavlink://tcp:HOST:5760 "
            "[?compass=1|2|3]")
    options = {"baud": int, "compass": int, "timeout": float}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_mavlink(target, **options)
