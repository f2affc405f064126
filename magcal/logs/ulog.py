"""PX4 ULog files (.ulg) as recordings, read with pyulog.

What each PX4 version logs (PX4-Autopilot msg/*.msg and src/modules/sensors, src/lib/sensor_calibration):
- sensor_combined: the primary IMU, calibrated and in the body frame FRD: gyro_rad (rad/s) at `timestamp`,
  accelerometer_m_s2 (m/s²) at timestamp + accelerometer_timestamp_relative (INT32_MAX: no sample). PX4 up to
  1.8 also carried the primary magnetometer there: magnetometer_ga (gauss, calibrated, body frame) at
  timestamp + magnetometer_timestamp_relative, repeated on the rows between its readings.
- vehicle_magnetometer (1.9 and later; one instance per magnetometer, with device_id, from 1.12): magnetometer_ga,
  calibrated, body frame, gauss: the CAL_MAGn_* correction of devices/mavlink/px4_compass.py applied.
- sensor_mag: the driver's reading, gauss. Raw in the sensor frame from 1.11 (the calibration moved out of the
  drivers into the sensors module); before that, the driver had applied the calibration.
The magnetometer is therefore taken from vehicle_magnetometer, else sensor_combined's magnetometer_ga (both
calibrated the same way in every version that has them: the correction is undone with the CAL_MAGn_* parameters
in force), else sensor_mag, raw only when it has no x_raw field (1.11 and later), and turned into the body frame by
the slot's rotation.

The calibration slot n of a magnetometer is the one whose CAL_MAGn_ID is the sensor's device_id; a topic without
a device_id (PX4 before 1.12) is the primary magnetometer, CAL_MAG_PRIME. Its rotation is CAL_MAGn_ROT, or the
board's SENS_BOARD_ROT for an internal compass (ROT -1). --compass N (from 1) is instance N-1 of the topic (PX4's
multi-instance index, 0-based).

Assumption: the CAL_MAGn_* values in the log are the ones the vehicle applied (PX4 logs every parameter at start
and each change after); the values in force at the end of the log are its `current` calibration.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np

from devices.mavlink import px4_compass
from magcal.calibration import Calibration, CalibrationError
from magcal.errors import RecordingError, UsageError
from magcal.logs.merge import merge_streams

GAUSS_UT = 100.0
INVALID_RELATIVE = 2147483647  # PX4's sensor_combined RELATIVE_TIMESTAMP_INVALID
MAG_TOPICS = ("vehicle_magnetometer", "sensor_mag")
OTHER_TOPICS = ("sensor_combined", "vehicle_attitude", "battery_status", "actuator_controls_0",
                "vehicle_thrust_setpoint", "vehicle_gps_position", "sensor_gps")
TOPICS = list(MAG_TOPICS + OTHER_TOPICS)


def read_ulog(path, compass: int = 1):
    """A PX4 ULog as a recording's fields (magcal.logs.merge), with its CAL_MAG calibration as `current`."""
    path = Path(path)
    log = _open(path, TOPICS)
    topics = {(d.name, d.multi_id): d.data for d in log.data_list}
    params, changes = dict(log.initial_parameters), sorted(log.changed_parameters)
    final = dict(params)
    final.update({name: value for _, name, value in changes})

    combined = topics.get(("sensor_combined", 0))
    if combined is None or len(combined["timestamp"]) == 0:
        raise RecordingError(path, None, f"has no sensor_combined messages (PX4's IMU stream), so no IMU data; "
                                         f"it holds {_topic_list(path)}")
    missing = [f for f in ("gyro_rad[0]", "accelerometer_m_s2[0]") if f not in combined]
    if missing:
        fields = ", ".join(sorted({name.split("[")[0] for name in combined}))
        raise RecordingError(path, None, f"has a sensor_combined topic without {' or '.join(f[:-3] for f in missing)} "
                                         f"(a PX4 version magcal does not know); its fields are {fields}")
    imu_t = combined["timestamp"].astype(np.int64)
    gyro = _vector(combined, "gyro_rad")
    accel = _vector(combined, "accelerometer_m_s2")
    valid = combined.get("accelerometer_timestamp_relative", np.zeros(len(imu_t))) != INVALID_RELATIVE
    imu_t, gyro, accel = imu_t[valid], gyro[valid], accel[valid]

    source, mag_t, field_ga, device_id, n_compasses, raw = _magnetometer(path, topics, compass)
    if len(mag_t) == 0:
        raise RecordingError(path, None, f"has a {source} topic but no magnetometer readings in it")
    order = np.argsort(mag_t, kind="stable")
    mag_t, field_ga = mag_t[order], field_ga[order]
    slot = _slot(final, device_id)
    rotation = _rotation(path, final, slot)
    if raw:
        mag_body_ga = field_ga @ rotation.T
    else:
        mag_body_ga = np.empty_like(field_ga)
        power = _compensation_power(final, topics, mag_t)
        for start, end, values in _param_epochs(params, changes, mag_t):
            rows = slice(start, end)
            offset, scale, comp = px4_compass.correction_of(values, slot)
            sensor = px4_compass.undo(field_ga[rows], offset, scale, rotation, power[rows], comp)
            mag_body_ga[rows] = sensor @ rotation.T
    metadata = {"log": "px4-ulog", "log_file": path.name, "compass": str(compass), "mag_topic": source,
                "mag_calibration_slot": str(slot), "mag_device_id": str(device_id or ""),
                "compasses": str(n_compasses), "imus": str(_count(topics, "sensor_accel") or 1),
                "px4_version": _version(log)}
    metadata.update(_gps(topics))
    mag = mag_body_ga * GAUSS_UT
    fields = merge_streams(imu_t, accel, gyro, mag_t, mag, 1e-6, metadata, source=str(path),
                           extra=_extra_streams(topics))
    fields["current"] = _current(path, final, slot, rotation, compass)
    return fields


class _Runaway(Exception):
    """pyulog read far more than the file holds: it is going round in circles (see _BoundedFile)."""


class _BoundedFile:
    """A read-only file for pyulog that stops it once it has read READ_BUDGET times the file's size.

    pyulog (1.x) recovers from a damaged message by seeking back over it and advancing one byte; where the damage
    is a length running past the end of the file, that seek goes back further than it read, and it loops forever.
    A sound parse reads each byte about once, so a budget of several times the size is only spent by such a loop;
    the exception is not one pyulog catches, so it ends the parse."""

    READ_BUDGET = 4

    def __init__(self, path: Path):
        self._file = open(path, "rb")  # noqa: SIM115 (closed by _open once pyulog is done)
        self._budget = self.READ_BUDGET * max(path.stat().st_size, 1) + 65536
        self._read = 0

    def read(self, size=-1):
        data = self._file.read(size)
        self._read += len(data) + 1
        if self._read > self._budget:
            raise _Runaway()
        return data

    def seek(self, offset, whence=0):
        return self._file.seek(offset, whence)

    def tell(self):
        return self._file.tell()

    def close(self):
        self._file.close()


def _open(path: Path, topics):
    try:
        from pyulog import ULog  # the optional `drones` extra: imported only to read such a log
    except ImportError:
        raise UsageError(f"Reading the PX4 log {path} needs pyulog; install it with "
                         "`pip install 'magcal-board[drones]'`.") from None
    if not path.exists():
        raise RecordingError(path, None, "no such file; check the path")
    handle = _BoundedFile(path)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # pyulog prints its warnings
            return ULog(handle, message_name_filter_list=topics)
    except _Runaway:
        raise RecordingError(path, None, "cannot be read as a PX4 ULog: it is damaged (a message runs past the end "
                                         "of the file)") from None
    except Exception as exc:  # pyulog raises struct, index and its own errors on a damaged file
        raise RecordingError(path, None, f"cannot be read as a PX4 ULog ({type(exc).__name__}: {exc})") from None
    finally:
        handle.close()


def _topic_list(path: Path) -> str:
    """The topics a log holds, for a refusal (read again without a filter: only on this error path)."""
    names = sorted({d.name for d in _open(path, None).data_list})
    return ("the topics " + ", ".join(names[:20]) + (" ..." if len(names) > 20 else "")) if names else "no data"


def _vector(data, name) -> np.ndarray:
    return np.column_stack([np.asarray(data[f"{name}[{i}]"], float) for i in range(3)])


def _count(topics, name) -> int:
    return sum(1 for (topic, _) in topics if topic == name)


def _magnetometer(path, topics, compass: int):
    """(topic, times µs, field gauss, device_id or None, number of magnetometers, raw?) of compass `compass`."""
    instance = compass - 1
    for name in MAG_TOPICS:
        count = _count(topics, name)
        if not count:
            continue
        data = topics.get((name, instance))
        if data is None:
            raise RecordingError(path, None, f"has {count} {name} instance(s), so no compass {compass}; pick "
                                             f"--compass 1..{count} (PX4 instance {instance} does not exist)")
        times = np.asarray(data.get("timestamp_sample", data["timestamp"]), np.int64)
        if name == "vehicle_magnetometer":
            field, raw = _vector(data, "magnetometer_ga"), False
        else:
            field = np.column_stack([np.asarray(data[a], float) for a in "xyz"])
            raw = "x_raw" not in data  # before 1.11 the driver applied the calibration (and logged x_raw)
        device = int(data["device_id"][-1]) if "device_id" in data else None
        return name, times, field, device, count, raw
    combined = topics[("sensor_combined", 0)]
    if "magnetometer_ga[0]" in combined:
        if compass != 1:
            raise RecordingError(path, None, f"logs one magnetometer (in sensor_combined, PX4 1.8 and older), so "
                                             f"no compass {compass}; leave --compass out")
        relative = combined["magnetometer_timestamp_relative"].astype(np.int64)
        stamps = combined["timestamp"].astype(np.int64) + relative
        valid = combined["magnetometer_timestamp_relative"] != INVALID_RELATIVE
        field = _vector(combined, "magnetometer_ga")
        # Each reading repeats on the rows until the next: keep its first row only. A new time with a bit-identical
        # field is the old reading republished (a noisy sensor never repeats all three floats), not a new one.
        stamps, field = stamps[valid], field[valid]
        first = np.append(True, (np.diff(stamps) != 0) & (np.diff(field, axis=0) != 0).any(axis=1))[:len(stamps)]
        return "sensor_combined", stamps[first], field[first], None, 1, False
    raise RecordingError(path, None, "has no vehicle_magnetometer or sensor_mag topic and no magnetometer in "
                                     f"sensor_combined; it holds {_topic_list(path)}")


def _slot(params, device_id) -> int:
    """The CAL_MAGn slot whose ID is `device_id` (or CAL_MAG_PRIME's when the topic has no device_id); 0 if none."""
    wanted = device_id if device_id is not None else params.get("CAL_MAG_PRIME")
    for slot in range(4):
        if wanted and params.get(px4_compass.param_name(slot, "ID")) == wanted:
            return slot
    return 0


def _rotation(path, params, slot) -> np.ndarray:
    value = int(params.get(px4_compass.param_name(slot, "ROT"), -1))
    if value < 0:
        value = int(params.get("SENS_BOARD_ROT", 0))
    try:
        return rotation_matrix(value)
    except KeyError:
        raise RecordingError(path, None, f"has magnetometer rotation {value} (CAL_MAG{slot}_ROT or SENS_BOARD_ROT), "
                                         f"which magcal does not know; it knows 0..{len(ROTATIONS) - 1}") from None


# PX4's src/lib/conversion/rotation.h rot_lookup: (roll, pitch, yaw) degrees of each Rotation enum value, the same
# numbering as ArduPilot's AP_Math/rotations.h for these entries.
ROTATIONS = ((0, 0, 0), (0, 0, 45), (0, 0, 90), (0, 0, 135), (0, 0, 180), (0, 0, 225), (0, 0, 270), (0, 0, 315),
             (180, 0, 0), (180, 0, 45), (180, 0, 90), (180, 0, 135), (0, 180, 0), (180, 0, 225), (180, 0, 270),
             (180, 0, 315), (90, 0, 0), (90, 0, 45), (90, 0, 90), (90, 0, 135), (270, 0, 0), (270, 0, 45),
             (270, 0, 90), (270, 0, 135), (0, 90, 0), (0, 270, 0))


def rotation_matrix(value: int) -> np.ndarray:
    """The sensor -> body matrix of a PX4 Rotation value: Dcm of Euler (roll, pitch, yaw), R = Rz · Ry · Rx."""
    if not 0 <= value < len(ROTATIONS):
        raise KeyError(value)
    roll, pitch, yaw = (math.radians(a) for a in ROTATIONS[value])
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return np.round(rz @ ry @ rx, 12)


def _param_epochs(initial, changes, times):
    """(start row, end row, parameters) for each stretch of `times` between parameter changes."""
    values = dict(initial)
    bounds = [(0, values)]
    for stamp, name, value in changes:
        if values.get(name) != value:
            values = {**values, name: value}
            bounds.append((int(np.searchsorted(times, stamp, side="left")), values))
    out = []
    for (start, vals), (end, _) in zip(bounds, bounds[1:] + [(len(times), None)]):
        if end > start:
            out.append((start, end, vals))
    return out or [(0, len(times), dict(initial))]


def _compensation_power(params, topics, mag_t) -> np.ndarray:
    """The per-reading `power` of CAL_MAG_COMP_TYP (throttle 0..1, or a battery's current in kA); 0 when off."""
    kind = int(params.get("CAL_MAG_COMP_TYP", 0))
    power = np.zeros(len(mag_t))
    stream = None
    if kind == 1:
        stream = _throttle(topics)
    elif kind in (2, 3):
        battery = topics.get(("battery_status", kind - 2))
        if battery is not None:
            stream = (battery["timestamp"].astype(np.int64), np.asarray(battery["current_a"], float) / 1000.0)
    if stream is not None and len(stream[0]):
        index = np.clip(np.searchsorted(stream[0], mag_t, side="right") - 1, 0, len(stream[0]) - 1)
        power = np.nan_to_num(stream[1][index])
    return power


def _throttle(topics):
    controls = topics.get(("actuator_controls_0", 0))
    if controls is not None and "control[3]" in controls:
        return controls["timestamp"].astype(np.int64), np.asarray(controls["control[3]"], float)
    thrust = topics.get(("vehicle_thrust_setpoint", 0))
    if thrust is not None and "xyz[2]" in thrust:  # multicopter thrust is along -z, 0..-1
        return thrust["timestamp"].astype(np.int64), -np.asarray(thrust["xyz[2]"], float)
    return None


def _extra_streams(topics) -> dict:
    """The autopilot's attitude (vehicle_attitude q, body to NED, w x y z: ZYX Euler angles in degrees), battery
    current and throttle, as (ticks µs, values)."""
    extra = {}
    attitude = topics.get(("vehicle_attitude", 0))
    if attitude is not None and "q[0]" in attitude:
        w, x, y, z = (np.asarray(attitude[f"q[{i}]"], float) for i in range(4))
        t = attitude["timestamp"].astype(np.int64)
        extra["ref_roll"] = (t, np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))))
        extra["ref_pitch"] = (t, np.degrees(np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))))
        extra["ref_yaw"] = (t, np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))) % 360.0)
    battery = topics.get(("battery_status", 0))
    if battery is not None and "current_a" in battery:
        current = np.asarray(battery["current_a"], float)
        current[current < 0] = np.nan  # PX4 logs -1 for "unknown"
        extra["batt_current"] = (battery["timestamp"].astype(np.int64), current)
    throttle = _throttle(topics)
    if throttle is not None:
        extra["throttle"] = throttle
    return extra


def _gps(topics) -> dict:
    """Median position of the 3-D fixes (vehicle_gps_position, or sensor_gps in PX4 1.14+)."""
    for name in ("vehicle_gps_position", "sensor_gps"):
        gps = topics.get((name, 0))
        if gps is None or "fix_type" not in gps:
            continue
        fixed = np.asarray(gps["fix_type"]) >= 3
        if not fixed.any():
            continue
        if "latitude_deg" in gps:
            lat, lon = np.asarray(gps["latitude_deg"], float), np.asarray(gps["longitude_deg"], float)
            alt = np.asarray(gps.get("altitude_msl_m", np.full(len(lat), np.nan)), float)
        else:
            lat, lon = np.asarray(gps["lat"], float) / 1e7, np.asarray(gps["lon"], float) / 1e7
            alt = np.asarray(gps["alt"], float) / 1000.0
        return {"gps_lat": f"{np.median(lat[fixed]):.7f}", "gps_lon": f"{np.median(lon[fixed]):.7f}",
                "gps_alt_m": f"{np.median(alt[fixed]):.1f}"}
    return {}


def _version(log) -> str:
    try:
        return log.get_version_info_str() or log.msg_info_dict.get("ver_sw", "")
    except Exception:  # pyulog's version decoding needs ver_sw_release, absent from old logs
        return str(log.msg_info_dict.get("ver_sw", ""))


def _current(path, params, slot, rotation, compass) -> Calibration:
    """The calibration in force, in magcal's body-frame form; identity when the slot was never calibrated."""
    names = [n for n in params if n.startswith(f"CAL_MAG{slot}_")]
    device = {"autopilot": "px4", "compass": compass,
              "params": {n: params[n] for n in sorted(names + ["CAL_MAG_COMP_TYP", "SENS_BOARD_ROT"])
                         if n in params}}
    if not names or not params.get(px4_compass.param_name(slot, "ID")):
        cal = Calibration.identity()
        cal.device = device
        return cal
    hard, soft = px4_compass.as_hard_soft(params, slot, rotation)
    try:
        return Calibration(hard_iron=hard, soft_iron=soft, deviation=np.zeros(5), heading_mode="tilt",
                           field_uT=math.nan, dip_deg=math.nan, method="flown", device=device)
    except CalibrationError as exc:
        raise RecordingError(path, None, f"has CAL_MAG{slot}_* parameters that make no usable calibration "
                                         f"({exc})") from None
