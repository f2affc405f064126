"""`mavlink://` boards on PX4, from PX4-Autopilot's source:

- identify: HEARTBEAT autopilot MAV_AUTOPILOT_PX4; AUTOPILOT_VERSION (asked with
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) lists MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
  (src/modules/mavlink/streams/AUTOPILOT_VERSION.hpp): INT32 parameters travel bytewise in PARAM_VALUE's float
  (devices.mavlink.link);
- stream (src/modules/mavlink/streams/SCALED_IMU.hpp, SCALED_IMU2, SCALED_IMU3): SCALED_IMUn carries vehicle_imu
  instance n-1 (acceleration in milli-g and rates in mrad/s, calibrated, body frame; zero when there is no such
  IMU) and sensor_mag instance n-1 in milligauss (`sensor_mag.x * 1000.0f` into int16, truncated). sensor_mag is
  the driver's reading after the driver's own rotation and range scale (PX4Magnetometer::update) and before any
  calibration, in the sensor's frame: raw, as magcal wants it, once turned into the body frame by the rotation
  the calibration uses. Each message repeats the last sensor_mag until the next, a point reading (not an
  average). HIGHRES_IMU's field is vehicle_magnetometer (calibrated, minus the estimator's bias), so it is not
  used. SCALED_IMUn stream only in some modes by default (25 Hz on USB's config mode); MAV_CMD_SET_MESSAGE_INTERVAL
  sets their rate and 0 puts the default back (MavlinkReceiver::set_message_interval: 0 "set default rate");
- the calibration in force (src/lib/sensor_calibration/Magnetometer; devices.mavlink.px4_compass): slot n-1's
  CAL_MAGn_* for compass n, assuming PX4's calibration stored each sensor_mag instance in the slot of its index,
  as its calibration routine does; the rotation is CAL_MAGn_ROT for an external compass, SENS_BOARD_ROT for an
  internal one (CAL_MAGn_ROT = -1); CAL_MAG_COMP_TYP 2 or 3 compensates with battery 0's or 1's current in kA
  (BATTERY_STATUS.current_battery, cA), 1 with the throttle (0 while disarmed);
- write: CAL_MAGn_{X,Y,Z}{OFF,SCALE,ODIAG} with PARAM_SET, each echo checked; PX4 saves parameters as it takes them.
"""

from __future__ import annotations

import numpy as np

from devices.board import BoardInfo, Capability
from devices.errors import BoardRejected, DeviceError
from devices.mavlink import px4_compass as px4
from devices.mavlink.board import DEFAULT_RATE_HZ, StreamingBoard, untruncate
from devices.mavlink.rotations import PX4_ROTATIONS, euler_matrix, px4_rotation
from devices.mavlink.link import float32
from firmware_protocol.record import METHOD_IDS, CalibrationRecord

SCALED_IMU, SCALED_IMU2, SCALED_IMU3, BATTERY_STATUS, AUTOPILOT_VERSION = 26, 116, 129, 147, 148
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
ROTATION_CUSTOM = 100   # CAL_MAGn_ROT "Custom Euler Angle": CAL_MAGn_ROLL, _PITCH, _YAW in degrees (PX4's docs)
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST = 16, 131072


class Px4Board(StreamingBoard):
    """One magnetometer of a PX4 vehicle (compass n: SCALED_IMUn, calibration slot n-1). Open with open_mavlink."""

    MAG_STREAMS = {1: ("SCALED_IMU", SCALED_IMU), 2: ("SCALED_IMU2", SCALED_IMU2), 3: ("SCALED_IMU3", SCALED_IMU3)}
    IMU_STREAM = ("SCALED_IMU", SCALED_IMU)
    CURRENT_STREAM = ("BATTERY_STATUS", BATTERY_STATUS)
    COMPASS_PERIOD_S = 0.02   # when the stream is slower than the sensor: a typical magnetometer's 50 Hz at least
    AVERAGED = False          # sensor_mag is a point reading

    def __init__(self, connection, name: str, heartbeat, compass: int = 1, *, reply_timeout: float = 1.0,
                 retries: int = 3):
        super().__init__(connection, name, heartbeat, compass, reply_timeout=reply_timeout, retries=retries)
        self.slot = compass - 1
        self.bytewise = self._asks_bytewise()
        self._fetch_params()
        device_id = int(self.params.get(px4.param_name(self.slot, "ID"), 0))
        if px4.param_name(self.slot, "XOFF") not in self.params:
            raise DeviceError(f"The PX4 vehicle on {name} has no CAL_MAG{self.slot}_* parameters, so it has no "
                              f"compass {compass}.")
        self.info = BoardInfo(
            name=f"PX4 {self.vehicle} (system {self.system}) compass {compass}", kind="px4", firmware="PX4",
            uid=f"sys{self.system}-mag{self.slot}-dev{device_id:x}",
            rates_hz={"accel": DEFAULT_RATE_HZ, "gyro": DEFAULT_RATE_HZ, "mag": DEFAULT_RATE_HZ}, can_store=True,
            capabilities=(Capability.NO_STAGING, Capability.NO_DEVIATION_TERMS, Capability.SYMMETRIC_SOFT_IRON_ONLY,
                          Capability.KEEPS_IRON_ONLY),
        )
        if self._wants_current():
            self.turn_current_A = self._one_current_reading()

    def _asks_bytewise(self) -> bool:
        """AUTOPILOT_VERSION's capabilities say how integer parameters travel; PX4 has always sent them bytewise,
        so that is assumed when it does not answer."""
        self.conn.mav.command_long_send(self.system, self.component, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0,
                                        1, 0, 0, 0, 0, 0, 0)
        msg = self._recv(["AUTOPILOT_VERSION"], 2 * self.reply_timeout)
        if msg is None:
            return True
        if msg.capabilities & MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return False
        return True

    # --- the correction PX4 applies ---------------------------------------------------------------------------

    def rotation(self) -> np.ndarray:
        """CAL_MAGn_ROT's matrix for an external compass (100: its custom Euler angles); SENS_BOARD_ROT's for an
        internal one (ROT -1)."""
        value = int(self.params.get(px4.param_name(self.slot, "ROT"), -1))
        if value < 0:
            value = int(self.params.get("SENS_BOARD_ROT", 0))
        elif value == ROTATION_CUSTOM and px4.param_name(self.slot, "ROLL") in self.params:
            return euler_matrix(*(float(self.params[px4.param_name(self.slot, n)]) for n in ("ROLL", "PITCH", "YAW")))
        try:
            return px4_rotation(value)
        except ValueError:
            raise DeviceError(f"{self.info.name} has rotation {value}, which PX4's table has not; magcal cannot "
                              "turn its field into the body frame.") from None

    def orientation_parameter(self) -> tuple[str, int, tuple] | None:
        """CAL_MAGn_ROT for an external compass; an internal one (-1) follows SENS_BOARD_ROT with the IMU."""
        name = px4.param_name(self.slot, "ROT")
        value = int(self.params.get(name, -1))
        return None if value < 0 else (name, value, PX4_ROTATIONS)

    @property
    def _comp_type(self) -> int:
        return int(self.params.get("CAL_MAG_COMP_TYP", 0))

    def _wants_current(self) -> bool:
        return self._comp_type in (2, 3)

    def _current_from(self, msg) -> float | None:
        if msg.id != self._comp_type - 2 or msg.current_battery < 0:   # type 2: battery 0, 3: battery 1
            return None
        return msg.current_battery / 100.0

    def power(self) -> float:
        """The compensation's input during the turn: the current in kA (types 2, 3); the throttle (type 1) is 0
        on a disarmed vehicle."""
        return self.turn_current_A / 1000.0 if self._wants_current() else 0.0

    def _raw_field(self, msg) -> tuple[float, float, float]:
        sensor = np.array([untruncate(v) for v in (msg.xmag, msg.ymag, msg.zmag)]) * 1e-3 / px4.GAUSS_PER_UT
        body = self._rotation @ sensor
        return float(body[0]), float(body[1]), float(body[2])

    def _params_changed(self) -> None:
        self._rotation = self.rotation()

    # --- Board: calibration -------------------------------------------------------------------------------

    def _get_calibration(self, which: str) -> CalibrationRecord | None:
        names = px4.calibration_params(self.slot)
        for name in names:
            self._read_param(name)
        if self._written is not None and all(self._same(n, self.params[n], v) for n, v in self._written[0].items()):
            return self._written[1]  # exactly the binary32 parameters it was written as (see ArduPilotBoard)
        hard, soft = px4.as_hard_soft(self.params, self.slot, self.rotation(), self.power())
        return CalibrationRecord(method=METHOD_IDS["external"], hard_iron_uT=tuple(float(v) for v in hard),
                                 soft_iron=tuple(float(v) for v in soft.ravel()))

    def set_calibration(self, record: CalibrationRecord) -> None:
        if any(record.deviation_deg):
            raise BoardRejected("PX4 has no parameter for a heading deviation curve (A..E), so this calibration "
                                "cannot be written to it; fit with an ellipsoid or conventional method.",
                                code="OUT_OF_RANGE")
        hard, soft = np.array(record.hard_iron_uT), np.array(record.soft_iron).reshape(3, 3)
        found = problems(soft)
        if found:
            raise BoardRejected(f"PX4 would not hold this calibration: {'; '.join(found)}.", code="OUT_OF_RANGE")
        _, _, comp = px4.correction_of(self.params, self.slot)
        values = px4.params_for(hard, 0.5 * (soft + soft.T), self.slot, self.rotation(), self.power(), comp)
        self._written = None
        self.write_params(values)
        self._written = ({name: float32(value) for name, value in values.items()}, record)

    # --- backup and restore -------------------------------------------------------------------------------

    def compass_parameters(self) -> dict:
        """Every CAL_MAG* parameter the vehicle has, as fetched (and as written since)."""
        return {name: value for name, value in sorted(self.params.items()) if name.startswith("CAL_MAG")}

    def backup_state(self) -> dict:
        """What a backup keeps beyond the calibration record: every CAL_MAG* parameter (`restore` puts back each
        one that differs). magcal changes no stream setting that PX4 saves."""
        return {"compass_params": self.compass_parameters()}


def problems(soft) -> list[str]:
    """Why PX4 could not hold `soft`: its S is symmetric (XSCALE.. on the diagonal, XODIAG.. off it) and must be
    positive definite to be a correction at all."""
    soft = np.asarray(soft, float)
    out = []
    if not np.allclose(soft, soft.T, rtol=0, atol=1e-6 * max(1.0, float(np.abs(soft).max()))):
        out.append("its soft-iron matrix is not symmetric, and PX4 holds only a symmetric one "
                   "(CAL_MAGn_xSCALE / xODIAG)")
    elif np.any(np.linalg.eigvalsh(0.5 * (soft + soft.T)) <= 0):
        out.append("its soft-iron matrix is not positive definite")
    return out
