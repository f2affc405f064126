"""A synthetic flight as a log reader delivers it (Recording with `current`, ref_* columns, current, metadata),
with exact truth: the tests of the log fit build on it instead of a real log.

The model is ArduPilot's (AP_Compass_Backend::correct_field): the sensor sees the Earth's field in the body frame
through the vehicle's soft and hard iron, plus the motors' field, which grows with the battery current:

    raw = soft^-1 R^T B + hard + motor_uT_per_A * current + noise        (µT, body FRD)

The autopilot's attitude (ref_roll, ref_pitch, ref_yaw, degrees) is the true attitude, its yaw a true heading
(magnetic + declination), logged on the magnetometer rows only (10 Hz), as ATT is.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from devices.mavlink.compass import param_name
from magcal.calibration import Calibration
from magcal.recording import Recording


def flight(seconds=120.0, rate_hz=50.0, mag_every=5, hard_iron=(12.0, -8.0, 20.0), soft_iron=None, field_uT=57.0,
           dip_deg=-66.0, declination_deg=12.0, turns=6.0, wobble_deg=6.0, motor_uT_per_A=(0.0, 0.0, 0.0),
           mag_noise=0.3, seed=0, time_zero_s=83.25, compasses="1", ground_s=10.0) -> Recording:
    """`ground_s` seconds standing still first (as a vehicle does before take-off), then flying `turns` yaw
    turns with `wobble_deg` of roll and pitch."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    flying = np.clip((t - ground_s) / 2.0, 0.0, 1.0)  # a two-second take-off
    yaw_rate = 2 * np.pi * turns / (seconds - ground_s) * (1 + 0.4 * np.sin(2 * np.pi * t / 37.0)) * flying
    yaw = np.cumsum(yaw_rate) / rate_hz + rng.uniform(0, 2 * np.pi)
    roll = np.radians(wobble_deg) * np.sin(2 * np.pi * t / 7.3 + 1.0) * flying
    pitch = np.radians(wobble_deg) * np.sin(2 * np.pi * t / 11.1 + 2.0) * flying
    r = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))
    rates = np.vstack([np.zeros(3), (r[:-1].inv() * r[1:]).as_rotvec() * rate_hz])
    current = 2.0 + (12.0 + 6.0 * np.sin(2 * np.pi * t / 23.0)) * flying
    b_nav = field_uT * np.array([np.cos(np.radians(dip_deg)), 0.0, np.sin(np.radians(dip_deg))])
    soft = np.eye(3) if soft_iron is None else np.asarray(soft_iron, dtype=float)
    body = r.inv().apply(b_nav)
    mag = body @ np.linalg.inv(soft).T + np.asarray(hard_iron) + np.outer(current, motor_uT_per_A)
    mag += rng.normal(0, mag_noise, (n, 3))
    on = (np.arange(n) % mag_every) == 0
    mag[~on] = np.nan
    accel = r.inv().apply([0.0, 0.0, -9.80665]) + rng.normal(0, 0.05, (n, 3))
    gyro = rates + rng.normal(0, 0.002, (n, 3))
    heading = np.degrees(yaw) % 360.0
    ref = lambda a: np.where(on, a, np.nan)  # noqa: E731  (ATT on the magnetometer rows only)
    columns = {"t": t, "ax": accel[:, 0], "ay": accel[:, 1], "az": accel[:, 2], "gx": gyro[:, 0], "gy": gyro[:, 1],
               "gz": gyro[:, 2], "mx": mag[:, 0], "my": mag[:, 1], "mz": mag[:, 2], "heading_true": heading,
               "ref_roll": ref(np.degrees(roll)), "ref_pitch": ref(np.degrees(pitch)),
               "ref_yaw": ref((heading + declination_deg) % 360.0), "batt_current": current,
               "throttle": np.clip(current / 30.0, 0, 1)}
    metadata = {"log": "synthetic-flight", "time_zero_s": f"{time_zero_s:.6f}", "compasses": compasses}
    return Recording.from_columns(columns, metadata, source="<flight>")


def flown(hard_iron, soft_iron=None, compass=1, motct=0, mot=(0.0, 0.0, 0.0)) -> Calibration:
    """The calibration a vehicle flew with, as a reader gives it: method "flown", ArduPilot's parameters."""
    soft = np.eye(3) if soft_iron is None else np.asarray(soft_iron, dtype=float)
    ofs = -10.0 * np.asarray(hard_iron, dtype=float)
    params = {param_name("OFS", compass, a): float(np.float32(v)) for a, v in zip("XYZ", ofs)}
    params.update({param_name("DIA", compass, a): float(np.float32(soft[i, i])) for i, a in enumerate("XYZ")})
    params.update({param_name("ODI", compass, a): float(np.float32(soft[i, j]))
                   for a, (i, j) in zip("XYZ", ((0, 1), (0, 2), (1, 2)))})
    params["COMPASS_MOTCT"] = float(motct)
    params.update({param_name("MOT", compass, a): float(np.float32(v)) for a, v in zip("XYZ", mot)})
    hard = -np.array([params[param_name("OFS", compass, a)] for a in "XYZ"]) / 10.0
    d = [params[param_name("DIA", compass, a)] for a in "XYZ"]
    o = [params[param_name("ODI", compass, a)] for a in "XYZ"]
    matrix = np.array([[d[0], o[0], o[1]], [o[0], d[1], o[2]], [o[1], o[2], d[2]]])
    return Calibration(hard, matrix, np.zeros(5), "tilt", float("nan"), float("nan"), "flown",
                       device={"autopilot": "ardupilot", "compass": compass, "params": params})


def with_current(rec: Recording, cal: Calibration) -> Recording:
    rec.current = cal
    return rec
