"""The messages of every tick as CDR bytes: read where the fields lie, built by patching.

Nodes take and publish these at every control period (three odometry samples, a command,
the reference sample, ``controller_state``, ``/clock``, the lockstep's instant); a Python
message object costs more to build than DDS takes to carry it. The readers (``struct`` at
the fields' offsets in plain little-endian CDR) fall back to ``deserialize_message`` for
anything else, and then to :mod:`dwmr_stsmc.ros.wire.adapters`' message route, whose
results they equal (fuzz tests); the builders patch a serialized template
(:mod:`dwmr_stsmc.ros.wire.patched`) into bytes equal to ``serialize_message`` of the
adapters' message (the instant's, two integers, is packed whole).
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry as OdometryMsg

from dwmr_stsmc.bag.state import STATE_FIELDS
from dwmr_stsmc.core.geometry import yaw_to_quaternion
from dwmr_stsmc.ros.nodes.control_status import OdomSample
from dwmr_stsmc.ros.wire.adapters import (
    BadMessage,
    _odom_sample,
    controller_state_msg,
    odometry_from_msg,
    odometry_msg,
    path_msg,
    twist_from_msg,
    twist_msg,
)
from dwmr_stsmc.ros.wire.patched import PatchedMessage

# --- reading ---------------------------------------------------------------------------

_ODOM_HEAD = struct.Struct("<iII")       # header stamp sec, nanosec, frame_id length
_ODOM_POSE = struct.Struct("<7d")        # position x y z, orientation x y z w
_ODOM_TWIST = struct.Struct("<6d")       # linear x y z, angular x y z (after 36 doubles)


def odometry_from_cdr(data: bytes) -> OdomSample:
    """:func:`odometry_from_msg` of a serialized nav_msgs/Odometry (a raw subscription's
    bytes), read with ``struct`` where the fields lie: the controller takes three a tick,
    and a message object costs 45 us to build against 3 us for this. Plain little-endian
    CDR (what ROS 2 publishes); anything else, or bytes that do not fit, go the slow way
    (``deserialize_message``)."""
    try:
        if data[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        sec, nsec, n = _ODOM_HEAD.unpack_from(data, 4)
        frame_id = data[16:15 + n].decode()
        pos = 4 + ((16 + n - 4 + 3) & ~3)                   # child_frame_id, 4-aligned
        (m,) = struct.unpack_from("<I", data, pos)
        child = data[pos + 4:pos + 3 + m].decode()
        pos = 4 + ((pos + 4 + m - 4 + 7) & ~7)              # the pose, 8-aligned
        x, y, _, qx, qy, qz, qw = _ODOM_POSE.unpack_from(data, pos)
        v, _, _, _, _, w = _ODOM_TWIST.unpack_from(data, pos + 56 + 36 * 8)
        if pos + 56 + 36 * 8 + 48 + 36 * 8 != len(data):
            raise ValueError("not an Odometry's length")
    except (ValueError, struct.error, UnicodeDecodeError):
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(data, OdometryMsg)
        except Exception as err:  # noqa: BLE001 - rclpy raises bare exceptions for bad CDR
            raise BadMessage(f"not a valid nav_msgs/Odometry: {err}") from err
        return odometry_from_msg(msg)
    return _odom_sample(sec * 1_000_000_000 + nsec, x, y, qx, qy, qz, qw, v, w, frame_id,
                        child)


_TWIST = struct.Struct("<6d")             # linear x y z, angular x y z
_STAMP_HEAD = struct.Struct("<iII")       # stamp sec, nanosec, frame_id length


def twist_from_cdr(data: bytes, stamped: bool) -> tuple[float, float, int | None]:
    """:func:`twist_from_msg` of a serialized Twist (or TwistStamped with ``stamped``), read
    with ``struct`` where the fields lie (the simulator takes one a tick; building the
    message object cost it 0.13 ms). Plain little-endian CDR; anything else goes through
    ``deserialize_message``, and bytes that are no such message raise :class:`BadMessage`."""
    try:
        if data[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        stamp, pos = None, 4
        if stamped:
            sec, nsec, n = _STAMP_HEAD.unpack_from(data, 4)
            stamp = sec * 1_000_000_000 + nsec
            pos = 4 + ((12 + n + 7) & ~7)                   # the twist, 8-aligned
        v, _, _, _, _, w = _TWIST.unpack_from(data, pos)
        if pos + 48 != len(data):
            raise ValueError("not the message's length")
        return v, w, stamp
    except (ValueError, struct.error):
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(data, TwistStamped if stamped else Twist)
        except Exception as err:  # noqa: BLE001 - rclpy raises bare exceptions for bad CDR
            raise BadMessage(f"not a valid {'TwistStamped' if stamped else 'Twist'}: "
                             f"{err}") from err
        return twist_from_msg(msg)


# --- building --------------------------------------------------------------------------

_STAMP = {"sec": ("header.stamp.sec", "int32"), "nsec": ("header.stamp.nanosec", "uint32")}


class OdometryCdr:
    """:func:`odometry_msg`'s bytes, built by patching a serialized template (bytes equal to
    ``serialize_message(odometry_msg(...))``; :mod:`dwmr_stsmc.ros.wire.patched`)."""

    def __init__(self, *, frame_id: str = "odom", child_frame_id: str = "base_link") -> None:
        self._patch = PatchedMessage(
            odometry_msg(0, 0.0, 0.0, 0.0, 0.0, 0.0, frame_id=frame_id,
                         child_frame_id=child_frame_id),
            {**_STAMP, "x": ("pose.pose.position.x", float), "y": ("pose.pose.position.y", float),
             "qz": ("pose.pose.orientation.z", float), "qw": ("pose.pose.orientation.w", float),
             "v": ("twist.twist.linear.x", float), "w": ("twist.twist.angular.z", float)})

    def __call__(self, t_ns: int, x: float, y: float, theta: float, v: float, w: float) -> bytes:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        _, _, qz, qw = yaw_to_quaternion(theta)
        return self._patch.cdr(sec=sec, nsec=nsec, x=float(x), y=float(y), qz=qz, qw=qw,
                               v=float(v), w=float(w))


class TwistCdr:
    """:func:`twist_msg`'s bytes (Twist, or TwistStamped with ``stamped``)."""

    def __init__(self, *, stamped: bool = False, frame_id: str = "base_link") -> None:
        if stamped:
            fields = {**_STAMP, "v": ("twist.linear.x", float), "w": ("twist.angular.z", float)}
        else:
            fields = {"v": ("linear.x", float), "w": ("angular.z", float)}
        self._stamped = stamped
        self._patch = PatchedMessage(twist_msg(0.0, 0.0, stamped=stamped, frame_id=frame_id),
                                     fields)

    def __call__(self, v: float, w: float, stamp_ns: int = 0) -> bytes:
        if not self._stamped:
            return self._patch.cdr(v=float(v), w=float(w))
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        return self._patch.cdr(sec=sec, nsec=nsec, v=float(v), w=float(w))


class StateCdr:
    """:func:`controller_state_msg`'s bytes for one row of :data:`STATE_FIELDS`."""

    def __init__(self) -> None:
        n = len(STATE_FIELDS)
        self._names = tuple(f"d{i}" for i in range(n))
        self._patch = PatchedMessage(controller_state_msg([0.0] * n),
                                     {name: (f"data[{i}]", float)
                                      for i, name in enumerate(self._names)})

    def __call__(self, values) -> bytes:
        return self._patch.cdr(**{name: float(v)
                                  for name, v in zip(self._names, values, strict=True)})


_CLOCK = struct.Struct("<iI")             # clock sec, nanosec (after the 4-byte header)


def clock_from_cdr(data: bytes) -> int:
    """The time in ns that rosgraph_msgs/Clock's bytes carry (plain little-endian CDR, as
    ROS 2 publishes it; anything else is a :class:`BadMessage`)."""
    if data[:2] != b"\x00\x01" or len(data) != 4 + _CLOCK.size:
        raise BadMessage(f"not a little-endian rosgraph_msgs/Clock ({len(data)} bytes)")
    sec, nsec = _CLOCK.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


class ClockCdr:
    """rosgraph_msgs/Clock's bytes at ``t_ns``."""

    def __init__(self) -> None:
        from rosgraph_msgs.msg import Clock

        self._patch = PatchedMessage(Clock(), {"sec": ("clock.sec", "int32"),
                                               "nsec": ("clock.nanosec", "uint32")})

    def __call__(self, t_ns: int) -> bytes:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self._patch.cdr(sec=sec, nsec=nsec)


# The lockstep's instant: std_msgs/Int64MultiArray [t_ns, newest odometry stamp ns] with
# an empty layout. Plain little-endian CDR: layout.dim (count 0), layout.data_offset, the
# data's count (2), 4 bytes of padding to the int64s' alignment, the two int64s.
_INSTANT = struct.Struct("<IIIIqq")
_INSTANT_HEAD = b"\x00\x01\x00\x00"


def instant_cdr(t_ns: int, odom_ns: int) -> bytes:
    """The bytes of ``Int64MultiArray(data=[t_ns, odom_ns])`` (the simulator sends one per
    lockstep instant; the padding is zero here, whatever ``serialize_message`` leaves)."""
    return _INSTANT_HEAD + _INSTANT.pack(0, 0, 2, 0, int(t_ns), int(odom_ns))


def instant_from_cdr(data: bytes) -> tuple[int, int]:
    """``(t_ns, odom_ns)`` of a lockstep instant's bytes (:func:`instant_cdr`, or any
    Int64MultiArray of two values); anything else is a :class:`BadMessage`."""
    if data[:4] == _INSTANT_HEAD and len(data) == 4 + _INSTANT.size:
        dims, _, count, _, t_ns, odom_ns = _INSTANT.unpack_from(data, 4)
        if dims == 0 and count == 2:
            return t_ns, odom_ns
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Int64MultiArray

    try:
        values = list(deserialize_message(data, Int64MultiArray).data)
    except Exception as err:  # noqa: BLE001 - rclpy raises bare exceptions for bad CDR
        raise BadMessage(f"not a valid std_msgs/Int64MultiArray: {err}") from err
    if len(values) != 2:
        raise BadMessage(f"a lockstep instant has 2 values (t, odometry stamp), got "
                         f"{len(values)}")
    return int(values[0]), int(values[1])


# --- a whole Path ----------------------------------------------------------------------

_POSE_FIELDS = {"sec": "int32", "nsec": "uint32", "x": float, "y": float, "qz": float,
                "qw": float}
_POSE_PATHS = {"sec": "header.stamp.sec", "nsec": "header.stamp.nanosec",
               "x": "pose.position.x", "y": "pose.position.y", "qz": "pose.orientation.z",
               "qw": "pose.orientation.w"}


@lru_cache(maxsize=8)
def _path_layout(frame_id: str):
    """A three-pose Path in ``frame_id`` patched: its bytes, where its fields lie."""
    fields = {"sec": ("header.stamp.sec", "int32"), "nsec": ("header.stamp.nanosec", "uint32")}
    for k in range(3):
        fields.update({f"{name}{k}": (f"poses[{k}].{_POSE_PATHS[name]}", kind)
                       for name, kind in _POSE_FIELDS.items()})
    # Distinct poses, so that no two fields share the template's bytes.
    patched = PatchedMessage(path_msg([1, 2, 3], [0.5, 1.5, 2.5], [0.25, 1.25, 2.25],
                                      [0.1, 0.2, 0.3], frame_id=frame_id), fields)
    stride = patched.offset("sec2") - patched.offset("sec1")
    offsets = {name: [patched.offset(f"{name}{k}") for k in range(3)] for name in _POSE_FIELDS}
    if any(o[2] - o[1] != stride for o in offsets.values()):
        raise RuntimeError("the poses of a Path do not lie at one stride")
    return patched, stride, offsets


def path_cdr(stamps_ns, x, y, yaw, *, frame_id: str = "odom", stamp_ns: int = 0) -> bytes:
    """``serialize_message(adapters.path_msg(...))``, built with numpy.

    A long Path built as Python messages costs 38 us a pose (0.17 s of the reference
    node's start for a 60 s run; 16,500 poses at the 300 s horizon). Every pose after the
    first lies at one stride (as :func:`dwmr_stsmc.bag.decode.path_columns` reads them),
    so a template of three poses gives the bytes of any number: the second pose's bytes
    repeated, the first kept, and each field written into all of them at once.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    n = stamps.size
    if n < 3:
        from rclpy.serialization import serialize_message

        return serialize_message(path_msg(stamps, x, y, yaw, frame_id=frame_id,
                                          stamp_ns=stamp_ns))
    x = np.asarray(x, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    _, _, qz, qw = yaw_to_quaternion(np.asarray(yaw, dtype=float).reshape(-1))
    sec, nsec = np.divmod(stamps, 1_000_000_000)
    columns = {"sec": sec, "nsec": nsec, "x": x, "y": y, "qz": qz, "qw": qw}
    patched, stride, offsets = _path_layout(frame_id)
    head_sec, head_nsec = divmod(int(stamp_ns), 1_000_000_000)
    template = patched.cdr(sec=head_sec, nsec=head_nsec)
    first = offsets["sec"][1]                  # where the second pose begins
    buf = bytearray(first + (n - 1) * stride)
    buf[:first] = template[:first]
    records = np.frombuffer(buf, np.uint8, offset=first).reshape(n - 1, stride)
    records[:] = np.frombuffer(template, np.uint8, count=stride, offset=first)
    struct.pack_into("<I", buf, offsets["sec"][0] - 4, n)      # the poses' count
    for name, kind in _POSE_FIELDS.items():
        dtype = "<f8" if kind is float else "<i4" if kind == "int32" else "<u4"
        values = columns[name]
        np.ndarray(1, dtype, buffer=buf, offset=offsets[name][0])[:] = values[:1]
        np.ndarray(n - 1, dtype, buffer=buf, offset=offsets[name][1],
                   strides=(stride,))[:] = values[1:]
    return bytes(buf)
