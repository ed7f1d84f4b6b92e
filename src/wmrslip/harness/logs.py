"""Recorded robot logs: read ROS 1 bags, ROS 2 bags (a folder with
metadata.yaml, SQLite 3 or MCAP storage) and single MCAP files with
rosbags (pure Python, no ROS installation), check them, and write runs as
ROS 2 bags in MCAP storage.

`read_log(path, topics, fix_status)` returns the messages the replay needs as
numpy arrays, with every time as the header stamp minus the log's start
time (the earliest receive time, s). Everything that makes a log unusable is
one `ConfigError` naming the log and what is wrong, raised before any
estimation: not a log, truncated or damaged, empty, a missing topic or one
of the wrong type, a topic without messages, no usable fixes, header stamps
that go backwards, non-finite values, an IMU without an orientation where
the configuration reads the yaw rate from it.
"""

import math
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from wmrslip.config.base import ConfigError

IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
JOINTSTATE = "sensor_msgs/msg/JointState"
MIN_MESSAGES = 2
# Logs without embedded definitions (some ROS 2 bags) fall back to these.
_ROS1 = get_typestore(Stores.ROS1_NOETIC)
_ROS2 = get_typestore(Stores.ROS2_HUMBLE)


@dataclass
class Log:
    """The messages a replay reads, as arrays (times in s after `start_ns`)."""
    path: Path
    kind: str                      # "ROS 1 bag", "ROS 2 bag", "MCAP"
    start_ns: int
    duration: float
    topics: dict[str, tuple[str, int]]
    imu: dict[str, np.ndarray]     # t, qx, qy, qz, qw, wx, wy, wz
    odometry: dict[str, np.ndarray]  # t, v, omega
    fix: dict[str, np.ndarray] | None  # t, lat, lon, alt, status, var_e, var_n (usable only)
    fix_dropped: int = 0           # fixes below the status threshold or not finite
    wheels: dict[str, np.ndarray] | None = None  # t, left, right (mean joint speeds, rad/s)
    read_s: float = 0.0
    notes: list[str] = field(default_factory=list)


def log_kind(path: Path) -> str:
    if path.is_dir():
        return "ROS 2 bag"
    return {".bag": "ROS 1 bag", ".mcap": "MCAP", ".db3": "ROS 2 bag"}.get(path.suffix, "")


def _open(path: Path) -> AnyReader:
    kind = log_kind(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such file or folder")
    if not kind:
        raise ConfigError(f"{path}: not a log: expected a ROS 1 bag (.bag), a ROS 2 bag "
                          "folder or an MCAP file (.mcap)")
    if path.is_file() and path.stat().st_size == 0:
        raise ConfigError(f"{path}: empty file")
    store = _ROS1 if kind == "ROS 1 bag" else _ROS2
    try:
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except Exception as exc:  # rosbags raises its own errors, struct and OS errors
        raise ConfigError(f"{path}: truncated or damaged {kind}: {_why(exc)}") from None
    return reader


def _why(exc: Exception) -> str:
    text = " ".join(str(a) for a in exc.args) or type(exc).__name__
    return " ".join(text.split())[:200]


def _stamp(msg, start_ns: int) -> float:
    s = msg.header.stamp
    return (s.sec * 1_000_000_000 + s.nanosec - start_ns) * 1e-9


def _topic(reader, path: Path, topic: str, msgtype: str, key: str):
    found = [c for c in reader.connections if c.topic == topic]
    if not found:
        names = sorted({c.topic for c in reader.connections})
        shown = ", ".join(names[:12]) + (" ..." if len(names) > 12 else "")
        raise ConfigError(f"{path}: no topic {topic!r} ([topics].{key}); the log has: {shown}")
    types = {c.msgtype for c in found}
    if types != {msgtype}:
        raise ConfigError(f"{path}: topic {topic!r} ([topics].{key}) is "
                          f"{', '.join(sorted(types))}, expected {msgtype}")
    return found


def _monotonic(path: Path, topic: str, t: np.ndarray) -> None:
    if len(t) > 1:
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise ConfigError(f"{path}: time goes backwards on {topic!r}: message {i} is "
                              f"stamped {t[i]:.6f} s, after {t[i - 1]:.6f} s")


def _finite(path: Path, topic: str, cols: dict[str, np.ndarray]) -> None:
    for name, x in cols.items():
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise ConfigError(f"{path}: {topic!r} message {int(bad[0])}: {name} is not finite")


def read_log(path: str | Path, imu_topic: str, odometry_topic: str, fix_topic: str = "",
             fix_status: int = 0, need_orientation: bool = True, wheels_topic: str = "",
             left_joints=(), right_joints=()) -> Log:
    """The IMU, odometry and fix messages of a log, checked (see the module
    docstring); `fix_topic` "" reads no fixes; `wheels_topic` (a JointState
    topic) with the names of each side's wheel joints reads their speeds."""
    path = Path(path)
    t0 = time.perf_counter()
    reader = _open(path)
    kind = log_kind(path)
    try:
        if reader.message_count == 0:
            raise ConfigError(f"{path}: empty {kind}: no messages")
        start = reader.start_time
        wanted = {"imu": (imu_topic, IMU), "odometry": (odometry_topic, ODOMETRY)}
        if fix_topic:
            wanted["fix"] = (fix_topic, NAVSATFIX)
        if wheels_topic:
            wanted["wheels"] = (wheels_topic, JOINTSTATE)
        conns = {k: _topic(reader, path, t, m, k) for k, (t, m) in wanted.items()}
        by_id = {c.id: k for k, cs in conns.items() for c in cs}
        rows: dict[str, list] = {k: [] for k in wanted}
        n = 0
        try:
            for con, _, raw in reader.messages(connections=[c for cs in conns.values()
                                                            for c in cs]):
                n += 1
                rows[by_id[con.id]].append(reader.deserialize(raw, con.msgtype))
        except ConfigError:
            raise
        except Exception as exc:
            raise ConfigError(f"{path}: truncated or damaged {kind}: reading message {n} "
                              f"failed: {_why(exc)}") from None
        topics = {c.topic: (c.msgtype, 0) for c in reader.connections}
        for c in reader.connections:
            topics[c.topic] = (c.msgtype, topics[c.topic][1] + c.msgcount)
        duration = (reader.end_time - start) * 1e-9
    finally:
        reader.close()
    for key, (topic, _) in wanted.items():
        if len(rows[key]) < (1 if key == "fix" else MIN_MESSAGES):
            what = "no position fixes" if key == "fix" else \
                f"{len(rows[key])} messages (at least {MIN_MESSAGES} needed)"
            raise ConfigError(f"{path}: {what} on {topic!r} ([topics].{key})")
    imu = _imu(path, imu_topic, rows["imu"], start, need_orientation)
    odo = _odometry(path, odometry_topic, rows["odometry"], start)
    fix, dropped = (None, 0)
    if fix_topic:
        fix, dropped = _fixes(path, fix_topic, rows["fix"], start, fix_status)
    wheels = None
    if wheels_topic:
        wheels = _wheels(path, wheels_topic, rows["wheels"], start, left_joints, right_joints)
    return Log(path, kind, start, duration, topics, imu, odo, fix, dropped, wheels,
               time.perf_counter() - t0)


def _wheels(path, topic, msgs, start, left, right) -> dict[str, np.ndarray]:
    """Each side's mean joint speed per message (rad/s), by joint name."""
    sides = {"left": [], "right": []}
    for i, m in enumerate(msgs):
        names = list(m.name)
        vel = np.asarray(m.velocity, dtype=float)
        if len(vel) != len(names):
            raise ConfigError(f"{path}: {topic!r} message {i}: {len(names)} joint names but "
                              f"{len(vel)} velocities")
        for side, joints in (("left", left), ("right", right)):
            missing = [j for j in joints if j not in names]
            if missing:
                raise ConfigError(f"{path}: {topic!r} message {i} has no joint {missing[0]!r} "
                                  f"([robot] {side}_joints); it has {', '.join(names[:8])}")
            sides[side].append(float(np.mean([vel[names.index(j)] for j in joints])))
    cols = {"t": np.array([_stamp(m, start) for m in msgs]),
            "left": np.array(sides["left"]), "right": np.array(sides["right"])}
    _finite(path, topic, cols)
    _monotonic(path, topic, cols["t"])
    return cols


def _imu(path, topic, msgs, start, need_orientation) -> dict[str, np.ndarray]:
    t = np.array([_stamp(m, start) for m in msgs])
    q = np.array([(m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w)
                  for m in msgs])
    w = np.array([(m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
                  for m in msgs])
    cols = {"t": t, "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
            "wx": w[:, 0], "wy": w[:, 1], "wz": w[:, 2]}
    _finite(path, topic, cols)
    _monotonic(path, topic, t)
    norm = np.linalg.norm(q, axis=1)
    unset = np.flatnonzero(norm < 0.5)
    if need_orientation and unset.size:
        raise ConfigError(f"{path}: {topic!r} message {int(unset[0])} has no orientation "
                          "(zero quaternion); give the mounting instead "
                          "([imu] yaw_rate = \"mounting\")")
    for k in ("qx", "qy", "qz", "qw"):
        cols[k] = cols[k] / np.where(norm > 0, norm, 1.0)
    cols["oriented"] = norm >= 0.5
    return cols


def _odometry(path, topic, msgs, start) -> dict[str, np.ndarray]:
    cols = {"t": np.array([_stamp(m, start) for m in msgs]),
            "v": np.array([m.twist.twist.linear.x for m in msgs]),
            "omega": np.array([m.twist.twist.angular.z for m in msgs])}
    _finite(path, topic, cols)
    _monotonic(path, topic, cols["t"])
    return cols


def _fixes(path, topic, msgs, start, min_status):
    t = np.array([_stamp(m, start) for m in msgs])
    _finite(path, topic, {"header stamp": t})
    _monotonic(path, topic, t)
    lat = np.array([m.latitude for m in msgs])
    lon = np.array([m.longitude for m in msgs])
    alt = np.array([m.altitude for m in msgs])
    status = np.array([m.status.status for m in msgs])
    ok = (status >= min_status) & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) \
        & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
    if not ok.any():
        raise ConfigError(f"{path}: no position fixes on {topic!r}: none of its {len(msgs)} "
                          f"messages has status >= {min_status} ([fix].min_status) and a "
                          "finite position")
    # the reported horizontal variances (m^2, ENU east and north; NaN when
    # position_covariance_type is COVARIANCE_TYPE_UNKNOWN)
    known = np.array([m.position_covariance_type > 0 for m in msgs])
    var_e = np.where(known, [float(m.position_covariance[0]) for m in msgs], np.nan)
    var_n = np.where(known, [float(m.position_covariance[4]) for m in msgs], np.nan)
    return ({"t": t[ok], "lat": lat[ok], "lon": lon[ok], "alt": alt[ok],
             "status": status[ok], "var_e": var_e[ok], "var_n": var_n[ok]},
            int((~ok).sum()))


# -- writing runs as ROS 2 bags (MCAP storage) ------------------------------------

def check_bag_output(path: Path | None, option: str) -> None:
    """rosbags writes a new folder only: refuse an existing path before any work."""
    if path is None:
        return
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise ConfigError(f"{option} {path}: exists; a bag is written into a new folder")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{option} {path}: {parent} is not a directory")


def _header(stamp_ns: int, frame: str):
    T = _ROS2.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                               nanosec=int(stamp_ns % 1_000_000_000)),
        frame_id=frame)


def odometry_msg(stamp_ns: int, frame: str, child: str, x, y, theta, v, omega):
    """nav_msgs/Odometry: planar pose (x, y, yaw theta) and twist (v, omega)."""
    T = _ROS2.types
    vec = T["geometry_msgs/msg/Vector3"]
    half = 0.5 * float(theta)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(half),
                                                      w=math.cos(half)))
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x=float(v), y=0.0, z=0.0),
                                         angular=vec(x=0.0, y=0.0, z=float(omega)))
    return T["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, frame), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                         covariance=np.zeros(36)))


def vector_msg(stamp_ns: int, frame: str, x, y, z):
    """geometry_msgs/Vector3Stamped."""
    T = _ROS2.types
    return T["geometry_msgs/msg/Vector3Stamped"](
        header=_header(stamp_ns, frame),
        vector=T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z)))


class _Template:
    """Serialise a message once with distinct sentinel numbers, then write
    each message by patching its numbers into a copy of those bytes (the
    CDR layout of a message with fixed strings does not depend on its
    numbers); 50x faster than serialising message objects one by one."""

    def __init__(self, build, msgtype: str, n_values: int):
        sentinels = [1e300 / (k + 3) for k in range(n_values)]
        raw = bytes(_ROS2.serialize_cdr(build(0x7A6B5C4D * 1_000_000_000 + 0x1A2B3C4D,
                                              *sentinels), msgtype))
        self.raw = raw
        self.sec = self._find(raw, struct.pack("<i", 0x7A6B5C4D))
        self.nsec = self._find(raw, struct.pack("<I", 0x1A2B3C4D))
        self.floats = [self._find(raw, struct.pack("<d", s)) for s in sentinels]

    @staticmethod
    def _find(raw: bytes, pattern: bytes) -> int:
        at = raw.find(pattern)
        assert at >= 0 and raw.find(pattern, at + 1) < 0, "ambiguous template field"
        return at

    def bytes(self, stamp_ns: int, values) -> bytes:
        out = bytearray(self.raw)
        struct.pack_into("<i", out, self.sec, stamp_ns // 1_000_000_000)
        struct.pack_into("<I", out, self.nsec, stamp_ns % 1_000_000_000)
        for at, v in zip(self.floats, values, strict=True):
            struct.pack_into("<d", out, at, v)
        return bytes(out)


@dataclass
class BagSeries:
    """One topic of a run: nav_msgs/Odometry (pose x, y, theta; twist v,
    omega) or, with `vector`, geometry_msgs/Vector3Stamped (x, y, z)."""
    topic: str
    t: np.ndarray
    cols: tuple                   # (x, y, theta, v, omega) or (x, y, z)
    vector: bool = False
    frame: str = "map"
    child: str = "base_link"


def write_run_bag(path: str | Path, series: list[BagSeries], start_ns: int = 0) -> Path:
    """A ROS 2 bag (MCAP storage) with one topic per series, each message
    stamped (header and log time) start_ns + t; Foxglove, PlotJuggler and
    rviz open it as it is. Samples with a non-finite value are left out."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with Writer(path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP) as w:
        for s in series:
            if s.vector:
                msgtype = "geometry_msgs/msg/Vector3Stamped"
                tpl = _Template(lambda ns, x, y, z, s=s: vector_msg(ns, s.frame, x, y, z),
                                msgtype, 3)
                cols = np.column_stack([np.asarray(c, dtype=float) for c in s.cols])
            else:
                msgtype = ODOMETRY
                tpl = _Template(lambda ns, x, y, qz, qw, v, om, s=s: _odometry_raw(
                    ns, s.frame, s.child, x, y, qz, qw, v, om), msgtype, 6)
                x, y, th, v, om = (np.asarray(c, dtype=float) for c in s.cols)
                cols = np.column_stack([x, y, np.sin(th / 2), np.cos(th / 2), v, om])
            con = w.add_connection(s.topic, msgtype, typestore=_ROS2)
            ok = np.all(np.isfinite(cols), axis=1)
            stamps = start_ns + np.round(np.asarray(s.t, dtype=float) * 1e9).astype(np.int64)
            for ns, row in zip(stamps[ok].tolist(), cols[ok].tolist(), strict=True):
                w.write(con, ns, tpl.bytes(ns, row))
    return path


def _odometry_raw(stamp_ns, frame, child, x, y, qz, qw, v, omega):
    """odometry_msg with the orientation's z, w given (the template's numbers)."""
    msg = odometry_msg(stamp_ns, frame, child, x, y, 0.0, v, omega)
    msg.pose.pose.orientation.z = qz
    msg.pose.pose.orientation.w = qw
    return msg
