"""MAVLink telemetry logs (.tlog, what MAVProxy, Mission Planner and QGroundControl record) as recordings, read
with pymavlink's mavlogfile: each record is an 8-byte big-endian µs timestamp (the ground station's clock) and one
MAVLink frame.

Facts (MAVLink common.xml; ArduPilot libraries/GCS_MAVLink/GCS_Common.cpp send_raw_imu / send_scaled_imu; PX4
src/modules/mavlink/streams/HIGHRES_IMU.hpp, SCALED_IMU.hpp):
- RAW_IMU (ArduPilot: IMU 1 and compass 1), SCALED_IMU2, SCALED_IMU3 (IMU and compass 2 and 3): xacc in mG
  (ArduPilot sends accel * 1000 / GRAVITY_MSS), xgyro in mrad/s, xmag in mgauss. ArduPilot's RAW_IMU is identical
  to SCALED_IMU. The field is the compass's corrected one (Compass::get_field: offsets, diagonals, off-diagonals
  and motor compensation applied), so it is undone with the COMPASS_* parameters, as for DataFlash logs.
- HIGHRES_IMU (PX4): SI units (m/s², rad/s, gauss), body frame; fields_updated says which of them are new in this
  message (bits 0-2 accelerometer, 3-5 gyro, 6-8 magnetometer). The field is PX4's calibrated one
  (vehicle_magnetometer), undone with CAL_MAGn_* as for ULog.
- Time: RAW_IMU and HIGHRES_IMU carry time_usec, SCALED_IMU2/3 and ATTITUDE time_boot_ms: the autopilot's own
  clock, which every stream shares. Messages without one (SYS_STATUS, VFR_HUD) get the ground station's time
  moved onto the autopilot's by the median offset between the two clocks on the IMU messages.
- PARAM_VALUE: param_value is a float. ArduPilot casts integer parameters to float; PX4 puts an integer's four
  bytes into the float's bytes (MAV_PARAM_TYPE INT32 etc.), so those are decoded bytewise.
- A message seen twice (relayed over two links, or re-sent) has the same time and is kept once.
"""

from __future__ import annotations

import contextlib
import io
import math
import struct
from pathlib import Path

import numpy as np

from devices.mavlink import compass as ardupilot
from devices.mavlink import px4_compass
from magcal.calibration import Calibration, CalibrationError
from magcal.errors import RecordingError, UsageError
from magcal.logs.merge import merge_streams
from magcal.logs.ulog import _current as px4_current
from magcal.logs.ulog import _rotation as px4_rotation
from magcal.logs.ulog import _slot as px4_slot

AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4, AUTOPILOT_INVALID = 3, 12, 8  # MAV_AUTOPILOT
MAV_TYPE_GCS = 6
G = 9.80665  # ArduPilot's GRAVITY_MSS
# MAV_PARAM_TYPE values of integers, with the struct code of their bytes (PX4's bytewise encoding).
INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
SCALED = {1: "RAW_IMU", 2: "SCALED_IMU2", 3: "SCALED_IMU3"}
WANTED = ["HEARTBEAT", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU", "ATTITUDE",
          "PARAM_VALUE", "SENSOR_OFFSETS", "SYS_STATUS", "VFR_HUD", "GPS_RAW_INT"]
MAG_UPDATED = 0b111 << 6


def read_tlog(path, compass: int = 1):
    """A MAVLink telemetry log as a recording's fields (magcal.logs.merge): the IMU and compass `compass` (1-3:
    RAW_IMU or HIGHRES_IMU, SCALED_IMU2, SCALED_IMU3), with the calibration the PARAM_VALUE rows state."""
    path = Path(path)
    messages = _read(path)
    autopilot, system = _vehicle(messages)
    imu_name, rows = _imu_rows(path, messages, compass, autopilot, system)
    ticks = np.array([r[0] for r in rows], dtype=np.int64)
    values = np.array([r[1] for r in rows], dtype=float)
    mag_new = np.array([r[2] for r in rows], dtype=bool)
    ground_us = np.array([r[3] for r in rows], dtype=float)
    session = _longest_session(ticks)
    if session.sum() < len(ticks):
        metadata_sessions = {"boot_sessions": str(len(np.flatnonzero(np.diff(ticks) < -REBOOT_STEP_US)) + 1),
                             "boot_session_rows_kept": str(int(session.sum()))}
        ticks, values, mag_new, ground_us = ticks[session], values[session], mag_new[session], ground_us[session]
    else:
        metadata_sessions = {}
    offset_us = float(np.median(ground_us - ticks))  # ground station clock minus autopilot clock
    order = np.argsort(ticks, kind="stable")
    ticks, values, mag_new = ticks[order], values[order], mag_new[order]

    params, param_times = _params(messages, autopilot, system, offset_us)
    field = values[:, 6:9]
    metadata = {"log": "mavlink-tlog", "log_file": path.name, "compass": str(compass), "imu_message": imu_name,
                "autopilot": {AUTOPILOT_ARDUPILOT: "ardupilot", AUTOPILOT_PX4: "px4"}.get(autopilot, "unknown"),
                "system_id": str(system), "compasses": str(_count_compasses(messages, system)),
                "imus": str(_count_compasses(messages, system))}
    metadata.update(_gps(messages, system))
    metadata.update(metadata_sessions)
    mag_ticks, field = ticks[mag_new], field[mag_new]
    extra = _extra_streams(messages, system, offset_us)
    if autopilot == AUTOPILOT_PX4:
        raw, current = _undo_px4(path, field, mag_ticks, params, param_times, compass)
    else:
        raw, current = _undo_ardupilot(path, field, mag_ticks, params, messages, system, compass, metadata, extra)
    fields = merge_streams(ticks, values[:, 0:3], values[:, 3:6], mag_ticks, raw, 1e-6, metadata,
                           source=str(path), extra=extra)
    fields["current"] = current
    return fields


# The autopilot's clock counts from its boot; a jump back by more than this is a reboot (a new session on the same
# clock), not the jitter of a relayed or re-sent message (a second or so).
REBOOT_STEP_US = 5_000_000


def _longest_session(ticks) -> np.ndarray:
    """Mask of the rows of the boot session with the most rows (sessions split where the clock jumps back by more
    than REBOOT_STEP_US): two boots' times overlap, so they cannot be sorted into one."""
    breaks = np.flatnonzero(np.diff(ticks) < -REBOOT_STEP_US) + 1
    if not len(breaks):
        return np.ones(len(ticks), bool)
    bounds = np.concatenate([[0], breaks, [len(ticks)]])
    longest = int(np.argmax(np.diff(bounds)))
    mask = np.zeros(len(ticks), bool)
    mask[bounds[longest]:bounds[longest + 1]] = True
    return mask


def _plausible_us(value) -> bool:
    """A time in µs that a clock can hold (a garbled one can be anything up to 2**64, or NaN)."""
    return 0 <= value < 2 ** 62


def _read(path: Path) -> list:
    """Every wanted message, with its ground-station time (µs) as `_timestamp_us`."""
    try:
        from pymavlink import mavutil  # the optional `drones` extra: imported only to read such a log
    except ImportError:
        raise UsageError(f"Reading the telemetry log {path} needs pymavlink; install it with "
                         "`pip install 'magcal-board[drones]'`.") from None
    if not path.exists():
        raise RecordingError(path, None, "no such file; check the path")
    out = []
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            # mavlogfile, not mavlink_connection: the latter picks a reader by file name (.bin -> DataFlash).
            log = mavutil.mavlogfile(str(path), robust_parsing=True)
            while True:
                msg = log.recv_match(type=WANTED)
                if msg is None:
                    break
                if _plausible_us(getattr(msg, "_timestamp", 0.0) * 1e6):  # a garbled record time is skipped
                    out.append(msg)
    except Exception as exc:  # pymavlink raises struct and its own errors on a damaged file
        if not out:
            raise RecordingError(path, None, f"cannot be read as a MAVLink telemetry log ({exc})") from None
        # A damaged tail: keep what was read before it.
    return out


def _vehicle(messages):
    """(autopilot, system id) of the vehicle: the system whose HEARTBEATs name a real autopilot, not a GCS."""
    votes = {}
    for msg in messages:
        if msg.get_type() == "HEARTBEAT" and msg.type != MAV_TYPE_GCS and msg.autopilot != AUTOPILOT_INVALID:
            key = (msg.autopilot, msg.get_srcSystem())
            votes[key] = votes.get(key, 0) + 1
    if votes:
        return max(votes, key=votes.get)
    systems = [m.get_srcSystem() for m in messages if m.get_type() in SCALED.values() or
               m.get_type() == "HIGHRES_IMU"]
    return None, (max(set(systems), key=systems.count) if systems else None)


def _imu_rows(path, messages, compass, autopilot, system):
    """(message name, rows of (autopilot µs, [acc, gyro, mag] SI/mG, mag new?, ground µs)) of compass `compass`."""
    names = [SCALED[compass]]
    if compass == 1:
        names = ["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"] if autopilot == AUTOPILOT_PX4 else \
            ["RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"]
    counts = {}
    for msg in messages:
        if msg.get_srcSystem() == system or system is None:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    name = next((n for n in names if counts.get(n)), None)
    if name is None:
        have = [n for n in ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU") if counts.get(n)]
        if have:
            raise RecordingError(path, None, f"has no {' or '.join(names)} messages, so no IMU {compass}; it has "
                                             f"{', '.join(have)} (pick its compass with --compass)")
        raise RecordingError(path, None, "has no IMU messages (RAW_IMU, SCALED_IMU2/3 or HIGHRES_IMU); the ground "
                                         "station did not record the vehicle's sensor stream (ArduPilot: set "
                                         "SRn_RAW_SENS, PX4: enable HIGHRES_IMU)")
    rows = []
    for msg in messages:
        if msg.get_type() != name or (system is not None and msg.get_srcSystem() != system):
            continue
        ground = getattr(msg, "_timestamp", 0.0) * 1e6
        if name == "HIGHRES_IMU":
            updated = msg.fields_updated
            values = [msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro,
                      msg.xmag * 1000.0, msg.ymag * 1000.0, msg.zmag * 1000.0]  # gauss -> mG like the others
            if _plausible_us(msg.time_usec):
                rows.append((int(msg.time_usec), values, bool(updated & MAG_UPDATED) or updated == 0, ground))
            continue
        stamp = int(msg.time_usec) if hasattr(msg, "time_usec") else int(msg.time_boot_ms) * 1000
        if not _plausible_us(stamp):
            continue
        acc = [msg.xacc * G / 1000.0, msg.yacc * G / 1000.0, msg.zacc * G / 1000.0]
        gyro = [msg.xgyro / 1000.0, msg.ygyro / 1000.0, msg.zgyro / 1000.0]
        rows.append((stamp, acc + gyro + [msg.xmag, msg.ymag, msg.zmag], True, ground))
    return name, rows


def _decode_param(msg, autopilot) -> float:
    value = float(msg.param_value)
    code = INT_TYPES.get(int(msg.param_type))
    if autopilot == AUTOPILOT_PX4 and code:
        (value,) = struct.unpack(code, struct.pack("<f", value)[:struct.calcsize(code)])
    return value


def _params(messages, autopilot, system, offset_us):
    """(parameter values in order of arrival, their autopilot times µs): each PARAM_VALUE as one change."""
    changes = []
    for msg in messages:
        if msg.get_type() == "PARAM_VALUE" and (system is None or msg.get_srcSystem() == system):
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else str(msg.param_id)
            changes.append((getattr(msg, "_timestamp", 0.0) * 1e6 - offset_us, name, _decode_param(msg, autopilot)))
    return changes, [c[0] for c in changes]


def _epochs(changes, times):
    """(rows, parameters in force) for each stretch of sorted `times` between parameter changes, and the values in
    force at the end. A parameter's first value is taken as in force from the start (ground stations download the
    parameters some time after they connect, and the vehicle had them before); only a later different value starts
    a new stretch."""
    changes = sorted(changes, key=lambda c: c[0])
    values = {}
    for _, name, value in changes:
        values.setdefault(name, value)
    out, start, seen = [], 0, set()
    for stamp, name, value in changes:
        if name not in seen:
            seen.add(name)
            continue
        if values[name] == value:
            continue
        row = int(np.searchsorted(times, stamp, side="left"))
        if row > start:
            out.append((slice(start, row), dict(values)))
            start = row
        values[name] = value
    out.append((slice(start, len(times)), dict(values)))
    return out, values


def _motor_offsets(values: dict, compass: int, times, extra: dict, metadata: dict) -> np.ndarray:
    """The compass-motor compensation ArduPilot added to each reading (AP_Compass_Backend::correct_field:
    COMPASS_MOT * throttle (0..1) when COMPASS_MOTCT is 1, * battery current (A) when 2; none at zero): rebuilt
    from the log's VFR_HUD throttle or SYS_STATUS current at each reading, as near as their lower rate allows."""
    kind = int(values.get("COMPASS_MOTCT", 0))
    mot = np.array([float(values.get(ardupilot.param_name("MOT", compass, a), 0.0)) for a in "XYZ"])
    if kind not in (1, 2) or not mot.any():
        return np.zeros((len(times), 3))
    name = "throttle" if kind == 1 else "batt_current"
    if name not in extra:
        metadata["motor_compensation"] = f"COMPASS_MOTCT={kind} but no {name} in the log: not undone"
        return np.zeros((len(times), 3))
    ticks, power = extra[name]
    order = np.argsort(ticks, kind="stable")
    ticks, power = np.asarray(ticks)[order], np.asarray(power, float)[order]
    index = np.clip(np.searchsorted(ticks, times, side="right") - 1, 0, len(ticks) - 1)
    metadata["motor_compensation"] = f"undone from the log's {name} (COMPASS_MOTCT={kind})"
    return np.nan_to_num(power[index])[:, None] * mot


def _undo_ardupilot(path, field_mG, times, changes, messages, system, compass, metadata, extra):
    """ArduPilot's corrected field -> raw µT, with the COMPASS_* in force (SENSOR_OFFSETS' offsets for compass 1 if
    the log has no PARAM_VALUE rows for them)."""
    epochs, final = _epochs([c for c in changes if c[1].startswith("COMPASS_")], times)
    have = ardupilot.param_name("OFS", compass, "X") in final
    if not have and compass == 1:
        offsets = [m for m in messages if m.get_type() == "SENSOR_OFFSETS" and m.get_srcSystem() == system]
        if offsets:
            last = offsets[-1]
            final = {ardupilot.param_name("OFS", 1, a): float(getattr(last, f"mag_ofs_{a.lower()}")) for a in "XYZ"}
            epochs = [(slice(0, len(times)), final)]
            have = True
            metadata["calibration_source"] = "SENSOR_OFFSETS (offsets only, whole milligauss)"
    if not have:
        metadata["calibration_source"] = "none in the log (no PARAM_VALUE COMPASS_* rows)"
        metadata["mag_columns"] = "the autopilot's corrected field: its calibration is unknown"
        return field_mG / ardupilot.MILLIGAUSS_PER_UT, None
    metadata.setdefault("calibration_source", "PARAM_VALUE")
    raw = np.empty_like(field_mG)
    for rows, values in epochs:
        ofs, matrix, scale = ardupilot.correction_of(values, compass)
        motor = _motor_offsets(values, compass, times[rows], extra, metadata)
        raw[rows] = ardupilot.undo(field_mG[rows], ofs, matrix, scale, motor)
    hard, soft = ardupilot.as_hard_soft(final, compass)
    names = [n for n in final if n.startswith("COMPASS_")]
    device = {"autopilot": "ardupilot", "compass": compass, "params": {n: final[n] for n in sorted(names)}}
    try:
        current = Calibration(hard_iron=hard, soft_iron=soft, deviation=np.zeros(5), heading_mode="tilt",
                              field_uT=math.nan, dip_deg=math.nan, method="flown", device=device)
    except CalibrationError as exc:
        raise RecordingError(path, None, f"has COMPASS_* parameters that make no usable calibration ({exc})") from None
    return raw / ardupilot.MILLIGAUSS_PER_UT, current


def _undo_px4(path, field_mG, times, changes, _, compass):
    epochs, final = _epochs(changes, times)
    field_ga = field_mG / 1000.0
    slot = px4_slot(final, None)
    rotation = px4_rotation(path, final, slot)
    raw = np.empty_like(field_ga)
    for rows, values in epochs:
        offset, scale, _comp = px4_compass.correction_of(values, slot)
        raw[rows] = px4_compass.undo(field_ga[rows], offset, scale, rotation) @ rotation.T
    return raw * 100.0, px4_current(path, final, slot, rotation, compass)


def _count_compasses(messages, system) -> int:
    seen = {m.get_type() for m in messages if m.get_srcSystem() == system}
    return max(1 if seen & {"RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"} else 0,
               *(n for n, name in SCALED.items() if name in seen), 0)


def _extra_streams(messages, system, offset_us) -> dict:
    attitude, current, throttle = [], [], []
    for msg in messages:
        if msg.get_srcSystem() != system:
            continue
        kind = msg.get_type()
        if kind == "ATTITUDE":
            attitude.append((int(msg.time_boot_ms) * 1000, math.degrees(msg.roll), math.degrees(msg.pitch),
                             math.degrees(msg.yaw) % 360.0))
        elif kind == "SYS_STATUS" and msg.current_battery >= 0:  # -1: not measured
            current.append((int(msg._timestamp * 1e6 - offset_us), msg.current_battery / 100.0))  # cA -> A
        elif kind == "VFR_HUD":
            throttle.append((int(msg._timestamp * 1e6 - offset_us), msg.throttle / 100.0))  # percent
    extra = {}
    if attitude:
        a = np.array(attitude)
        ticks = a[:, 0].astype(np.int64)
        extra.update(ref_roll=(ticks, a[:, 1]), ref_pitch=(ticks, a[:, 2]), ref_yaw=(ticks, a[:, 3]))
    for name, rows in (("batt_current", current), ("throttle", throttle)):
        if rows:
            extra[name] = (np.array([r[0] for r in rows], np.int64), np.array([r[1] for r in rows]))
    return extra


def _gps(messages, system) -> dict:
    fixes = [m for m in messages if m.get_type() == "GPS_RAW_INT" and m.get_srcSystem() == system
             and m.fix_type >= 3]
    if not fixes:
        return {}
    return {"gps_lat": f"{np.median([m.lat for m in fixes]) / 1e7:.7f}",
            "gps_lon": f"{np.median([m.lon for m in fixes]) / 1e7:.7f}",
            "gps_alt_m": f"{np.median([m.alt for m in fixes]) / 1000.0:.1f}"}
