"""What every `mavlink://` board does the same way, whichever autopilot answers: the HEARTBEAT, the parameter
protocol, commands, the armed check, verified writes and their undo (the MAVLink common message set, and the
MAVLink docs' "Parameter Protocol" and "Command Protocol").

- connect: wait for the autopilot's HEARTBEAT (not another ground station's), refuse an armed vehicle
  (base_mode's MAV_MODE_FLAG_SAFETY_ARMED), fetch the parameters (PARAM_REQUEST_LIST, missing indices asked again
  with PARAM_REQUEST_READ);
- parameter values travel in PARAM_VALUE's float field: ArduPilot casts integers to float (C cast), PX4 copies
  the integer's bytes into it (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); `decode_value`/`encode_value` do
  each, chosen by the subclass's `bytewise` (written here: pymavlink has no helper for the bytewise encoding);
- write: before the first PARAM_SET a fresh HEARTBEAT must say disarmed (neither autopilot refuses a PARAM_SET
  while armed: ArduPilot's GCS_Param handle_param_set has no such check), then each value is set and confirmed by
  its PARAM_VALUE echo; a mismatch or silence after retries puts the previous values back and says so.
"""

from __future__ import annotations

import struct
import time

import numpy as np

from devices.board import Board
from devices.errors import BoardRejected, DeviceDisconnected, DeviceError, DeviceTimeout

MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_PX4 = 3, 8, 12
MAV_TYPE_GCS = 6
MAV_RESULT_ACCEPTED = 0
MAV_CMD_SET_MESSAGE_INTERVAL = 511
SOURCE_SYSTEM, SOURCE_COMPONENT = 255, 190  # a ground station's ids (MAV_COMP_ID_MISSIONPLANNER)
HEARTBEAT_WAIT_S = 2.5                      # both autopilots send one a second


def float32(value: float) -> float:
    return float(np.float32(value))


def decode_bytewise(param_value: float, param_type: int) -> float:
    """A PARAM_VALUE as PX4 sends it: an INT32 parameter's bytes sit in the float field (PARAM_ENCODE_BYTEWISE)."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(param_value)
    raw = struct.pack("<f", param_value)
    if param_type in (1, 3, 5):          # MAV_PARAM_TYPE_UINT8, UINT16, UINT32
        return float(struct.unpack("<I", raw)[0] & {1: 0xFF, 3: 0xFFFF, 5: 0xFFFFFFFF}[param_type])
    if param_type in (2, 4):             # INT8, INT16: sign-extend the low bytes
        bits = {2: 8, 4: 16}[param_type]
        value = struct.unpack("<I", raw)[0] & ((1 << bits) - 1)
        return float(value - (1 << bits) if value >> (bits - 1) else value)
    return float(struct.unpack("<i", raw)[0])


def encode_bytewise(value: float, param_type: int) -> float:
    """The float field that carries `value` bytewise for a parameter of `param_type` (the inverse of decode)."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float32(value)
    return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]


def vehicle_name(heartbeat) -> str:
    from pymavlink import mavutil

    entry = mavutil.mavlink.enums["MAV_TYPE"].get(heartbeat.type)
    return entry.name.removeprefix("MAV_TYPE_").replace("_", " ").lower() if entry else f"type {heartbeat.type}"


def wait_heartbeat(conn, name: str, timeout: float):
    """The first HEARTBEAT of an autopilot (not a ground station's), or DeviceTimeout."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            msg = conn.recv_match(type=["HEARTBEAT"], blocking=True, timeout=max(left, 0.0))
        except OSError as exc:
            raise DeviceDisconnected(f"The MAVLink link went away ({exc.strerror or exc}).") from None
        if msg is not None and msg.type != MAV_TYPE_GCS and msg.autopilot != MAV_AUTOPILOT_INVALID:
            return msg
    raise DeviceTimeout(f"No autopilot HEARTBEAT on {name} within {timeout:g} s; check the port, baud rate "
                        "or UDP/TCP address, and that the flight controller is powered.")


class MavlinkLink(Board):
    """The parameter, command and write-back machinery of a MAVLink vehicle (see the module text)."""

    bytewise = False   # PX4: True

    def __init__(self, connection, name: str, heartbeat, *, reply_timeout: float = 1.0, retries: int = 3):
        self.conn = connection
        self.where = name
        self.reply_timeout = reply_timeout
        self.retries = retries
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self._param_count = None
        self._seen_index: set[int] = set()
        self._previous: dict | None = None
        self._streaming = False
        self._closed = False
        self.system, self.component = heartbeat.get_srcSystem(), heartbeat.get_srcComponent()
        self.vehicle = vehicle_name(heartbeat)
        self._refuse_armed(heartbeat, f"The {self.vehicle} on {name}")

    # --- messages -----------------------------------------------------------------------------------------

    @staticmethod
    def _refuse_armed(heartbeat, what):
        if heartbeat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
            raise DeviceError(f"{what} is armed; disarm it first: magcal neither calibrates nor writes to an armed "
                              "vehicle.")

    def _recv(self, types, timeout):
        try:
            msg = self.conn.recv_match(type=types, blocking=timeout > 0, timeout=max(timeout, 0.0))
        except OSError as exc:
            raise DeviceDisconnected(f"The MAVLink link went away ({exc.strerror or exc}).") from None
        if msg is not None and msg.get_type() == "HEARTBEAT" and msg.type != MAV_TYPE_GCS and \
                msg.get_srcSystem() == self.system:
            self._refuse_armed(msg, getattr(getattr(self, "info", None), "name", f"The {self.vehicle}"))
        if msg is not None and msg.get_type() == "PARAM_VALUE":
            self._note_param(msg)
        return msg

    def _note_param(self, msg):
        decode = decode_bytewise if self.bytewise else (lambda value, kind: float(value))
        self.params[msg.param_id] = decode(msg.param_value, msg.param_type)
        self.param_types[msg.param_id] = msg.param_type
        self._param_count = msg.param_count
        if msg.param_index != 65535:  # an unsolicited change notice has no index
            self._seen_index.add(msg.param_index)

    def _ensure_disarmed(self) -> None:
        """What is queued, then one fresh HEARTBEAT: _recv refuses an armed one."""
        while self._recv(["HEARTBEAT", "PARAM_VALUE"], 0.0) is not None:
            pass
        if self._recv(["HEARTBEAT"], HEARTBEAT_WAIT_S) is None:
            raise DeviceTimeout(f"The vehicle on {self.where} sent no HEARTBEAT for {HEARTBEAT_WAIT_S:g} s, so "
                                "magcal cannot tell that it is disarmed; nothing was written")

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
            raise DeviceTimeout(f"The vehicle on {self.where} sent no parameters; check that the link is two-way "
                                "(a read-only telemetry port cannot be calibrated).")
        if self._param_count is not None and len(self._seen_index) < self._param_count:
            raise DeviceTimeout(f"The vehicle sent {len(self._seen_index)} of its {self._param_count} parameters; "
                                "the link loses messages, try again or use a faster link.")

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

    def set_message_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: > 0 every interval_us, 0 the default rate again, -1 stop (not saved)."""
        return self._command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    # --- parameters ---------------------------------------------------------------------------------------

    def write_params(self, values: dict) -> None:
        """Set each parameter and confirm its echo; on any failure put back the previous values, then raise."""
        missing = [name for name in values if name not in self.params]
        if missing:
            raise BoardRejected(f"The vehicle has no parameter {missing[0]}; is that compass configured?",
                                code="OUT_OF_RANGE")
        self._ensure_disarmed()
        previous = {name: self.params[name] for name in values}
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
            self._params_changed()

    def _params_changed(self) -> None:
        """Called after parameters were written (the subclass refreshes the correction it undoes)."""

    def _put_back(self, previous: dict) -> str:
        failed = []
        for name, value in previous.items():
            try:
                self._set_param(name, value)
            except DeviceError:
                failed.append(name)
        self._params_changed()
        if failed:
            return (f"putting the previous values back failed for {', '.join(failed)}, so check them with "
                    "`magcal read`")
        return "the previous values were put back"

    def _wire_value(self, name: str, value: float) -> tuple[float, int]:
        kind = self.param_types.get(name, MAV_PARAM_TYPE_REAL32)
        if self.bytewise:
            return encode_bytewise(value, kind), kind
        return float32(value), MAV_PARAM_TYPE_REAL32 if kind == MAV_PARAM_TYPE_REAL32 else kind

    def _same(self, name: str, a: float, b: float) -> bool:
        kind = self.param_types.get(name, MAV_PARAM_TYPE_REAL32)
        return float32(a) == float32(b) if kind == MAV_PARAM_TYPE_REAL32 else int(round(a)) == int(round(b))

    def _set_param(self, name: str, value: float) -> None:
        wire, kind = self._wire_value(name, value)
        want = float32(value) if kind == MAV_PARAM_TYPE_REAL32 else float(int(round(value)))
        last = None
        for _ in range(self.retries):
            self.conn.mav.param_set_send(self.system, self.component, name.encode(), wire, kind)
            echo = self._wait_param(name)
            if echo is None:
                continue
            last = echo
            if self._same(name, echo, want):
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
                return self.params[name]
        return None

    def commit(self) -> None:
        """Nothing to do: ArduPilot and PX4 save each PARAM_SET to their storage as they take it."""

    def revert(self) -> None:
        """Put back the values the last write replaced (a failed read-back asks for this)."""
        if self._previous:
            previous, self._previous = self._previous, None
            for name, value in previous.items():
                self._set_param(name, value)
            self._params_changed()

    def restore_parameters(self, saved: dict) -> list[str]:
        """Set every saved parameter that differs now (read-back confirmed); the names it changed."""
        unknown = [name for name in saved if name not in self.params]
        if unknown:
            raise BoardRejected(f"The vehicle has no parameter {unknown[0]}, so this backup is not from it.",
                                code="OUT_OF_RANGE")
        changed = {name: float(value) for name, value in saved.items() if not self._same(name, self.params[name],
                                                                                         float(value))}
        if changed:
            self.write_params(changed)
        return list(changed)

    def _close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
