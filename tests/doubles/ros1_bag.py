"""Write a sensor stream as a ROS 1 bag (format 2.0) with rosbags' rosbag1 writer: sensor_msgs/Imu and
sensor_msgs/MagneticField in REP-103's FLU body frame and tesla, stamped in the header as a driver does
(sensor_msgs definitions from ROS Noetic, which rosbags carries as Stores.ROS1_NOETIC)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FRD_TO_FLU = np.array([1.0, -1.0, -1.0])


def write_ros1_bag(path, t, accel, gyro, mag_uT, *, start_ns: int = 1_765_000_000_000_000_000,
                   imu_topic="/imu/data_raw", mag_topic="/imu/mag", frame_id="imu", mag_frame_id=None,
                   nan_between: bool = False, normalise_to_uT: float | None = None):
    """A .bag file at `path`. Rows with NaN `mag_uT` carry no MagneticField message, unless `nan_between`, which
    publishes NaN there as the Phidgets driver does between its readings. `mag_frame_id` puts the magnetometer in
    another frame; `normalise_to_uT` scales every reading to that magnitude, as a normalising driver does."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    Imu, Mag = types["sensor_msgs/msg/Imu"], types["sensor_msgs/msg/MagneticField"]
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Vector3, Quaternion = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    unknown = np.zeros(9)
    unknown[0] = -1.0  # REP-145: no orientation estimate

    def header(ns, frame, seq):
        return Header(seq=seq, stamp=Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)),
                      frame_id=frame)

    def vec(v):
        x, y, z = (float(c) for c in np.asarray(v) * FRD_TO_FLU)
        return Vector3(x=x, y=y, z=z)

    stamps = start_ns + np.round(np.asarray(t) * 1e9).astype(np.int64)
    path = Path(path)
    with Writer(path) as writer:
        imu_conn = writer.add_connection(imu_topic, Imu.__msgtype__, typestore=store)
        mag_conn = writer.add_connection(mag_topic, Mag.__msgtype__, typestore=store)
        for i, ns in enumerate(stamps):
            imu = Imu(header=header(ns, frame_id, i), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                      orientation_covariance=unknown, angular_velocity=vec(gyro[i]),
                      angular_velocity_covariance=np.zeros(9), linear_acceleration=vec(accel[i]),
                      linear_acceleration_covariance=np.zeros(9))
            writer.write(imu_conn, int(ns), store.serialize_ros1(imu, imu_conn.msgtype))
            field = np.asarray(mag_uT[i], float)
            if not np.isfinite(field).all() and not nan_between:
                continue
            if normalise_to_uT is not None and np.isfinite(field).all():
                field = field / np.linalg.norm(field) * normalise_to_uT
            mag = Mag(header=header(ns, mag_frame_id or frame_id, i), magnetic_field=vec(field * 1e-6),
                      magnetic_field_covariance=np.zeros(9))
            writer.write(mag_conn, int(ns), store.serialize_ros1(mag, mag_conn.msgtype))
    return path
