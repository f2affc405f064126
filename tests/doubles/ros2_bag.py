"""Write a sensor stream as a ROS 2 bag with rosbags: sensor_msgs/msg/Imu and sensor_msgs/msg/MagneticField, in
the FLU body frame of REP-103 (FRD with y and z negated) and tesla, stamped in the header as a driver does."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FRD_TO_FLU = np.array([1.0, -1.0, -1.0])


def write_ros2_bag(path, t, accel, gyro, mag_uT, *, start_ns: int = 1_765_000_000_000_000_000, mcap: bool = False,
                   imu_topic="/imu/data", mag_topic="/imu/mag", extra_topics=(), frame_id="base_link",
                   receive_delay_ns: int = 2_000_000, zero_stamps: bool = False, no_gyro: bool = False):
    """A bag folder at `path` (storage sqlite3, or mcap when `mcap`). Rows with NaN `mag_uT` carry no
    MagneticField message. `extra_topics`: more (topic, "imu"|"mag") connections with the same data; a None
    topic is left out. `zero_stamps` leaves the header stamps unset, as some drivers do; `no_gyro` marks the
    angular velocity as not provided (REP-145: covariance[0] = -1), as an accelerometer-only driver does."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    Imu, Mag = store.types["sensor_msgs/msg/Imu"], store.types["sensor_msgs/msg/MagneticField"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    Vector3, Quaternion = store.types["geometry_msgs/msg/Vector3"], store.types["geometry_msgs/msg/Quaternion"]
    unknown = np.zeros(9)
    unknown[0] = -1.0  # REP-145: covariance[0] = -1 means "no orientation estimate"

    def header(ns):
        ns = 0 if zero_stamps else ns
        return Header(stamp=Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=frame_id)

    def vec(v):
        x, y, z = (float(c) for c in np.asarray(v) * FRD_TO_FLU)
        return Vector3(x=x, y=y, z=z)

    plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
    stamps = start_ns + np.round(np.asarray(t) * 1e9).astype(np.int64)
    with Writer(Path(path), version=9, storage_plugin=plugin) as writer:
        topics = [(topic, kind) for topic, kind in [(imu_topic, "imu"), (mag_topic, "mag"), *extra_topics] if topic]
        conns = [(writer.add_connection(topic, Imu.__msgtype__ if kind == "imu" else Mag.__msgtype__,
                                        typestore=store), kind) for topic, kind in topics]
        for i, ns in enumerate(stamps):
            for conn, kind in conns:
                if kind == "imu":
                    msg = Imu(header=header(ns), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                              orientation_covariance=unknown, angular_velocity=vec(gyro[i]),
                              angular_velocity_covariance=unknown if no_gyro else np.zeros(9),
                              linear_acceleration=vec(accel[i]),
                              linear_acceleration_covariance=np.zeros(9))
                elif np.isfinite(mag_uT[i][0]):
                    msg = Mag(header=header(ns), magnetic_field=vec(np.asarray(mag_uT[i]) * 1e-6),
                              magnetic_field_covariance=np.zeros(9))
                else:
                    continue
                writer.write(conn, int(ns) + receive_delay_ns, store.serialize_cdr(msg, conn.msgtype))
    return Path(path)
