"""`mavlink://` boards: a flight controller's IMU and compass through pymavlink, as ground stations talk to it.
`open_mavlink` names the autopilot from its HEARTBEAT and opens an `ArduPilotBoard` (here) or a `Px4Board`
(devices.mavlink.px4_board); devices.mavlink.link holds what both do the same way.

ArduPilot, from its source (libraries/GCS_MAVLink GCS_Common.cpp, libraries/AP_Compass):
- stream: MAV_CMD_SET_MESSAGE_INTERVAL for the message carrying the compass (RAW_IMU: compass 1 with IMU 0;
  SCALED_IMU2 / SCALED_IMU3: compass and IMU 2, 3), acceleration in milli-g, rates in mrad/s, field in milligauss,
  all int16 (the C conversion truncates toward zero), body frame FRD. Interval 0 puts a message back to its
  stream's default rate when done (set_message_interval: 0 "reset to default", -1 "stop"), which nothing saves.
  Without that command, REQUEST_DATA_STREAM, which sets SRn_RAW_SENS of the link's port; ArduPlane saves it
  (persist_streamrates), so the SRn_* values are read before and after, and put back when the stream stops;
- SCALED_IMUn is sent whenever the vehicle has compass n, with zero acceleration and rates when it has no IMU n
  (send_scaled_imu): its IMU is used only when live; otherwise the attitude comes from RAW_IMU's IMU 0;
- the compass value is the 10 Hz average of the backend's readings, repeated in every message
  (devices.mavlink.cadence takes each value once, at the centre of its window);
- the field arrives corrected: M · (scale · (raw + OFS)) + COMPASS_MOT × current (COMPASS_MOTCT = 2, the battery
  current, SYS_STATUS.current_battery in cA, -1 unknown, which ArduPilot then treats as no compensation) or
  × throttle (MOTCT 1; 0 while disarmed), even while disarmed (AP_Compass_Backend::correct_field). All of it is
  undone so the samples are raw, and a written calibration keeps the compensation at the turn's current in mind;
- write-back: each value with PARAM_SET, confirmed by its echo (ArduPilot saves a PARAM_SET at once).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from devices.board import Backend, Board, BoardInfo, Capability, Sample
from devices.errors import AddressError, BoardRejected, DeviceError
from devices.mavlink import compass as ardupilot
from devices.mavlink import orientation, rotations
from devices.mavlink.cadence import CompassCadence
from devices.mavlink.link import (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, SOURCE_COMPONENT, SOURCE_SYSTEM,
                                  MavlinkLink, float32, wait_heartbeat)
from firmware_protocol.record import METHOD_IDS, CalibrationRecord

GRAVITY = 9.80665
RAW_IMU, SCALED_IMU2, SCALED_IMU3, SYS_STATUS = 27, 116, 129, 1
STREAMS = {1: ("RAW_IMU", RAW_IMU), 2: ("SCALED_IMU2", SCALED_IMU2), 3: ("SCALED_IMU3", SCALED_IMU3)}
MAV_DATA_STREAM_RAW_SENSORS, MAV_DATA_STREAM_EXTENDED_STATUS = 1, 2
STREAM_RATE_PARAMS = ("RAW_SENS", "EXT_STAT")   # SRn_<stream> of the streams magcal may ask for
DEFAULT_RATE_HZ = 50.0
CURRENT_RATE_HZ = 10.0                           # SYS_STATUS while the compass compensates for current
COMPASS_PERIOD_S = 0.1                           # the 10 Hz task that reads the compass


def untruncate(value: int) -> float:
    """The mean of the values a C float -> int16 conversion truncates to `value` (toward zero)."""
    return float(value) + (0.5 if value > 0 else -0.5 if value < 0 else 0.0)


class StreamingBoard(MavlinkLink):
    """One compass of a MAVLink vehicle and the IMU beside it, streamed as a subclass names: `MAG_STREAMS` (the
    message of each compass, which also carries an IMU, zero when the vehicle lacks it), `IMU_STREAM` (the IMU
    to use then), `CURRENT_STREAM` (the battery current, when `_wants_current`), `_raw_field` (a message's field
    as raw µT in the body frame) and `_fallback_stream` (when SET_MESSAGE_INTERVAL is refused)."""

    MAG_STREAMS: dict[int, tuple[str, int]] = {}
    IMU_STREAM: tuple[str, int] = ("", 0)
    CURRENT_STREAM: tuple[str, int] = ("", 0)
    COMPASS_PERIOD_S = 0.1
    AVERAGED = True

    def __init__(self, connection, name: str, heartbeat, compass: int = 1, *, reply_timeout: float = 1.0,
                 retries: int = 3):
        if compass not in self.MAG_STREAMS:
            raise AddressError(f"mavlink:// compass must be 1, 2 or 3, not {compass!r}.")
        super().__init__(connection, name, heartbeat, reply_timeout=reply_timeout, retries=retries)
        self.compass = compass
        self._rate_hz = DEFAULT_RATE_HZ
        self.stream_method: str | None = None
        self._requested: list[int] = []
        self._cadence = self._new_cadence()
        self._imu_source: str | None = None
        self._current_A: float | None = None
        self._currents: list[float] = []
        self._written: tuple[dict, CalibrationRecord] | None = None
        self.turn_current_A = 0.0   # the current the calibration <-> parameter conversion assumes
        self._streamed: list[Sample] = []   # the compass readings of the last stream, for orientation_check

    def _new_cadence(self) -> CompassCadence:
        return CompassCadence(self.COMPASS_PERIOD_S, averaged=self.AVERAGED)

    # --- hooks ----------------------------------------------------------------------------------------------

    def _wants_current(self) -> bool:
        return False

    def _current_from(self, msg) -> float | None:
        """The battery current (A) of a CURRENT_STREAM message, None when unknown (current_battery -1, in cA)."""
        return msg.current_battery / 100.0 if msg.current_battery >= 0 else None

    def _raw_field(self, msg) -> tuple[float, float, float]:
        raise NotImplementedError

    def _fallback_stream(self, extra) -> None:
        raise DeviceError(f"{self.info.name} refused MAV_CMD_SET_MESSAGE_INTERVAL, so magcal cannot ask it for its "
                          "compass; update its firmware.")

    def _stop_fallback(self) -> None:
        """Undo what `_fallback_stream` changed."""

    # --- current ----------------------------------------------------------------------------------------------

    def _note_current(self, msg) -> None:
        self._current_A = self._current_from(msg)
        if self._current_A is not None:
            self._currents.append(self._current_A)

    def _one_current_reading(self) -> float:
        """One battery current (A), asked for and then put back to its default rate; 0 when none comes."""
        name, msg_id = self.CURRENT_STREAM
        self.set_message_interval(msg_id, 1e6 / CURRENT_RATE_HZ)
        try:
            deadline = time.monotonic() + 3.0 / CURRENT_RATE_HZ + self.reply_timeout
            while (left := deadline - time.monotonic()) > 0:
                msg = self._recv([name], left)
                if msg is not None:
                    self._note_current(msg)
                    if self._current_A is not None:
                        return self._current_A
            return 0.0
        finally:
            self.set_message_interval(msg_id, 0)

    # --- Board: identify and stream -----------------------------------------------------------------------

    def identify(self) -> BoardInfo:
        return self.info

    def _start_stream(self, rate_hz: float | None) -> None:
        self._rate_hz = float(rate_hz or DEFAULT_RATE_HZ)
        self._params_changed()
        self._cadence = self._new_cadence()
        self._imu_source = self.IMU_STREAM[0] if self.compass == 1 else None
        self._currents = []
        self._streamed = []
        _, msg_id = self.MAG_STREAMS[self.compass]
        wanted = [msg_id] + ([self.IMU_STREAM[1]] if self.compass != 1 else [])
        extra = [self.CURRENT_STREAM[1]] if self._wants_current() else []
        self._requested = []
        if self.set_message_interval(msg_id, 1e6 / self._rate_hz):
            self.stream_method = "SET_MESSAGE_INTERVAL"
            self._requested.append(msg_id)
            for other in wanted[1:] + extra:
                rate = CURRENT_RATE_HZ if other == self.CURRENT_STREAM[1] else self._rate_hz
                if self.set_message_interval(other, 1e6 / rate):
                    self._requested.append(other)
        else:
            self.stream_method = "REQUEST_DATA_STREAM"
            self._fallback_stream(extra)
        self._streaming = True

    def _stop_stream(self) -> None:
        if not self._streaming:
            return
        self._streaming = False
        if self.stream_method == "SET_MESSAGE_INTERVAL":
            for msg_id in self._requested:
                self.set_message_interval(msg_id, 0)   # back to its default rate (0: "reset to default")
        else:
            self._stop_fallback()
        self._drain_stream()
        if self._currents:
            self.turn_current_A = float(np.mean(self._currents))

    def _drain_stream(self, quiet_s: float = 0.25, most_s: float = 5.0) -> None:
        """Read past what the stream left queued (a slow link can hold seconds of it), so the replies to what
        comes next are not buried behind it: until none of its messages came for quiet_s."""
        names = list({self.MAG_STREAMS[self.compass][0], self.IMU_STREAM[0], self.CURRENT_STREAM[0]})
        end = time.monotonic() + most_s
        while time.monotonic() < end and self._recv(names, quiet_s) is not None:
            pass

    def _read_samples(self, timeout: float) -> list[Sample]:
        name, _ = self.MAG_STREAMS[self.compass]
        imu, current = self.IMU_STREAM[0], self.CURRENT_STREAM[0]
        types = list({name, imu, current, "HEARTBEAT", "PARAM_VALUE"})
        deadline = time.monotonic() + timeout
        out: list[Sample] = []
        while True:
            ready = self._cadence.ready()
            self._streamed += [s for s in ready if s.mag is not None]
            out += ready
            now = time.monotonic()
            if out and now >= deadline:
                return out
            msg = self._recv(types, 0.0 if out else deadline - now)
            if msg is None:
                if out or time.monotonic() >= deadline:
                    return out
                continue
            kind = msg.get_type()
            if kind == current:
                self._note_current(msg)
            elif kind == name:
                self._take_compass(msg)
            elif kind == imu and self._imu_source == imu:
                self._take_imu(msg)

    def _take_compass(self, msg) -> None:
        t = _stamp(msg)
        if self._imu_source is None:  # the first message says whether the vehicle has an IMU beside this compass
            live = any((msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro))
            self._imu_source = "own" if live else self.IMU_STREAM[0]
        if self._imu_source != self.IMU_STREAM[0] or self.compass == 1:
            self._take_imu(msg)
        self._cadence.compass(t, self._raw_field(msg), key=(msg.xmag, msg.ymag, msg.zmag))

    def _take_imu(self, msg) -> None:
        accel = tuple(untruncate(v) * GRAVITY / 1000.0 for v in (msg.xacc, msg.yacc, msg.zacc))
        gyro = tuple(untruncate(v) / 1000.0 for v in (msg.xgyro, msg.ygyro, msg.zgyro))
        self._cadence.imu(_stamp(msg), accel, gyro)

    # --- the compass's mounting -------------------------------------------------------------------------------

    def orientation_parameter(self) -> tuple[str, int, tuple] | None:
        """(parameter, value, rotation table) of the mounting the vehicle applies to this compass, None when the
        compass follows the board (an internal one) so no compass parameter would change it."""
        return None

    def orientation_check(self) -> str | None:
        """One sentence on whether the last stream's field turned as the compass's rotation parameter says (the
        field's rotation against the gyro's, devices.mavlink.orientation), or None when it cannot tell."""
        known = self.orientation_parameter()
        if known is None or len(self._streamed) < 50:
            return None
        name, value, table = known
        rows = self._streamed
        try:
            found = orientation.detect([s.t for s in rows], [s.gyro for s in rows], [s.mag for s in rows],
                                       current=value, table=table)
        except (ValueError, IndexError):
            return None
        return found.sentence(name)

    @property
    def clock_origin_s(self) -> float | None:
        """The vehicle's boot time (s) that sample time 0 stands for in the current stream."""
        return self._cadence.t0


class ArduPilotBoard(StreamingBoard):
    """One compass (and the IMU beside it) of an ArduPilot vehicle. Open with `open_mavlink`."""

    MAG_STREAMS = STREAMS
    IMU_STREAM = ("RAW_IMU", RAW_IMU)
    CURRENT_STREAM = ("SYS_STATUS", SYS_STATUS)
    COMPASS_PERIOD_S = COMPASS_PERIOD_S

    def __init__(self, connection, name: str, heartbeat, compass: int = 1, *, reply_timeout: float = 1.0,
                 retries: int = 3):
        super().__init__(connection, name, heartbeat, compass, reply_timeout=reply_timeout, retries=retries)
        self._stream_rates_before: dict[str, float] = {}
        self._fetch_params()
        self._params_at_connect = dict(self.params)
        dev_id = int(self.params.get(ardupilot.param_name("DEV_ID", compass), 0))
        self.info = BoardInfo(
            name=f"ArduPilot {self.vehicle} (system {self.system}) compass {compass}", kind="ardupilot",
            firmware="ArduPilot", uid=f"sys{self.system}-compass{compass}-dev{dev_id:x}",
            rates_hz={"accel": self._rate_hz, "gyro": self._rate_hz, "mag": 1.0 / COMPASS_PERIOD_S}, can_store=True,
            capabilities=(Capability.NO_STAGING, Capability.NO_DEVIATION_TERMS, Capability.SYMMETRIC_SOFT_IRON_ONLY,
                          Capability.KEEPS_IRON_ONLY),
        )
        self._refresh_correction()
        if self._wants_current():
            self.turn_current_A = self._one_current_reading()

    # --- motor compensation ---------------------------------------------------------------------------------

    @property
    def _motor_type(self) -> int:
        return int(self.params.get("COMPASS_MOTCT", 0))

    def _wants_current(self) -> bool:
        return self._motor_type == 2

    def _mot(self) -> np.ndarray:
        return np.array([self.params.get(ardupilot.param_name("MOT", self.compass, a), 0.0) for a in "XYZ"])

    def motor_mG(self, current_A: float | None) -> np.ndarray:
        """correct_field's motor offset: COMPASS_MOT × current with MOTCT 2 (none when the current is unknown),
        × throttle with 1, which is 0 while disarmed (and magcal works only on a disarmed vehicle)."""
        if self._motor_type == 2 and current_A is not None:
            return self._mot() * current_A
        return np.zeros(3)

    def orientation_parameter(self) -> tuple[str, int, tuple] | None:
        """COMPASS_ORIENTn applies to an external compass only; an internal one follows AHRS_ORIENTATION, as the
        IMU does (AP_Compass_Backend::rotate_field)."""
        if not int(self.params.get(ardupilot.param_name("EXTERNAL", self.compass), 0)):
            return None
        name = ardupilot.param_name("ORIENT", self.compass)
        return name, int(self.params.get(name, 0)), rotations.ARDUPILOT_ROTATIONS

    def _raw_field(self, msg) -> tuple[float, float, float]:
        field = [untruncate(v) for v in (msg.xmag, msg.ymag, msg.zmag)]
        ofs, matrix, scale = self._correction
        raw = ardupilot.undo([field], ofs, matrix, scale, self.motor_mG(self._current_A))[0] / \
            ardupilot.MILLIGAUSS_PER_UT
        return float(raw[0]), float(raw[1]), float(raw[2])

    # --- stream fallback ----------------------------------------------------------------------------------

    def _fallback_stream(self, extra) -> None:
        """REQUEST_DATA_STREAM for the raw sensors (and the extended status when the current is needed); the
        SRn_* it changes are found by reading them before and after, to be put back when the stream stops."""
        names = self._stream_rate_names()
        before = {name: self.params[name] for name in names}
        streams = [(MAV_DATA_STREAM_RAW_SENSORS, self._rate_hz)]
        if extra:
            streams.append((MAV_DATA_STREAM_EXTENDED_STATUS, CURRENT_RATE_HZ))
        for stream, rate in streams:
            self.conn.mav.request_data_stream_send(self.system, self.component, stream, int(round(rate)), 1)
        time.sleep(min(0.2, self.reply_timeout))
        self._stream_rates_before = {}
        for name in names:
            if self._read_param(name) != before[name]:
                self._stream_rates_before[name] = before[name]

    def _stream_rate_names(self) -> list[str]:
        return sorted(name for name in self.params if name.startswith("SR") and name.split("_", 1)[-1] in
                      STREAM_RATE_PARAMS and name[2:name.index("_")].isdigit())

    def _stop_fallback(self) -> None:
        """Each changed SRn_<stream> back to its value: REQUEST_DATA_STREAM at that rate (which ArduPlane saves
        again), then read back, and PARAM_SET where it still differs."""
        streams = {"RAW_SENS": MAV_DATA_STREAM_RAW_SENSORS, "EXT_STAT": MAV_DATA_STREAM_EXTENDED_STATUS}
        for name, value in self._stream_rates_before.items():
            stream = streams[name.split("_", 1)[1]]
            self.conn.mav.request_data_stream_send(self.system, self.component, stream, int(value),
                                                   1 if value > 0 else 0)
        time.sleep(min(0.2, self.reply_timeout))
        for name, value in self._stream_rates_before.items():
            if self._read_param(name) != value:
                self._set_param(name, value)
        self._stream_rates_before = {}

    def _refresh_correction(self):
        self._correction = ardupilot.correction_of(self.params, self.compass)

    def _params_changed(self) -> None:
        self._refresh_correction()

    # --- Board: calibration -------------------------------------------------------------------------------

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        """What the vehicle holds now (re-read from it) as it applies it at the turn's current: ArduPilot keeps
        one calibration, so every slot is it."""
        names = ardupilot.calibration_params(self.compass)
        for name in names:
            self._read_param(name)
        if self._written is not None and all(self._same(n, self.params[n], v) for n, v in self._written[0].items()):
            # It holds exactly the binary32 parameters this record was written as. Converting them back would
            # differ from the record by OFS's rounding, which with a large motor term is more than the hard
            # iron's own binary32 rounding that a read-back comparison allows.
            return self._written[1]
        hard, soft = ardupilot.as_hard_soft(self.params, self.compass, motor_mG=self.motor_mG(self.turn_current_A))
        # The vehicle keeps no method or date: its calibration reads as "external" (METHOD_IDS).
        return CalibrationRecord(method=METHOD_IDS["external"], hard_iron_uT=tuple(float(v) for v in hard),
                                 soft_iron=tuple(float(v) for v in soft.ravel()))

    def _set_calibration(self, record: CalibrationRecord) -> None:
        if any(record.deviation_deg):
            raise BoardRejected("ArduPilot has no parameter for a heading deviation curve (A..E), so this "
                                "calibration cannot be written to it; fit with an ellipsoid or conventional "
                                "method.", code="OUT_OF_RANGE")
        hard, soft = np.array(record.hard_iron_uT), np.array(record.soft_iron).reshape(3, 3)
        motor = self.motor_mG(self.turn_current_A)
        found = ardupilot.problems(hard, soft, self.params, self.compass, motor_mG=motor)
        if found:
            raise BoardRejected(f"ArduPilot would refuse this calibration: {'; '.join(found)}.", code="OUT_OF_RANGE")
        values = ardupilot.params_for(hard, soft, self.params.get(ardupilot.param_name("SCALE", self.compass), 0.0),
                                      self.compass, motor_mG=motor)
        self._written = None
        self.write_params(values)
        self._written = ({name: float32(value) for name, value in values.items()}, record)

    # --- backup and restore -------------------------------------------------------------------------------

    def compass_parameters(self) -> dict:
        """Every COMPASS_* parameter the vehicle has, as fetched (and as written since)."""
        return {name: value for name, value in sorted(self.params.items()) if name.startswith("COMPASS_")}

    def backup_state(self) -> dict:
        """What a backup keeps beyond the calibration record: every COMPASS_* parameter, and the stream rates
        (SRn_RAW_SENS, SRn_EXT_STAT) as they were when magcal connected, since a REQUEST_DATA_STREAM changes them
        and ArduPlane saves that. `restore` puts back each one that differs."""
        rates = {name: self._params_at_connect[name] for name in self._stream_rate_names()
                 if name in self._params_at_connect}
        return {"compass_params": {**self.compass_parameters(), **rates}}


def _stamp(msg) -> float:
    """The vehicle's boot time of a message (RAW_IMU: µs, SCALED_IMUn: ms), in seconds."""
    return msg.time_usec * 1e-6 if hasattr(msg, "time_usec") else msg.time_boot_ms * 1e-3


MavlinkBoard = ArduPilotBoard   # the name the ArduPilot-only driver had


def connection_string(target: str) -> str:
    """pymavlink's name for the link of a mavlink:// address: a serial path, udp:/udpin:/udpout:, tcp:."""
    target = target.strip()
    if not target:
        raise AddressError("A mavlink:// address names a link, like mavlink:///dev/ttyACM0?baud=115200, "
                           "mavlink://udp:0.0.0.0:14550 or mavlink://tcp:HOST:5760.")
    return target


def open_mavlink(target: str, baud: int = 115200, compass: int = 1, timeout: float | None = None,
                 _connection: Any = None) -> Board:
    """mavlink://LINK[?baud=115200&compass=1|2|3&timeout=S]: the autopilot named by its HEARTBEAT."""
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
    name = f"mavlink://{device}"
    try:
        heartbeat = wait_heartbeat(conn, name, timeout or 5.0)
        if heartbeat.autopilot == MAV_AUTOPILOT_PX4:
            from devices.mavlink.px4_board import Px4Board

            return Px4Board(conn, name, heartbeat, compass)
        if heartbeat.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise DeviceError(f"{name} answers as autopilot type {heartbeat.autopilot}, neither ArduPilot nor "
                              "PX4; magcal talks to those two only.")
        return ArduPilotBoard(conn, name, heartbeat, compass)
    except BaseException:
        conn.close()
        raise


def compass_option(text: str) -> int:
    """?compass=N; "all" (every compass in one turn, as ArduPilot's onboard calibration does) is refused in one
    sentence: a guided session fits and writes one compass."""
    if text.strip().lower() == "all":
        raise AddressError("mavlink:// compass=all (every compass in one turn) is not supported yet: a session "
                           "fits and writes one compass; calibrate each with compass=1, 2 or 3, one turn each.")
    return int(text)


class MavlinkBackend(Backend):
    """mavlink://LINK: an ArduPilot or PX4 flight controller's compass and IMU."""

    scheme = "mavlink"
    form = ("mavlink:///dev/ttyACM0?baud=115200, mavlink://udp:0.0.0.0:14550 or mavlink://tcp:HOST:5760 "
            "[?compass=1|2|3]")
    options = {"baud": int, "compass": compass_option, "timeout": float}

    @classmethod
    def open(cls, target: str, **options: Any) -> Board:
        return open_mavlink(target, **options)
