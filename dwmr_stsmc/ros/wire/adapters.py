"""Messages <-> core types: the only place that knows both (no node, no rclpy.init).

Conventions: SI units, REP 103 (x forward, z up, yaw counter-clockwise), REP 105 frames
``odom`` and ``base_link``; time as integer nanoseconds. A message that cannot be used
raises :class:`BadMessage` with the reason, which nodes log and count.

``controller_state`` (std_msgs/Float64MultiArray): one dimension whose label is the
comma-separated field names :data:`~dwmr_stsmc.bag.state.STATE_FIELDS`, stated with their
meaning and the exact integer-nanosecond time in :mod:`dwmr_stsmc.bag.state`; the node's
:class:`~dwmr_stsmc.ros.nodes.control_loop.ControlLoop` gives the values of each tick.

A serialized reference Path is read in place by the bag layer's CDR reader
(:func:`dwmr_stsmc.bag.decode.path_columns`); headings and quaternions convert with
:func:`dwmr_stsmc.core.geometry.quaternion_to_yaw` and ``yaw_to_quaternion``.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from dwmr_stsmc.bag.decode import path_columns
from dwmr_stsmc.bag.errors import CdrError
from dwmr_stsmc.bag.state import STATE_FIELDS, STATE_LABEL
from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.geometry import quaternion_to_yaw, yaw_to_quaternion
from dwmr_stsmc.core.timed_path import PathError, TimedPath
from dwmr_stsmc.ros.nodes.control_status import OdomSample

QUATERNION_TOLERANCE = 1e-3  # |q| may differ from 1 by this much (float32 round trips)


class BadMessage(DwmrError, ValueError):
    """A message with content the nodes refuse (non-finite, non-unit quaternion, ...)."""


# --- time -----------------------------------------------------------------------------

def time_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(t_ns: int) -> Time:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def fill_header(header, t_ns: int, frame_id: str) -> None:
    """Stamp a std_msgs/Header in place (a reused message keeps its frame string)."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    if header.frame_id != frame_id:
        header.frame_id = frame_id


# --- orientation ----------------------------------------------------------------------

def yaw_from_msg(q) -> float:
    """Yaw of a quaternion message; :class:`BadMessage` if it is not finite or not unit."""
    return _checked_yaw(q.x, q.y, q.z, q.w)


def _checked_yaw(x: float, y: float, z: float, w: float) -> float:
    if not all(math.isfinite(c) for c in (x, y, z, w)):
        raise BadMessage(f"non-finite quaternion {(x, y, z, w)!r}")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise BadMessage(f"quaternion of norm {norm:.6g} is not a rotation")
    return quaternion_to_yaw(x, y, z, w)


def _set_orientation(msg_q, yaw: float) -> None:
    msg_q.x, msg_q.y, msg_q.z, msg_q.w = yaw_to_quaternion(yaw)


# --- odometry -------------------------------------------------------------------------

def odometry_from_msg(msg: OdometryMsg) -> OdomSample:
    """The pose and body-frame twist of an odometry message, checked."""
    p = msg.pose.pose.position
    tw = msg.twist.twist
    q = msg.pose.pose.orientation
    return _odom_sample(time_to_ns(msg.header.stamp), p.x, p.y, q.x, q.y, q.z, q.w,
                        tw.linear.x, tw.angular.z, msg.header.frame_id, msg.child_frame_id)


def _odom_sample(t_ns, x, y, qx, qy, qz, qw, v, w, frame_id, child_frame_id) -> OdomSample:
    values = (x, y, v, w)
    if not all(math.isfinite(c) for c in values):
        raise BadMessage(f"non-finite odometry {values!r}")
    return OdomSample(t_ns, float(x), float(y), _checked_yaw(qx, qy, qz, qw), float(v),
                      float(w), frame_id, child_frame_id)


def odometry_msg(t_ns: int, x: float, y: float, theta: float, v: float, w: float, *,
                 frame_id: str = "odom", child_frame_id: str = "base_link",
                 out: OdometryMsg | None = None) -> OdometryMsg:
    """nav_msgs/Odometry: pose in ``frame_id``, twist in ``child_frame_id`` (REP 105).

    ``out`` is filled in place (publishers reuse one message: building an Odometry
    with its two covariance arrays costs more than publishing it).
    """
    msg = OdometryMsg() if out is None else out
    fill_header(msg.header, t_ns, frame_id)
    if msg.child_frame_id != child_frame_id:
        msg.child_frame_id = child_frame_id
    pose = msg.pose.pose
    pose.position.x = float(x)
    pose.position.y = float(y)
    _set_orientation(pose.orientation, theta)
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(w)
    return msg


# --- commands -------------------------------------------------------------------------

def twist_msg(v: float, w: float, *, stamped: bool = False, stamp_ns: int = 0,
              frame_id: str = "base_link", out=None):
    """geometry_msgs/Twist, or TwistStamped with ``stamp_ns`` and ``frame_id``
    (``out``: a message of the right type to fill in place)."""
    if not stamped:
        twist = Twist() if out is None else out
        twist.linear.x = float(v)
        twist.angular.z = float(w)
        return twist
    msg = TwistStamped() if out is None else out
    fill_header(msg.header, stamp_ns, frame_id)
    msg.twist.linear.x = float(v)
    msg.twist.angular.z = float(w)
    return msg


def twist_from_msg(msg) -> tuple[float, float, int | None]:
    """``(v, w, stamp_ns or None)`` of a Twist or TwistStamped (values unchecked)."""
    if isinstance(msg, TwistStamped):
        return float(msg.twist.linear.x), float(msg.twist.angular.z), time_to_ns(msg.header.stamp)
    return float(msg.linear.x), float(msg.angular.z), None


# --- the reference path ---------------------------------------------------------------

def path_msg(stamps_ns, x, y, yaw, *, frame_id: str = "odom", stamp_ns: int = 0) -> Path:
    """nav_msgs/Path whose poses carry their due times in ``header.stamp``."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = ns_to_time(stamp_ns)
    _, _, qz, qw = yaw_to_quaternion(np.asarray(yaw, dtype=float).reshape(-1))
    poses = []
    for t, px, py, oz, ow in zip(np.asarray(stamps_ns).tolist(), np.asarray(x).tolist(),
                                 np.asarray(y).tolist(), qz.tolist(), qw.tolist(), strict=True):
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp = ns_to_time(t)
        pose.pose.position.x = px
        pose.pose.position.y = py
        pose.pose.orientation.z = oz
        pose.pose.orientation.w = ow
        poses.append(pose)
    msg.poses = poses
    return msg


def _timed_path(stamps, x, y, yaw, frame_id: str) -> TimedPath:
    """The Path's poses as a :class:`TimedPath` (relative if the first stamp is zero:
    :func:`dwmr_stsmc.core.timed_path.stamps_are_relative`)."""
    try:
        return TimedPath(stamps, x, y, yaw, frame_id=frame_id)
    except PathError as err:
        raise BadMessage(str(err)) from err


def path_from_msg(msg: Path) -> TimedPath:
    """A :class:`TimedPath` from a Path (each pose due at its ``header.stamp``)."""
    if not msg.poses:
        raise BadMessage("the reference path is empty")
    stamps = np.fromiter((time_to_ns(p.header.stamp) for p in msg.poses), dtype=np.int64,
                         count=len(msg.poses))
    xs = np.fromiter((p.pose.position.x for p in msg.poses), dtype=float, count=len(msg.poses))
    ys = np.fromiter((p.pose.position.y for p in msg.poses), dtype=float, count=len(msg.poses))
    yaws = np.empty(len(msg.poses))
    for i, p in enumerate(msg.poses):
        try:
            yaws[i] = yaw_from_msg(p.pose.orientation)
        except BadMessage as err:
            raise BadMessage(f"pose {i} of the reference path: {err}") from err
    return _timed_path(stamps, xs, ys, yaws, msg.header.frame_id)


def plan_from_msg(msg: Path):
    """The poses of an untimed plan (their stamps ignored) as a
    :class:`dwmr_stsmc.ros.nodes.follow_logic.Plan`; :class:`BadMessage` names a pose whose
    orientation is not a rotation (non-finite positions are the plan check's to refuse)."""
    from dwmr_stsmc.ros.nodes.follow_logic import Plan

    n = len(msg.poses)
    xy = np.empty((n, 2))
    yaw = np.empty(n)
    for i, p in enumerate(msg.poses):
        xy[i] = (p.pose.position.x, p.pose.position.y)
        try:
            yaw[i] = yaw_from_msg(p.pose.orientation)
        except BadMessage as err:
            raise BadMessage(f"pose {i} of the plan: {err}") from err
    return Plan(msg.header.frame_id, xy, yaw)


def path_from_cdr(data: bytes) -> TimedPath:
    """:func:`path_from_msg` of a serialized ``nav_msgs/Path`` (a raw subscription's bytes).

    Turning a long Path into Python message objects takes about 15 us a pose (65 ms for a
    60 s reference at 20 ms, 0.2 s at the reference node's 300 s horizon), during which
    the controller's executor runs no tick. When every pose's frame id has the same length
    -- as in any Path this package or a planner publishes -- the poses lie at a fixed stride
    in the CDR (little endian, XCDR1) and numpy reads them where they are
    (:func:`dwmr_stsmc.bag.decode.path_columns`). Anything else,
    and any pose that is not finite or not a rotation, takes the slow way
    (``deserialize_message`` and :func:`path_from_msg`, which names the bad pose).
    """
    try:
        cols = path_columns(data)
    except CdrError:
        cols = None
    if cols is not None:
        x, y, qx, qy, qz, qw = cols.x, cols.y, cols.qx, cols.qy, cols.qz, cols.qw
        with np.errstate(over="ignore", invalid="ignore"):   # huge or NaN: refused below
            norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if (np.all(np.isfinite(x)) and np.all(np.isfinite(y))
                and np.all(np.abs(norm - 1.0) <= QUATERNION_TOLERANCE)):
            return _timed_path(cols.stamps_ns, x, y, quaternion_to_yaw(qx, qy, qz, qw),
                               cols.frame_id)
    from rclpy.serialization import deserialize_message

    try:
        msg = deserialize_message(data, Path)
    except Exception as err:  # noqa: BLE001 - rclpy raises bare exceptions for bad CDR
        raise BadMessage(f"the reference is not a valid nav_msgs/Path: {err}") from err
    return path_from_msg(msg)


# --- controller internals and diagnostics ---------------------------------------------

def controller_state_msg(values, out: Float64MultiArray | None = None) -> Float64MultiArray:
    """std_msgs/Float64MultiArray with :data:`STATE_FIELDS` (:mod:`dwmr_stsmc.bag.state`)."""
    msg = out
    if msg is None:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=len(STATE_FIELDS),
                                              stride=len(STATE_FIELDS))]
    msg.data = [float(v) for v in values]
    return msg


def controller_state_from_msg(msg: Float64MultiArray) -> dict:
    """The fields of a controller_state message by name (labels read from the layout)."""
    if not msg.layout.dim:
        raise BadMessage("controller_state without a layout")
    names = msg.layout.dim[0].label.split(",")
    if len(names) != len(msg.data):
        raise BadMessage(f"controller_state has {len(msg.data)} values for {len(names)} labels")
    return dict(zip(names, msg.data, strict=True))


LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def _fmt(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return repr(round(value, 9)) if math.isfinite(value) else str(value)
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)


def diagnostics_msg(stamp_ns: int, name: str, level: str, message: str, values: dict, *,
                    hardware_id: str = "powerbot") -> DiagnosticArray:
    """A DiagnosticArray with one status; ``values`` become key/value strings."""
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=hardware_id,
                              values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.status = [status]
    return msg


def diagnostics_values(msg: DiagnosticArray, name_contains: str) -> dict | None:
    """The key/values (floats where they parse) of the first status whose name matches."""
    for status in msg.status:
        if name_contains in status.name:
            level = status.level
            level = int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)
            out = {"_level": level, "_message": status.message}
            for kv in status.values:
                try:
                    out[kv.key] = float(kv.value)
                except ValueError:
                    out[kv.key] = kv.value
            return out
    return None
