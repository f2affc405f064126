"""ROS bags as recordings, read with rosbags' AnyReader, which reads ROS 1 bags (.bag, format 2.0) and ROS 2 bags
(a folder with metadata.yaml, or one .db3 / .mcap file) alike and names the message types the ROS 2 way.

sensor_msgs/Imu gives linear_acceleration (m/s², specific force: +9.81 on z at rest, level) and angular_velocity
(rad/s); sensor_msgs/MagneticField gives magnetic_field in tesla. The message definitions are the same in ROS 1
and every ROS 2 release. Both are in the body frame FLU (x forward, y left, z up; REP-103), which is magcal's FRD
with y and z negated. The header stamps are the clock; when a topic's stamps are all zero (some drivers leave them
unset), both topics use the bag's receive times.

Both topics must be in one frame: magcal does not read tf, so a magnetometer whose header.frame_id differs from the
IMU's is refused unless `axes` gives the map from each message's frame to the body (devices/axes.py's syntax, as
for boards: one map for both, or imu:MAP;mag:MAP; the default for both is FLU -> FRD, "x,-y,-z").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from devices.axes import format_axes, parse_axes
from devices.drivers.profiles import split_sensor_maps
from devices.errors import AddressError
from magcal.errors import RecordingError, UsageError
from magcal.logs.merge import merge_streams

IMU_TYPE = "sensor_msgs/msg/Imu"
MAG_TYPE = "sensor_msgs/msg/MagneticField"
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
TESLA_UT = 1e6


def read_rosbag(path, imu_topic: str | None = None, mag_topic: str | None = None, axes: str | None = None):
    """A ROS 1 or ROS 2 bag as a recording's fields (magcal.logs.merge); the only Imu / MagneticField topic is
    used unless one is named."""
    path = Path(path)
    try:
        from rosbags.highlevel import AnyReader  # the optional `drones` extra: imported only to read a bag
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise UsageError(f"Reading the ROS bag {path} needs rosbags; install it with "
                         "`pip install 'magcal-board[drones]'`.") from None
    if not path.exists():
        raise RecordingError(path, None, "no such file or bag folder; check the path")
    imu_map, mag_map = _axis_maps(axes)
    try:
        # ROS 1 bags carry their message definitions; ROS 2 bags may not (before Iron), and Imu and MagneticField
        # are the same in every release, so the latest store serves them.
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags raises its own errors, YAML and sqlite ones: all mean an unreadable bag
        version = _version_of(path)
        hint = ""
        if "index" in str(exc).lower() and version == "ROS 1":
            hint = "; a recording cut short has no index: `rosbag reindex` it first"
        elif "end magic" in str(exc).lower():
            hint = "; an MCAP file cut short lacks its end: `mcap recover` it first"
        raise RecordingError(path, None, f"cannot be read as a {version} bag ({exc}){hint}") from None
    version = "ros2-bag" if reader.is2 else "ros1-bag"
    try:
        imu_conn = _pick(path, reader.connections, IMU_TYPE, imu_topic, "--imu-topic")
        mag_conn = _pick(path, reader.connections, MAG_TYPE, mag_topic, "--mag-topic")
        streams = {imu_conn.topic: ([], [], []), mag_conn.topic: ([], [], [])}
        frames = {}
        for conn, bag_ns, data in reader.messages(connections=[imu_conn, mag_conn]):
            msg = reader.deserialize(data, conn.msgtype)
            stamps, bag_times, values = streams[conn.topic]
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            bag_times.append(bag_ns)
            frames.setdefault(conn.msgtype, msg.header.frame_id)
            if conn.msgtype == IMU_TYPE:
                _refuse_absent(path, conn.topic, msg)
                a, w = msg.linear_acceleration, msg.angular_velocity
                values.append((a.x, a.y, a.z, w.x, w.y, w.z))
            else:
                b = msg.magnetic_field
                values.append((b.x, b.y, b.z))
    except RecordingError:
        raise
    except Exception as exc:  # a truncated chunk or a message that does not decode
        raise RecordingError(path, None, f"cannot be read as a ROS bag: a message does not decode ({exc})") from None
    finally:
        reader.close()
    for topic, (stamps, _, _) in streams.items():
        if not stamps:
            raise RecordingError(path, None, f"has a topic {topic} but no messages on it")
    imu_frame, mag_frame = frames.get(IMU_TYPE, ""), frames.get(MAG_TYPE, "")
    if imu_frame.lstrip("/") != mag_frame.lstrip("/") and axes is None:  # ROS 1 tf names may lead with "/"
        raise RecordingError(path, None, f"has its magnetometer ({mag_conn.topic}) in frame {mag_frame!r} and its "
                                         f"IMU ({imu_conn.topic}) in frame {imu_frame!r}; magcal does not read tf, "
                                         "so give each frame's map to the body with --axes imu:MAP;mag:MAP "
                                         "(x,-y,-z is FLU to FRD, for a frame aligned with the body)")
    # Both streams must share one clock: the header stamps, unless a topic left them all zero.
    use_stamps = all(any(stamps) for stamps, _, _ in streams.values())
    (imu_ns, imu_values), (mag_ns, mag_values) = (
        _series(streams[c.topic], use_stamps) for c in (imu_conn, mag_conn))
    metadata = {"log": version, "log_file": path.name, "imu_topic": imu_conn.topic, "mag_topic": mag_conn.topic,
                "clock": "header stamps" if use_stamps else "bag receive times (header stamps unset)",
                "imu_frame": imu_frame, "mag_frame": mag_frame,
                "imu_axes": format_axes(imu_map), "mag_axes": format_axes(mag_map), "compasses": "1", "imus": "1"}
    accel = imu_values[:, 0:3] @ imu_map.T
    gyro = imu_values[:, 3:6] @ imu_map.T
    mag = mag_values @ mag_map.T * TESLA_UT
    fields = merge_streams(imu_ns, accel, gyro, mag_ns, mag, 1e-9, metadata, source=str(path))
    fields["current"] = None  # a bag carries no calibration of its magnetometer
    return fields


def _version_of(path: Path) -> str:
    if path.is_file():
        with open(path, "rb") as handle:
            if handle.read(8) == b"#ROSBAG ":
                return "ROS 1"
    return "ROS 2"


def _axis_maps(axes: str | None):
    """(IMU map, magnetometer map) from message axes to FRD; FLU -> FRD for any not given."""
    if axes is None:
        return FLU_TO_FRD, FLU_TO_FRD
    try:
        maps = split_sensor_maps(axes)
        chosen = [parse_axes(maps.get(name, maps.get("all"))) if maps.get(name, maps.get("all")) else FLU_TO_FRD
                  for name in ("imu", "mag")]
    except AddressError as exc:
        raise UsageError(f"--axes: {exc}") from None
    for name, matrix in zip(("imu", "mag"), chosen):
        if np.linalg.det(matrix) < 0:
            raise UsageError(f"--axes: the {name} map {format_axes(matrix)} mirrors the frame; a ROS frame is "
                             "right-handed, like FRD, so its map is a rotation (x,-y,-z turns FLU into FRD).")
    return chosen[0], chosen[1]


def _refuse_absent(path, topic, msg):
    """REP-145: a covariance whose first element is -1 marks the field as not provided (all zeros follow)."""
    for name, what in (("angular_velocity_covariance", "angular velocity (gyro)"),
                       ("linear_acceleration_covariance", "linear acceleration")):
        if getattr(msg, name)[0] == -1:
            raise RecordingError(path, None, f"topic {topic} carries no {what} ({name}[0] is -1, REP-145's "
                                             "\"not provided\"), and a calibration needs both")


def _pick(path, connections, msgtype: str, topic: str | None, option: str):
    """The connection of `topic`, or the only one of `msgtype`; otherwise a sentence naming what the bag has."""
    matching = sorted({c.topic: c for c in connections if c.msgtype == msgtype}.items())
    if topic is not None:
        chosen = [c for name, c in matching if name == topic]
        if chosen:
            return chosen[0]
        other = next((c.msgtype for c in connections if c.topic == topic), None)
        problem = (f"has a topic {topic}, but of type {other}, not {msgtype}" if other else
                   f"has no topic {topic}")
    elif len(matching) == 1:
        return matching[0][1]
    elif msgtype == IMU_TYPE and sum("raw" in name for name, _ in matching) == 1:
        # imu_filter_madgwick and its kind republish the driver's /imu/data_raw as /imu/data with an orientation
        # added: the same accelerometer and gyro, so the driver's own (raw) topic is the one to take.
        return next(c for name, c in matching if "raw" in name)
    elif matching:
        names = ", ".join(name for name, _ in matching)
        raise RecordingError(path, None, f"has {len(matching)} {msgtype} topics ({names}); pick one with {option}")
    else:
        problem = f"has no {msgtype} topic"
    found = ", ".join(f"{c.topic} ({c.msgtype})" for c in sorted(connections, key=lambda c: c.topic)) or "none"
    raise RecordingError(path, None, f"{problem}; its topics are: {found}")


def _series(stream, use_stamps: bool):
    stamps, bag_times, values = stream
    return np.array(stamps if use_stamps else bag_times, dtype=np.int64), np.array(values, dtype=float)
