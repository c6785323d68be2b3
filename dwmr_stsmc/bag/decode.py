"""Decoding recorded topics into arrays: poses, commands, a timed Path, ``controller_state``.

The few fields evaluation needs (stamp, x, y, yaw, v, w) come straight from the CDR bytes
of all messages at once (:class:`~dwmr_stsmc.bag.cdr.CdrRecords`) -- rosbags' per-message
deserializer is what makes reading slow -- with rosbags' deserializer as the fallback for
anything unusual (ROS 1, big endian, unknown layouts); ``test/test_bag_decode.py`` checks
one against the other. :func:`path_columns` reads a serialized ``nav_msgs/Path`` in place
(header, then a sequence of PoseStamped at one stride): the controller's reference input
(:func:`dwmr_stsmc.ros.wire.adapters.path_from_cdr`) and :func:`decode_path` both use it.
Headings come from :func:`dwmr_stsmc.core.geometry.quaternion_to_yaw`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dwmr_stsmc.bag.cdr import CdrRecords
from dwmr_stsmc.bag.errors import BagError, CdrError
from dwmr_stsmc.bag.reader import Bag, RawTopic
from dwmr_stsmc.bag.state import STATE_TYPE, state_time_ns, time_fields
from dwmr_stsmc.core.geometry import quaternion_to_yaw
from dwmr_stsmc.core.timed_path import stamps_are_relative

POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
              "geometry_msgs/msg/PoseWithCovarianceStamped")
TWIST_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
PATH_TYPE = "nav_msgs/msg/Path"


class PoseSeries(NamedTuple):
    """Planar poses over time: ``t_ns`` (int64), ``x``, ``y``, ``theta`` and, for odometry,
    the body twist ``v``, ``w`` (else ``None``). ``stamped``: times are header stamps."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray | None
    w: np.ndarray | None
    stamped: bool


class CmdSeries(NamedTuple):
    """Velocity commands over time: ``t_ns`` (int64), ``v`` (m/s), ``w`` (rad/s)."""

    t_ns: np.ndarray
    v: np.ndarray
    w: np.ndarray
    stamped: bool


class PathColumns(NamedTuple):
    """The poses of one ``nav_msgs/Path``: stamps (int64 ns), position and orientation
    columns (float arrays, one entry per pose), and the Path's frame id."""

    stamps_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    qx: np.ndarray
    qy: np.ndarray
    qz: np.ndarray
    qw: np.ndarray
    frame_id: str


class StateColumns(NamedTuple):
    """Columns of ``controller_state``: the control instants ``t_ns`` (int64), whether they
    are ``exact`` (:func:`dwmr_stsmc.bag.state.state_time_ns`), and the fields asked for."""

    t_ns: np.ndarray
    exact: bool
    columns: dict


# --- poses and commands ------------------------------------------------------------------

def _fast_poses(raw: RawTopic) -> tuple:
    c = CdrRecords.of_messages(raw.data)
    v = w = None
    if raw.msgtype == "nav_msgs/msg/Odometry":
        t = c.stamp()
        c.skip_string()                       # child_frame_id
        pose = c.take("<f8", 8, 7)            # position xyz, orientation xyzw
        c.skip(8, 36)                         # covariance
        twist = c.take("<f8", 8, 6)
        v, w = twist[:, 0].copy(), twist[:, 5].copy()
    elif raw.msgtype in ("geometry_msgs/msg/PoseStamped",
                         "geometry_msgs/msg/PoseWithCovarianceStamped"):
        t = c.stamp()
        pose = c.take("<f8", 8, 7)
    else:
        raise CdrError(f"no fast decoder for {raw.msgtype}")
    return t, pose, v, w


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _slow_poses(raw: RawTopic, bag: Bag) -> tuple:
    n = len(raw.data)
    t = np.zeros(n, dtype=np.int64)
    pose = np.zeros((n, 7))
    v = w = None
    if raw.msgtype == "nav_msgs/msg/Odometry":
        v, w = np.zeros(n), np.zeros(n)
    for i, data in enumerate(raw.data):
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if raw.msgtype == "nav_msgs/msg/Odometry":
            p = msg.pose.pose
            v[i], w[i] = msg.twist.twist.linear.x, msg.twist.twist.angular.z
        elif raw.msgtype == "geometry_msgs/msg/PoseStamped":
            p = msg.pose
        else:                                 # PoseWithCovarianceStamped
            p = msg.pose.pose
        t[i] = _stamp_ns(msg.header)
        pose[i] = (p.position.x, p.position.y, p.position.z, p.orientation.x,
                   p.orientation.y, p.orientation.z, p.orientation.w)
    return t, pose, v, w


def decode_poses(raw: RawTopic, bag: Bag, *, fast: bool = True) -> PoseSeries:
    """Poses of an Odometry / PoseStamped / PoseWithCovarianceStamped topic.

    Times are the header stamps, or the log times if no message carries a stamp.
    """
    if raw.msgtype not in POSE_TYPES:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected one of "
                       f"{', '.join(POSE_TYPES)}")
    if not raw.data:
        return PoseSeries(*(np.zeros(0),) * 4, None, None, False)
    try:
        if not (fast and raw.cdr):
            raise CdrError("slow path requested")
        t, pose, v, w = _fast_poses(raw)
    except CdrError:
        t, pose, v, w = _slow_poses(raw, bag)
    stamped = bool(np.any(t != 0))
    theta = quaternion_to_yaw(pose[:, 3], pose[:, 4], pose[:, 5], pose[:, 6])
    return PoseSeries(t if stamped else raw.log_ns.copy(), pose[:, 0].copy(), pose[:, 1].copy(),
                      theta, v, w, stamped)


def _fast_twists(raw: RawTopic) -> tuple:
    c = CdrRecords.of_messages(raw.data)
    stamped = raw.msgtype.endswith("TwistStamped")
    t = c.stamp() if stamped else np.zeros(len(raw.data), dtype=np.int64)
    twist = c.take("<f8", 8, 6)
    return t, twist[:, 0].copy(), twist[:, 5].copy()


def _slow_twists(raw: RawTopic, bag: Bag) -> tuple:
    n = len(raw.data)
    stamped = raw.msgtype.endswith("TwistStamped")
    t = np.zeros(n, dtype=np.int64)
    v, w = np.zeros(n), np.zeros(n)
    for i, data in enumerate(raw.data):
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if stamped:
            t[i] = _stamp_ns(msg.header)
            msg = msg.twist
        v[i], w[i] = msg.linear.x, msg.angular.z
    return t, v, w


def decode_twists(raw: RawTopic, bag: Bag, *, fast: bool = True) -> CmdSeries:
    """Commands of a Twist (log times) or TwistStamped (header stamps) topic."""
    if raw.msgtype not in TWIST_TYPES:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected geometry_msgs/Twist "
                       "or TwistStamped")
    stamped_type = raw.msgtype.endswith("TwistStamped")
    if not raw.data:
        return CmdSeries(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), False)
    try:
        if not (fast and raw.cdr):
            raise CdrError("slow path requested")
        t, v, w = _fast_twists(raw)
    except CdrError:
        t, v, w = _slow_twists(raw, bag)
    stamped = stamped_type and bool(np.any(t != 0))
    return CmdSeries(t if stamped else raw.log_ns.copy(), v, w, stamped)


# --- the reference Path ------------------------------------------------------------------

def _pose_stamped(r: CdrRecords) -> tuple:
    """``geometry_msgs/PoseStamped``: stamps (ns) and the 7 doubles (position xyz,
    orientation xyzw) of every record."""
    return r.stamp(), r.take("<f8", 8, 7)


def path_columns(data) -> PathColumns:
    """The poses of a serialized ``nav_msgs/Path``, read where they lie in the CDR.

    When every pose's frame id has the same length -- as in any Path this package or a
    planner publishes -- the poses after the first lie at one stride (the first may be
    padded differently: it follows the header's frame id) and numpy reads each field of
    all of them at once. :class:`CdrError` for anything else (big endian, no poses, frame
    ids of different lengths, bytes after the last pose): read those with a deserializer.
    """
    r = CdrRecords.of_message(data)
    r.skip(4, 2)                              # the Path's own stamp
    frame_id = r.string()
    count = int(r.take("<u4", 4)[0, 0])
    if count == 0:
        raise CdrError("a Path without poses")
    t0, first = _pose_stamped(r)
    rest = None
    end = r.offset                            # 8-aligned: every later pose is padded alike
    if count > 1:
        start = end
        _pose_stamped(r)                      # the second pose gives the stride
        stride = r.offset - start
        rest = r.repeat(start, count - 1, stride)
        end = start + (count - 1) * stride
    if end != r.size:
        raise CdrError("the poses do not end where the message does")
    stamps = np.empty(count, dtype=np.int64)
    cols = np.empty((7, count))
    stamps[0], cols[:, 0] = t0[0], first[0]
    if rest is not None:
        stamps[1:], values = _pose_stamped(rest)
        cols[:, 1:] = values.T
    x, y, _, qx, qy, qz, qw = cols
    return PathColumns(stamps, x, y, qx, qy, qz, qw, frame_id)


def decode_path(raw: RawTopic, bag: Bag, *, index: int = -1) -> PoseSeries:
    """A time-parameterised ``nav_msgs/Path`` (one message, the last by default).

    Each pose is due at its ``header.stamp``. If the first stamp is zero the stamps are
    relative (:func:`dwmr_stsmc.core.timed_path.stamps_are_relative`); evaluation reads
    them from the message's log time, an approximation: the controller starts such a
    reference at its first tick with the reference and fresh odometry, a little later.
    """
    if raw.msgtype != PATH_TYPE:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected nav_msgs/Path")
    if not raw.data:
        raise BagError(f"topic {raw.name} has no messages")
    data = raw.data[index]
    try:
        if not raw.cdr:
            raise CdrError("ROS 1 serialization")
        t, x, y, qx, qy, qz, qw, _ = path_columns(data)
    except CdrError:
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        t = np.array([_stamp_ns(p.header) for p in msg.poses], dtype=np.int64)
        pose = np.array([(p.pose.position.x, p.pose.position.y, p.pose.orientation.x,
                          p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w)
                         for p in msg.poses]).reshape(-1, 6)
        x, y, qx, qy, qz, qw = pose.T
    if t.size < 2:
        raise BagError(f"the path on {raw.name} has {t.size} pose(s); need at least two")
    if stamps_are_relative(t[0]):
        t = t + int(raw.log_ns[index])
    return PoseSeries(t, x, y, quaternion_to_yaw(qx, qy, qz, qw), None, None, True)


# --- controller_state --------------------------------------------------------------------

def decode_controller_state(raw: RawTopic, bag: Bag, *,
                            names=("x_e", "v_cmd", "w_cmd", "odom_age"),
                            optional=()) -> StateColumns:
    """The control instants and the columns ``names`` of the controller node's
    ``controller_state`` (:mod:`dwmr_stsmc.bag.state`: fields named by the label of its one
    dimension), as float arrays; older bags' float time ``t`` gives inexact instants. Of the
    columns ``optional``, those the bag's layout has (fields added since some were made)."""
    if raw.msgtype != STATE_TYPE:
        raise BagError(f"topic {raw.name} has type {raw.msgtype}; expected {STATE_TYPE}")
    rows, wanted, timed = [], None, False
    for data in raw.data:
        msg = bag.deserialize(data, raw.msgtype, raw.cdr)
        if not msg.layout.dim:
            raise BagError(f"{raw.name}: a message without layout labels")
        labels = msg.layout.dim[0].label.split(",")
        if wanted is None:
            timed = bool(time_fields(labels))
            wanted = (*time_fields(labels), *names, *(n for n in optional if n in labels))
        missing = [n for n in wanted if n not in labels]
        if missing or len(labels) != len(msg.data) or not timed:
            raise BagError(f"{raw.name}: labels {labels} lack {missing or 'a time'} or do not "
                           "match the data")
        rows.append([msg.data[labels.index(n)] for n in wanted])
    if wanted is None:
        return StateColumns(np.zeros(0, dtype=np.int64), True, {n: np.zeros(0) for n in names})
    a = np.array(rows, dtype=float).reshape(-1, len(wanted))
    columns = {n: a[:, i] for i, n in enumerate(wanted)}
    t_ns, exact = state_time_ns(columns)
    kept = {n: columns[n] for n in names}
    kept.update({n: columns[n] for n in optional if n in columns})
    return StateColumns(t_ns, exact, kept)


__all__ = ["CmdSeries", "PATH_TYPE", "POSE_TYPES", "PathColumns", "PoseSeries", "StateColumns",
           "TWIST_TYPES", "decode_controller_state", "decode_path", "decode_poses",
           "decode_twists", "path_columns"]
