"""Write MAVLink telemetry logs (.tlog) as a ground station records them, with pymavlink's own message classes.

The file layout is MAVProxy's and Mission Planner's: for each message, the ground station's receive time as an
8-byte big-endian count of µs since 1970, then the MAVLink frame as received (pymavlink's mavlogfile reads it back).
What the vehicle sends follows the autopilots' sources:
- ArduPilot (libraries/GCS_MAVLink/GCS_Common.cpp send_raw_imu / send_scaled_imu): RAW_IMU and SCALED_IMU2 carry
  accel * 1000 / GRAVITY_MSS (mG), gyro * 1000 (mrad/s) and the compass's corrected field in mG
  (AP_Compass_Backend::correct_field, devices/mavlink/compass.py); PARAM_VALUE carries every parameter as a float,
  integers cast (AP_Param::cast_to_float), with the MAV_PARAM_TYPE of its storage.
- PX4 (src/modules/mavlink/streams/HIGHRES_IMU.hpp, mavlink_parameters.cpp): HIGHRES_IMU in SI units and gauss,
  the calibrated body-frame field, fields_updated marking what is new; integer parameters have their four bytes
  copied into the float (MAV_PARAM_TYPE INT32).
"""

from __future__ import annotations

import struct

import numpy as np

from devices.mavlink import compass as ardupilot
from devices.mavlink import px4_compass

GRAVITY_MSS = 9.80665
REAL32, INT8, INT32 = 9, 2, 6  # MAV_PARAM_TYPE
GROUND_EPOCH_US = 1_765_000_000_000_000
THROTTLE = 0.4


def mavlink(version: int = 2, system: int = 1, component: int = 1):
    """A pymavlink MAVLink encoder of the ardupilotmega dialect (a superset of common), v1 or v2 framing."""
    if version == 1:
        from pymavlink.dialects.v10 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    return dialect.MAVLink(None, srcSystem=system, srcComponent=component)


def write_tlog(path, records) -> None:
    """`records`: (ground time µs, frame bytes) in the order received."""
    with open(path, "wb") as out:
        for ground_us, frame in records:
            out.write(struct.pack(">Q", int(ground_us)) + bytes(frame))


def ardupilot_param_frames(mav, params: dict):
    """PARAM_VALUE frames of ArduPilot: an integer parameter (a Python int here) cast to float, with its type."""
    frames = []
    for i, (name, value) in enumerate(sorted(params.items())):
        kind = INT32 if isinstance(value, int) else REAL32
        frames.append(mav.param_value_encode(name.encode(), float(value), kind, len(params), i).pack(mav))
    return frames


def px4_param_frames(mav, params: dict):
    """PARAM_VALUE frames of PX4: an int parameter's bytes go into the float bytewise (MAV_PARAM_TYPE INT32)."""
    frames = []
    for i, (name, value) in enumerate(sorted(params.items())):
        if isinstance(value, int):
            (as_float,) = struct.unpack("<f", struct.pack("<i", value))
            frames.append(mav.param_value_encode(name.encode(), as_float, INT32, len(params), i).pack(mav))
        else:
            frames.append(mav.param_value_encode(name.encode(), float(value), REAL32, len(params), i).pack(mav))
    return frames


def ardupilot_tlog(path, rec, params: dict, *, rate_hz: float | None = None, compass: int = 1, version: int = 2,
                   duplicate: bool = False, boot_us: int = 600_000_000, params_after_s: float = 0.5,
                   step_back_at: int | None = None):
    """A tlog of an ArduPilot vehicle replaying recording `rec` (raw µT field): HEARTBEAT, RAW_IMU (compass 1) or
    SCALED_IMU2 (compass 2) with the field corrected by `params`' COMPASS_* values, ATTITUDE, VFR_HUD, then the
    parameters `params_after_s` after the start (a ground station downloads them once connected). `rate_hz`
    thins the rows to that rate; `duplicate` records every IMU message twice (two links); `step_back_at` makes
    the ground station's log step back in time at that row (a clock change)."""
    mav = mavlink(version)
    ofs, matrix, scale = ardupilot.correction_of(params, compass)
    # COMPASS_MOT * throttle (COMPASS_MOTCT 1) at the constant 40 % throttle the VFR_HUD messages report
    mot = np.array([float(params.get(ardupilot.param_name("MOT", compass, a), 0.0)) for a in "XYZ"])
    motor = mot * THROTTLE if int(params.get("COMPASS_MOTCT", 0)) == 1 else np.zeros(3)
    step = 1 if rate_hz is None else max(1, int(round(rec.rate_hz / rate_hz)))
    rows = np.arange(0, len(rec), step)
    records = []
    last_mag = np.array([np.nan] * 3)
    for n, i in enumerate(rows):
        t_us = boot_us + int(round(rec.t[i] * 1e6))
        ground = GROUND_EPOCH_US + t_us + 3000
        if step_back_at is not None and n >= step_back_at:
            ground -= 10_000_000
        if not np.isnan(rec.mag[i, 0]):
            last_mag = rec.mag[i]
        field = ardupilot.apply(last_mag * ardupilot.MILLIGAUSS_PER_UT, ofs, matrix, scale, motor)
        acc = np.round(rec.accel[i] * 1000 / GRAVITY_MSS).astype(int)
        gyro = np.round(rec.gyro[i] * 1000).astype(int)
        mag = np.round(field).astype(int)
        if n % max(1, int(len(rows) / 20)) == 0:
            records.append((ground, mav.heartbeat_encode(2, 3, 81, 0, 4, 3).pack(mav)))  # quad, ArduPilot
        if compass == 1:
            frame = mav.raw_imu_encode(t_us, *acc, *gyro, *mag).pack(mav)
        else:
            frame = mav.scaled_imu2_encode(t_us // 1000, *acc, *gyro, *mag).pack(mav)
        records.append((ground, frame))
        if duplicate:
            records.append((ground + 700, frame))
        yaw = float(rec.extra["heading_true"][i]) if "heading_true" in rec.extra else 0.0
        records.append((ground + 100, mav.attitude_encode(t_us // 1000, 0.0, 0.0, np.radians(yaw), 0, 0, 0)
                        .pack(mav)))
        records.append((ground + 200, mav.vfr_hud_encode(0, 0, int(yaw) % 360, int(THROTTLE * 100), 0, 0)
                        .pack(mav)))
        if abs(rec.t[i] - params_after_s) < step / rec.rate_hz / 2 + 1e-9:
            records.extend((ground + 300 + k, f) for k, f in enumerate(ardupilot_param_frames(mav, params)))
    write_tlog(path, records)
    return path


def px4_tlog(path, rec, params: dict, *, boot_us: int = 50_000_000, mag_every: int = 2):
    """A tlog of a PX4 vehicle replaying `rec`: HEARTBEAT, HIGHRES_IMU with the field corrected by CAL_MAG0_*
    (new only every `mag_every`-th message, as fields_updated says), and the parameters bytewise-encoded."""
    mav = mavlink(2)
    offset, scale, _ = px4_compass.correction_of(params, 0)
    records = [(GROUND_EPOCH_US, mav.heartbeat_encode(2, 12, 81, 0, 4, 3).pack(mav))]
    records += [(GROUND_EPOCH_US + k, f) for k, f in enumerate(px4_param_frames(mav, params))]
    for i in range(len(rec)):
        t_us = boot_us + int(round(rec.t[i] * 1e6))
        field = px4_compass.apply(rec.mag[i] * px4_compass.GAUSS_PER_UT, offset, scale)[0]
        fresh = i % mag_every == 0
        updated = 0b111111 | (0b111 << 6 if fresh else 0)
        frame = mav.highres_imu_encode(t_us, *rec.accel[i], *rec.gyro[i], *(field if fresh else [0, 0, 0]),
                                       0, 0, 0, 0, updated).pack(mav)
        records.append((GROUND_EPOCH_US + t_us + 1000, frame))
    write_tlog(path, records)
    return path
