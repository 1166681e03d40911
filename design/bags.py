"""ROS 2 bags as the logs of ``calibrate --logs`` and ``identify --logs``.

A bag is a rosbag2 directory (with ``metadata.yaml``, sqlite3 or MCAP storage) or one storage
file (``.db3``, ``.mcap``); it is read with the ``rosbags`` package (no ROS installation; the
``ros`` extra). ``--topics`` says which topic is what (:func:`parse_topics`)::

    joint_states=/joint_states     sensor_msgs/msg/JointState: the two wheels' positions
    ground_truth=/mocap/pose       geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry
    cmd=/cmd_vel                   geometry_msgs/msg/Twist: the chair's two inputs (identify)

The wheels are the joints named by the model file's ``[bag] left_joint, right_joint``
(:class:`chairpilot.runtime.model.BagJoints`); their position is the wheel angle [rad] (``units =
"rad"``, ROS's convention) or the raw encoder counter (``units = "ticks"``, an integral value
that wraps per ``[geometry] counter_bits``).

Time
----
Every row is one JointState message, at its header stamp; times are seconds from the first
JointState (stamps are differenced in integer nanoseconds, so an epoch stamp loses nothing).
The stamps must increase strictly. A ground-truth pose (header stamp; the heading is the yaw of
its quaternion) is interpolated linearly to the JointState stamps (heading unwrapped), but only
between two consecutive ground-truth messages at most :data:`GT_MAX_GAP` times their median
interval apart: across a gap in the ground truth the rows have none, as a CSV log's empty
cells. A Twist has no header: its time is when the bag received it, and the input of row k is
the last Twist received before the next row's stamp (what was held over the period starting
at row k), zero before the first one (the chair starts at rest).

What comes out
--------------
:func:`read_drive_bag`: a :class:`chairpilot.design.calibration.driving.DriveLog` (``t, ticks_left,
ticks_right, x_gt, y_gt, theta_gt``; wheel angles in radians become fractional counts of the
model's ``ticks_per_rev``, which do not wrap). :func:`read_experiment_bag`: a
:class:`chairpilot.design.identification.identifier.Experiment` (``t, u1, u2, v, w``): ``u1, u2`` are the Twist's
``linear.x`` and ``angular.z``; ``v, w`` the mean speeds over each period from the change of
the wheel angles (paper 3.1 with the model's geometry) divided by the log's period. The first
JointState only anchors the wheel angles: an experiment has one row fewer than the bag has
JointStates. Both then pass the same checks as a CSV log.

Every problem -- not a bag, a truncated file, a missing topic, a topic of another message type,
a joint that is not there, time that goes back -- is one :class:`BagError` line naming the
file and what is wrong.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.model import BagJoints, Geometry

__all__ = ["BagError", "TOPIC_ROLES", "MESSAGE_TYPES", "GT_MAX_GAP", "is_bag", "parse_topics",
           "BagSeries", "read_bag_series", "read_drive_bag", "read_experiment_bag",
           "load_bag_joints", "log_sha256", "read_drive_logs", "read_experiments"]

#: the roles ``--topics`` maps to topics
TOPIC_ROLES = ("joint_states", "ground_truth", "cmd")
#: the message types each role accepts
MESSAGE_TYPES = {"joint_states": ("sensor_msgs/msg/JointState",),
                 "ground_truth": ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry"),
                 "cmd": ("geometry_msgs/msg/Twist",)}
#: the ground truth is interpolated only between messages at most this many median intervals
#: apart
GT_MAX_GAP = 1.5
_STORAGE_SUFFIXES = (".mcap", ".db3")


class BagError(ChairpilotError, ValueError):
    """A bag that cannot be read as a log (one line naming the file)."""


def is_bag(path: str | Path) -> bool:
    """True for a rosbag2 directory (``metadata.yaml`` inside) or a ``.mcap``/``.db3`` file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in _STORAGE_SUFFIXES


def parse_topics(items: Sequence[str] | None, *, needed: Sequence[str] = (),
                 allowed: Sequence[str] = TOPIC_ROLES) -> dict[str, str]:
    """``["joint_states=/js", "cmd=/cmd_vel"]`` -> ``{"joint_states": "/js", ...}``.

    Raises
    ------
    BagError
        an item without ``=``, an unknown or repeated role, an empty topic, a role in
        ``needed`` that is missing.
    """
    out: dict[str, str] = {}
    for item in items or ():
        role, sep, topic = item.partition("=")
        role, topic = role.strip(), topic.strip()
        if not sep or not topic:
            raise BagError(f"option --topics: {item!r} must be ROLE=/topic (roles: "
                           f"{', '.join(allowed)})")
        if role not in allowed:
            raise BagError(f"option --topics: unknown role {role!r} (expected one of "
                           f"{', '.join(allowed)})")
        if role in out:
            raise BagError(f"option --topics: {role} is given twice")
        out[role] = topic if topic.startswith("/") else "/" + topic
    missing = [r for r in needed if r not in out]
    if missing:
        raise BagError(f"option --topics: {missing[0]}=/topic is needed to read a bag (give "
                       + " ".join(f"{r}=/topic" for r in needed) + ")")
    return out


@dataclass(frozen=True, eq=False)
class BagSeries:
    """What a bag holds for the roles asked for (times in integer nanoseconds).

    ``joint_ns`` (n,), ``joint_left``, ``joint_right`` (n,): the wheels' positions as the
    messages give them; ``gt_ns`` (m,), ``gt_pose`` (m, 3): x, y [m] and yaw [rad];
    ``cmd_ns`` (c,), ``cmd`` (c, 2): linear.x, angular.z by receive time. Absent roles are
    empty. ``sha256``: of the bag's files.
    """

    source: str
    joint_ns: np.ndarray
    joint_left: np.ndarray
    joint_right: np.ndarray
    gt_ns: np.ndarray
    gt_pose: np.ndarray
    cmd_ns: np.ndarray
    cmd: np.ndarray
    sha256: str = ""


def _rosbags():
    from rosbags.highlevel import AnyReader  # the 'ros' extra
    from rosbags.typesys import Stores, get_typestore

    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def _files(p: Path) -> list[Path]:
    return sorted(q for q in p.iterdir() if q.is_file()) if p.is_dir() else [p]


def log_sha256(path: str | Path) -> str:
    """sha256 of a log file, or of a bag directory's files (each file's name and bytes, in
    name order)."""
    p = Path(path)
    if not p.is_dir():
        return hashlib.sha256(p.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for q in _files(p):
        h.update(q.name.encode())
        h.update(q.read_bytes())
    return h.hexdigest()


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or exc.__class__.__name__
    return text if len(text) <= 160 else text[:157] + "..."


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class _Joints:
    """Index of the two wheels in a JointState (cached per name list)."""

    def __init__(self, joints: BagJoints, source: str, topic: str):
        self.joints, self.source, self.topic = joints, source, topic
        self._names: tuple | None = None
        self._idx = (0, 0)

    def positions(self, msg, k: int) -> tuple[float, float]:
        names = tuple(msg.name)
        if names != self._names:
            self._idx = (self._index(names, self.joints.left_joint, k),
                         self._index(names, self.joints.right_joint, k))
            self._names = names
        pos = msg.position
        if len(pos) != len(names):
            raise BagError(f"{self.source}: {self.topic} message {k}: {len(names)} joint names "
                           f"but {len(pos)} positions")
        return float(pos[self._idx[0]]), float(pos[self._idx[1]])

    def _index(self, names: tuple, name: str, k: int) -> int:
        if name not in names:
            which = "left_joint" if name == self.joints.left_joint else "right_joint"
            raise BagError(f"{self.source}: {self.topic} message {k}: joint {name!r} is not "
                           f"there (its joints: {', '.join(map(repr, names)) or 'none'}); "
                           f"name the wheels in the model file's [bag] {which}")
        return names.index(name)


def _joint_rows(reader, conns, msgtype: str, joints: _Joints):
    ns, left, right = [], [], []
    for k, (_, _, raw) in enumerate(reader.messages(connections=conns)):
        msg = reader.deserialize(raw, msgtype)
        ns.append(_stamp_ns(msg.header))
        lt, rt = joints.positions(msg, k)
        left.append(lt)
        right.append(rt)
    return (np.array(ns, dtype=np.int64), np.array(left, dtype=float),
            np.array(right, dtype=float))


def _pose_rows(reader, conns, msgtype: str):
    ns, pose = [], []
    odometry = msgtype == "nav_msgs/msg/Odometry"
    for _, _, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, msgtype)
        p = msg.pose.pose if odometry else msg.pose
        ns.append(_stamp_ns(msg.header))
        pose.append((float(p.position.x), float(p.position.y), _yaw(p.orientation)))
    return np.array(ns, dtype=np.int64), np.array(pose, dtype=float).reshape(-1, 3)


def _cmd_rows(reader, conns, msgtype: str):
    ns, cmd = [], []
    for _, t, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, msgtype)
        ns.append(int(t))
        cmd.append((float(msg.linear.x), float(msg.angular.z)))
    return np.array(ns, dtype=np.int64), np.array(cmd, dtype=float).reshape(-1, 2)


def _connections(reader, source: str, role: str, topic: str):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({c.topic for c in reader.connections})
        raise BagError(f"{source}: no topic {topic} (--topics {role}); the bag has "
                       f"{', '.join(have) if have else 'no topics'}")
    types = {c.msgtype for c in conns}
    msgtype = types.pop()
    if types or msgtype not in MESSAGE_TYPES[role]:
        raise BagError(f"{source}: topic {topic} is {msgtype}; --topics {role} needs "
                       f"{' or '.join(MESSAGE_TYPES[role])}")
    if sum(c.msgcount for c in conns) == 0:
        raise BagError(f"{source}: topic {topic} (--topics {role}) has no messages")
    return conns, msgtype


def read_bag_series(path: str | Path, topics: Mapping[str, str], *,
                    joints: BagJoints = BagJoints()) -> BagSeries:
    """Read the topics of ``topics`` (role -> topic) from the bag at ``path``.

    Raises
    ------
    BagError
        one line naming the file: see the module docstring.
    """
    p = Path(path)
    source = str(p)
    if not p.exists():
        raise BagError(f"{source}: bag not found")
    if not is_bag(p):
        raise BagError(f"{source}: not a ROS 2 bag (a directory with metadata.yaml, or a "
                       ".mcap or .db3 file)")
    AnyReader, typestore = _rosbags()
    empty1, empty2 = np.zeros(0, dtype=np.int64), np.zeros(0)
    out = dict(joint_ns=empty1, joint_left=empty2, joint_right=empty2, gt_ns=empty1,
               gt_pose=np.zeros((0, 3)), cmd_ns=empty1, cmd=np.zeros((0, 2)))
    try:
        with AnyReader([p], default_typestore=typestore) as reader:
            found = {role: _connections(reader, source, role, topic)  # every topic checked
                     for role, topic in topics.items()}               # before any is read
            for role, topic in topics.items():
                conns, msgtype = found[role]
                if role == "joint_states":
                    out["joint_ns"], out["joint_left"], out["joint_right"] = _joint_rows(
                        reader, conns, msgtype, _Joints(joints, source, topic))
                elif role == "ground_truth":
                    out["gt_ns"], out["gt_pose"] = _pose_rows(reader, conns, msgtype)
                else:
                    out["cmd_ns"], out["cmd"] = _cmd_rows(reader, conns, msgtype)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - the reader's many failure types: one line
        raise BagError(f"{source}: cannot read the bag ({exc.__class__.__name__}: "
                       f"{_reason(exc)})") from None
    return BagSeries(source, sha256=log_sha256(p), **out)


# --------------------------------------------------------------------------- checks

def _check_stamps(ns: np.ndarray, source: str, topic: str) -> None:
    back = np.flatnonzero(np.diff(ns) <= 0)
    if back.size:
        k = int(back[0]) + 1
        raise BagError(f"{source}: {topic} message {k}: header stamp {ns[k] * 1e-9:.9f} s is "
                       f"not after the previous message's {ns[k - 1] * 1e-9:.9f} s (time must "
                       "increase)")


def _check_finite(a: np.ndarray, source: str, topic: str, what: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.flatnonzero(bad.reshape(a.shape[0], -1).any(axis=1))[0])
        raise BagError(f"{source}: {topic} message {k}: {what} is not finite")


def _counts(series: BagSeries, joints: BagJoints, geometry: Geometry, topic: str
            ) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) as encoder counts: int64 for ticks, fractional counts for radians."""
    left, right = series.joint_left, series.joint_right
    _check_finite(np.column_stack([left, right]), series.source, topic, "a wheel position")
    if joints.units == "rad":
        k = float(geometry.ticks_per_rev) / (2.0 * math.pi)
        return left * k, right * k
    for name, v in (("left_joint", left), ("right_joint", right)):
        bad = (v != np.round(v)) | (np.abs(v) >= 2.0 ** 53)
        if bad.any():
            i = int(np.argmax(bad))
            raise BagError(f"{series.source}: {topic} message {i}: position {float(v[i])!r} of "
                           f"{getattr(joints, name)!r} is not an integer counter value "
                           "([bag] units = \"ticks\"; wheel angles are units = \"rad\")")
    return left.astype(np.int64), right.astype(np.int64)


def _ground_truth_at(series: BagSeries, t_ns: np.ndarray, topic: str) -> np.ndarray:
    """(n, 3) ground truth at ``t_ns``: interpolated within :data:`GT_MAX_GAP`, else NaN."""
    out = np.full((t_ns.size, 3), np.nan)
    g_ns, pose = series.gt_ns, series.gt_pose
    if g_ns.size == 0:
        return out
    _check_stamps(g_ns, series.source, topic)
    _check_finite(pose, series.source, topic, "the pose")
    rel = (g_ns - g_ns[0]).astype(float)
    x = (t_ns - g_ns[0]).astype(float)
    j = np.searchsorted(g_ns, t_ns, side="left")  # g_ns[j-1] < t <= g_ns[j]
    exact = (j < g_ns.size) & (g_ns[np.minimum(j, g_ns.size - 1)] == t_ns)
    out[exact] = pose[j[exact]]
    if g_ns.size > 1:
        gap = GT_MAX_GAP * float(np.median(np.diff(g_ns)))
        inside = ~exact & (j > 0) & (j < g_ns.size)
        jj = j[inside]
        near = (g_ns[jj] - g_ns[jj - 1]) <= gap
        rows = np.flatnonzero(inside)[near]
        jj = jj[near]
        theta = np.unwrap(pose[:, 2])
        w = (x[rows] - rel[jj - 1]) / (rel[jj] - rel[jj - 1])
        for c, col in enumerate((pose[:, 0], pose[:, 1], theta)):
            out[rows, c] = col[jj - 1] + w * (col[jj] - col[jj - 1])
    return out


def _joint_times(series: BagSeries, topic: str, need: int) -> np.ndarray:
    if series.joint_ns.size < need:
        raise BagError(f"{series.source}: {topic} has {series.joint_ns.size} message(s); a log "
                       f"needs at least {need}")
    _check_stamps(series.joint_ns, series.source, topic)
    return series.joint_ns


# --------------------------------------------------------------------------- the two logs

def read_drive_bag(path: str | Path, topics: Mapping[str, str], *, joints: BagJoints,
                   geometry: Geometry):
    """A driving log for ``calibrate --logs`` from a bag: ``topics`` needs ``joint_states``
    and ``ground_truth``; ``geometry`` gives ``ticks_per_rev`` (wheel angles become counts).

    Returns
    -------
    chairpilot.design.calibration.driving.DriveLog
    """
    from chairpilot.design.calibration.driving import DriveLog

    topics = _only(topics, ("joint_states", "ground_truth"), "calibrate --logs")
    s = read_bag_series(path, topics, joints=joints)
    t_ns = _joint_times(s, topics["joint_states"], 2)
    left, right = _counts(s, joints, geometry, topics["joint_states"])
    gt = _ground_truth_at(s, t_ns, topics["ground_truth"])
    if not np.isfinite(gt).all(axis=1).any():
        raise BagError(f"{s.source}: no ground-truth pose of {topics['ground_truth']} falls "
                       f"within the joint states of {topics['joint_states']} (are both stamped "
                       "on the same clock?)")
    t = (t_ns - t_ns[0]).astype(float) / 1e9
    used = (("t", f"{topics['joint_states']} header.stamp"),
            ("ticks_left", f"{topics['joint_states']} {joints.left_joint}"),
            ("ticks_right", f"{topics['joint_states']} {joints.right_joint}"),
            ("x_gt", f"{topics['ground_truth']} x"), ("y_gt", f"{topics['ground_truth']} y"),
            ("theta_gt", f"{topics['ground_truth']} yaw"))
    return DriveLog(s.source, t, left, right, gt, used)


def read_experiment_bag(path: str | Path, topics: Mapping[str, str], *, joints: BagJoints,
                        geometry: Geometry):
    """An experiment for ``identify --logs`` from a bag: ``topics`` needs ``joint_states`` and
    ``cmd``; ``geometry`` turns the wheel angles into (v, w).

    Returns
    -------
    chairpilot.design.identification.identifier.Experiment (checked as :func:`chairpilot.design.identification.identifier.read_experiment` checks a
    CSV log).
    """
    from chairpilot.design.identification.identifier import MIN_DURATION_S, Experiment

    topics = _only(topics, ("joint_states", "cmd"), "identify --logs")
    s = read_bag_series(path, topics, joints=joints)
    js, cmd_topic = topics["joint_states"], topics["cmd"]
    t_ns = _joint_times(s, js, 3)
    angle = _wheel_angles(s, joints, geometry, js)
    t = (t_ns[1:] - t_ns[1]).astype(float) / 1e9
    ts = _uniform_period(t_ns, t, s.source, js)
    d_left, d_right = np.diff(angle[0]), np.diff(angle[1])
    g = geometry
    v = (g.d_right * d_right + g.d_left * d_left) / (4.0 * ts)
    w = (g.d_right * d_right - g.d_left * d_left) / (2.0 * g.wheelbase * ts)
    u = _held_inputs(s, t_ns, ts, cmd_topic, js)
    exp = Experiment(source=s.source, t=t, u=u, y=np.column_stack([v, w]), ts=ts,
                     sha256=s.sha256)
    if exp.duration < MIN_DURATION_S:
        raise BagError(f"{s.source}: {exp.duration:.2f} s of data ({exp.n} periods of {js}); "
                       f"at least {MIN_DURATION_S:g} s are needed")
    return exp


def _uniform_period(t_ns: np.ndarray, t: np.ndarray, source: str, topic: str) -> float:
    """The period [s] of the rows ``t`` [s] (the median step, as identify takes a CSV log's);
    refuses non-uniform stamps (``t_ns``, the anchor included) as identify refuses a CSV log's
    time column."""
    from chairpilot.design.identification.identifier import UNIFORM_RTOL

    dt = np.diff(t_ns)
    ts_ns = float(np.median(dt))
    bad = np.flatnonzero(np.abs(dt - ts_ns) > UNIFORM_RTOL * ts_ns)
    if bad.size:
        k = int(bad[0]) + 1
        raise BagError(f"{source}: {topic} message {k}: stamp step {dt[k - 1] / 1e9:.6g} s "
                       f"differs from the period {ts_ns / 1e9:.6g} s (non-uniform sampling)")
    return float(np.median(np.diff(t)))


def _wheel_angles(s: BagSeries, joints: BagJoints, geometry: Geometry, topic: str
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) wheel angles [rad], the counters unwrapped per counter_bits."""
    left, right = _counts(s, joints, geometry, topic)
    if joints.units == "rad":
        return s.joint_left, s.joint_right  # the angles exactly as given
    k = 2.0 * math.pi / float(geometry.ticks_per_rev)
    m = 1 << int(geometry.counter_bits)
    half = m >> 1

    def unwrap(c: np.ndarray) -> np.ndarray:
        d = (np.diff(c) + half) % m - half
        return np.concatenate([[0], np.cumsum(d)]).astype(float) * k

    return unwrap(left), unwrap(right)


def _held_inputs(s: BagSeries, t_ns: np.ndarray, ts: float, topic: str, js: str) -> np.ndarray:
    """(n-1, 2): for the period starting at joint state k (k >= 1) the last Twist received
    before the next one's stamp; zero before the first Twist."""
    if s.cmd_ns.size == 0:
        raise BagError(f"{s.source}: topic {topic} has no messages")
    _check_finite(s.cmd, s.source, topic, "the twist")
    order = np.argsort(s.cmd_ns, kind="stable")
    c_ns, cmd = s.cmd_ns[order], s.cmd[order]
    if c_ns[-1] < t_ns[0] or c_ns[0] > t_ns[-1]:
        raise BagError(f"{s.source}: the twists of {topic} (received {c_ns[0] * 1e-9:.3f} to "
                       f"{c_ns[-1] * 1e-9:.3f} s) do not overlap the header stamps of {js} "
                       f"({t_ns[0] * 1e-9:.3f} to {t_ns[-1] * 1e-9:.3f} s): the bag's receive "
                       "time and the stamps must be on the same clock")
    ends = np.concatenate([t_ns[2:], [t_ns[-1] + int(round(ts * 1e9))]])
    j = np.searchsorted(c_ns, ends, side="left") - 1  # last c_ns < end
    u = np.zeros((ends.size, 2))
    have = j >= 0
    u[have] = cmd[j[have]]
    return u


def _only(topics: Mapping[str, str], roles: Iterable[str], command: str) -> dict[str, str]:
    roles = tuple(roles)
    missing = [r for r in roles if r not in topics]
    if missing:
        raise BagError(f"option --topics: {command} reads a bag with "
                       + " ".join(f"{r}=/topic" for r in roles)
                       + f" ({missing[0]} is missing)")
    extra = [r for r in topics if r not in roles]
    if extra:
        raise BagError(f"option --topics: {command} does not use {extra[0]} (it reads "
                       f"{', '.join(roles)})")
    return {r: topics[r] for r in roles}


# --------------------------------------------------------------------------- the commands' logs

def load_bag_joints(model: str | Path | None) -> BagJoints:
    """The ``[bag]`` section of the model file at ``model`` (its defaults for None or a file
    without it). The file is expected to be valid TOML (its loader has read it)."""
    import tomllib

    from chairpilot.runtime.model import bag_joints

    if model is None:
        return BagJoints()
    try:
        doc = tomllib.loads(Path(model).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BagError(f"{model}: cannot read the model file ({exc.__class__.__name__})") \
            from None
    return bag_joints(doc, source=str(model))


def _split(paths: Sequence[str | Path], topics: Sequence[str] | None, roles: Sequence[str],
           command: str) -> tuple[list[bool], dict[str, str]]:
    bags = [is_bag(p) for p in paths]
    if topics and not any(bags):
        raise BagError(f"option --topics: maps the topics of ROS 2 bags, but none of the logs "
                       f"of {command} is a bag (a directory with metadata.yaml, a .mcap or .db3 "
                       "file)")
    return bags, (parse_topics(topics, needed=roles, allowed=roles) if any(bags) else {})


def read_drive_logs(paths: Sequence[str | Path], *, topics: Sequence[str] | None,
                    model: str | Path | None, geometry: Geometry) -> list:
    """The logs of ``calibrate --logs``: CSV files and bags (``topics``: the ``--topics``
    items; ``model``: the model file with ``[bag]``; ``geometry``: its encoder)."""
    from chairpilot.design.calibration.driving import read_drive_log

    roles = ("joint_states", "ground_truth")
    bags, roles_topics = _split(paths, topics, roles, "calibrate --logs")
    joints = load_bag_joints(model) if any(bags) else BagJoints()
    return [read_drive_bag(p, roles_topics, joints=joints, geometry=geometry) if b
            else read_drive_log(p) for p, b in zip(paths, bags)]


def read_experiments(paths: Sequence[str | Path], *, topics: Sequence[str] | None,
                     joints: BagJoints, geometry: Geometry) -> list:
    """The logs of ``identify --logs`` / ``--validate``: CSV files and bags (``joints``,
    ``geometry``: the base model's ``[bag]`` and ``[geometry]``)."""
    from chairpilot.design.identification.identifier import read_experiment

    bags, roles_topics = _split(paths, topics, ("joint_states", "cmd"), "identify --logs")
    return [read_experiment_bag(p, roles_topics, joints=joints, geometry=geometry) if b
            else read_experiment(p) for p, b in zip(paths, bags)]
