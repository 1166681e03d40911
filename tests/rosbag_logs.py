"""ROS 2 bags written with ``rosbags`` from chairpilot's CSV logs, for the bag-reading tests.

The writer is independent of :mod:`chairpilot.design.bags` (it builds the messages from the typestore
itself), so a shared mistake of units or times cannot make a round trip pass.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

EPOCH_NS = 1_766_500_000_123_456_789  # stamps near a real epoch: time must be exact relative


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


class BagWriter:
    """``with BagWriter(path, storage="mcap"|"sqlite3") as w: w.joint_state(...)``."""

    def __init__(self, path: Path, *, storage: str = "mcap"):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.ts = typestore()
        self.T = self.ts.types
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.w = Writer(path, version=9, storage_plugin=plugin)
        self.conns: dict[str, object] = {}

    def __enter__(self) -> "BagWriter":
        self.w.open()
        return self

    def __exit__(self, *exc) -> None:
        self.w.close()

    def _write(self, topic: str, msg, ns: int) -> None:
        t = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, t, typestore=self.ts)
        self.w.write(self.conns[topic], int(ns), self.ts.serialize_cdr(msg, t))

    def header(self, ns: int, frame: str = "odom"):
        T = self.T
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=frame)

    def joint_state(self, topic: str, ns: int, names, positions, *, recv_ns=None) -> None:
        """A JointState stamped ``ns``, received at ``recv_ns`` (default: ``ns``)."""
        T = self.T
        msg = T["sensor_msgs/msg/JointState"](
            header=self.header(ns, ""), name=list(names),
            position=np.asarray(positions, dtype=float), velocity=np.zeros(0),
            effort=np.zeros(0))
        self._write(topic, msg, ns if recv_ns is None else recv_ns)

    def _pose(self, x: float, y: float, theta: float):
        T = self.T
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))

    def pose_stamped(self, topic: str, ns: int, x: float, y: float, theta: float) -> None:
        msg = self.T["geometry_msgs/msg/PoseStamped"](header=self.header(ns),
                                                      pose=self._pose(x, y, theta))
        self._write(topic, msg, ns)

    def odometry(self, topic: str, ns: int, x: float, y: float, theta: float) -> None:
        T = self.T
        cov = np.zeros(36)
        msg = T["nav_msgs/msg/Odometry"](
            header=self.header(ns), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(x, y, theta),
                                                           covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.twist_msg(0.0, 0.0), covariance=cov))
        self._write(topic, msg, ns)

    def twist_msg(self, v: float, w: float):
        T = self.T
        v3 = T["geometry_msgs/msg/Vector3"]
        return T["geometry_msgs/msg/Twist"](linear=v3(x=float(v), y=0.0, z=0.0),
                                            angular=v3(x=0.0, y=0.0, z=float(w)))

    def twist(self, topic: str, ns: int, v: float, w: float) -> None:
        self._write(topic, self.twist_msg(v, w), ns)

    def point(self, topic: str, ns: int) -> None:
        T = self.T
        msg = T["geometry_msgs/msg/PointStamped"](header=self.header(ns),
                                                  point=T["geometry_msgs/msg/Point"](
                                                      x=0.0, y=0.0, z=0.0))
        self._write(topic, msg, ns)


def seconds_to_ns(t: np.ndarray) -> np.ndarray:
    return EPOCH_NS + np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def drive_log_bag(path: Path, log, *, storage: str = "mcap", units: str = "rad",
                  ticks_per_rev: float = 4096, gt: str = "pose", names=("l", "r"),
                  extra_joint: bool = True) -> Path:
    """A calibration bag of a DriveLog: /joint_states (the wheels' angles [rad] or counters),
    the ground truth at the same stamps where the log has one (/mocap: PoseStamped or
    Odometry)."""
    ns = seconds_to_ns(log.t)
    k = 2.0 * math.pi / ticks_per_rev if units == "rad" else 1.0
    with BagWriter(path, storage=storage) as w:
        for i in range(ns.size):
            left, right = log.ticks_left[i] * k, log.ticks_right[i] * k
            if extra_joint:  # another joint first, the wheels in the other order
                w.joint_state("/joint_states", ns[i], ("caster", names[1], names[0]),
                              (0.5, right, left))
            else:
                w.joint_state("/joint_states", ns[i], names, (left, right))
            if np.isfinite(log.pose_gt[i]).all():
                write = w.pose_stamped if gt == "pose" else w.odometry
                write("/mocap", ns[i], *log.pose_gt[i])
    return path


def experiment_bag(path: Path, exp, geometry, *, storage: str = "mcap") -> tuple[Path, str]:
    """An identification bag of an Experiment and the CSV log of exactly its data.

    The bag: /joint_states wheel angles [rad] that turn at the log's (v, w) over each period
    (with ``geometry``), one state before the first row (the anchor), and /cmd_vel Twists
    (u1, u2) received just after each row's stamp. The CSV: t, u1, u2 and the (v, w) of the
    paper's (3.1) from the changes of those angles over the period ts -- the bag's data to the
    last bit (an identification fit moves by 1e-8 when its data move by one ulp).
    """
    g = geometry
    ns = EPOCH_NS + np.round(np.arange(exp.n + 1) * exp.ts * 1e9).astype(np.int64)
    t = (ns[1:] - ns[1]) / 1e9  # the CSV's time column
    ts = float(np.median(np.diff(t)))  # the period identify takes from it
    v, w = exp.y[:, 0], exp.y[:, 1]
    ang_r = np.concatenate([[0.0], np.cumsum((2.0 * v + g.wheelbase * w) * ts / g.d_right)])
    ang_l = np.concatenate([[0.0], np.cumsum((2.0 * v - g.wheelbase * w) * ts / g.d_left)])
    d_r, d_l = np.diff(ang_r), np.diff(ang_l)
    v_enc = (g.d_right * d_r + g.d_left * d_l) / (4.0 * ts)  # (3.1), the period's mean
    w_enc = (g.d_right * d_r - g.d_left * d_l) / (2.0 * g.wheelbase * ts)
    with BagWriter(path, storage=storage) as wr:
        for i in range(ns.size):
            wr.joint_state("/joint_states", ns[i], ("left_wheel_joint", "right_wheel_joint"),
                           (ang_l[i], ang_r[i]))
            if i >= 1:
                wr.twist("/cmd_vel", ns[i] + 1000, *exp.u[i - 1])  # received just after
    rows = ["t,u1,u2,v,w"] + [",".join(repr(float(x)) for x in (
        t[k], *exp.u[k], v_enc[k], w_enc[k])) for k in range(exp.n)]
    return path, "\n".join(rows) + "\n"
