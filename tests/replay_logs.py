"""Small synthetic robot logs for the replay tests, written with rosbags'
writers as a ROS 1 bag, a ROS 2 bag (SQLite 3) or an MCAP file: an IMU, a
wheel odometry and (optionally) position fixes, each message given as
plain numbers."""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
START = 1_700_000_000.0  # s, the synthetic logs' epoch


@dataclass
class Messages:
    """Each list: one tuple per message, times in s after START."""
    imu: list = field(default_factory=list)    # (t, (qx, qy, qz, qw), (wx, wy, wz)[, log t])
    odom: list = field(default_factory=list)   # (t, v, omega)
    fix: list = field(default_factory=list)    # (t, lat, lon, alt, status)
    joints: list = field(default_factory=list)  # (t, [names], [velocities])
    receive_lag: float = 0.0                   # log time = stamp + this


def _time(T, t):
    ns = int(round((START + t) * 1e9))
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(T, t, frame, ros1):
    kw = {"seq": 0} if ros1 else {}
    return T["std_msgs/msg/Header"](stamp=_time(T, t), frame_id=frame, **kw)


def imu_msg(store, t, q, w, ros1):
    T = store.types
    vec, cov = T["geometry_msgs/msg/Vector3"], np.zeros(9)
    return T["sensor_msgs/msg/Imu"](
        header=_header(T, t, "imu", ros1),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        orientation_covariance=cov, angular_velocity=vec(x=w[0], y=w[1], z=w[2]),
        angular_velocity_covariance=cov.copy(), linear_acceleration=vec(x=0.0, y=0.0, z=9.8),
        linear_acceleration_covariance=cov.copy())


def odom_msg(store, t, v, omega, ros1):
    T = store.types
    vec = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    return T["nav_msgs/msg/Odometry"](
        header=_header(T, t, "odom", ros1), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0),
                                               angular=vec(x=0.0, y=0.0, z=omega)),
            covariance=np.zeros(36)))


def fix_msg(store, t, lat, lon, alt, status, ros1):
    T = store.types
    st = T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
    return T["sensor_msgs/msg/NavSatFix"](
        header=_header(T, t, "gps", ros1), status=st, latitude=lat, longitude=lon,
        altitude=alt, position_covariance=np.zeros(9), position_covariance_type=0)


def joint_msg(store, t, names, velocities, ros1):
    T = store.types
    n = len(names)
    return T["sensor_msgs/msg/JointState"](
        header=_header(T, t, "base_link", ros1), name=list(names), position=np.zeros(n),
        velocity=np.asarray(velocities, dtype=float), effort=np.zeros(n))


TOPICS = {"imu": ("/imu/data", "sensor_msgs/msg/Imu"),
          "joints": ("/joint_states", "sensor_msgs/msg/JointState"),
          "odom": ("/odom", "nav_msgs/msg/Odometry"),
          "fix": ("/fix", "sensor_msgs/msg/NavSatFix")}


def write_log(path: Path, msgs: Messages, fmt: str = "ros1", fix_topic: bool = True,
              topics: dict | None = None) -> Path:
    """Write `msgs` as fmt "ros1" (path.bag), "ros2" (a folder, SQLite 3)
    or "mcap" (a folder holding one .mcap; returns that file)."""
    topics = topics or TOPICS
    ros1 = fmt == "ros1"
    store = ROS1 if ros1 else ROS2
    items = [(m[3] if len(m) > 3 else m[0], "imu", imu_msg(store, *m[:3], ros1))
             for m in msgs.imu]
    items += [(t, "odom", odom_msg(store, t, v, om, ros1)) for t, v, om in msgs.odom]
    items += [(t, "fix", fix_msg(store, *f, ros1)) for f in msgs.fix for t in (f[0],)]
    items += [(j[0], "joints", joint_msg(store, *j, ros1)) for j in msgs.joints]
    items.sort(key=lambda x: x[0])
    keys = ["imu", "odom"] + (["fix"] if fix_topic else []) + (["joints"] if msgs.joints else [])
    if ros1:
        w = Writer1(path)
        w.open()
    else:
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        w = Writer2(path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        w.open()
    try:
        cons = {k: w.add_connection(topics[k][0], topics[k][1], typestore=store) for k in keys}
        for t, k, msg in items:
            if k not in cons:
                continue
            raw = store.serialize_ros1(msg, topics[k][1]) if ros1 else \
                store.serialize_cdr(msg, topics[k][1])
            w.write(cons[k], int(round((START + t + msgs.receive_lag) * 1e9)), raw)
    finally:
        w.close()
    if fmt == "mcap":
        (mcap,) = path.glob("*.mcap")
        return mcap
    return path


def quat_z(yaw: float) -> tuple:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def straight_drive(duration=20.0, v=1.0, omega=0.0, yaw0=0.0, imu_hz=50.0, odom_hz=10.0,
                   fix_hz=2.5, lat0=42.0, lon0=-71.0, heading=0.0) -> Messages:
    """A robot driving at constant v, omega (true motion: the unicycle (3))
    from the ENU origin at `heading`; the IMU level with yaw yaw0 + omega t;
    fixes on the true path (small-distance ENU -> geodetic through pymap3d)."""
    m = Messages()
    for t in np.arange(0.0, duration, 1 / imu_hz):
        m.imu.append((float(t), quat_z(yaw0 + omega * t), (0.0, 0.0, omega)))
    for t in np.arange(0.0, duration, 1 / odom_hz):
        m.odom.append((float(t), v, omega))
    for t in np.arange(0.0, duration, 1 / fix_hz):
        x, y = unicycle(v, omega, heading, float(t))
        lat, lon, alt = pymap3d.enu2geodetic(x, y, 0.0, lat0, lon0, 10.0)
        m.fix.append((float(t), float(lat), float(lon), float(alt), 0))
    return m


def unicycle(v, omega, theta0, t):
    """The closed-form position of (3) at constant v, omega from the origin."""
    if abs(omega) < 1e-12:
        return v * t * math.cos(theta0), v * t * math.sin(theta0)
    return (v / omega * (math.sin(theta0 + omega * t) - math.sin(theta0)),
            -v / omega * (math.cos(theta0 + omega * t) - math.cos(theta0)))
