"""``/tf`` and ``/tf_static`` for a node: the frames' tree, and a plan's frame looked up in
another's.

:func:`make_listener` subscribes both topics (tf2_msgs/TFMessage) with tf2_ros's
``TransformListener`` QoS (:data:`~dwmr_stsmc.ros.wire.qos.TF`,
:data:`~dwmr_stsmc.ros.wire.qos.TF_STATIC`), so it hears every broadcaster a tf2 listener
hears, a static one that published before it started included. Each transform is checked
first (:func:`~dwmr_stsmc.ros.nodes.plan_frames.check_transform`): a refused one is counted
by its reason and logged in one line (the first of each reason, then at most once every
:data:`LOG_EVERY_S` with the count), never raised. The tree is tf2_ros's ``Buffer`` where
tf2_ros is importable (its rules of time and of parents), else the package's own
:class:`~dwmr_stsmc.ros.nodes.plan_frames.FrameBuffer`, fed from raw subscriptions read in
place (:func:`transforms_from_cdr`); both are looked up at the latest transform of every
link, as nav2 does. Without tf2_msgs there is nothing to subscribe:
:func:`make_listener` returns None and the node serves plans in its own frame only.
"""

from __future__ import annotations

import struct
import time
from collections import Counter

from dwmr_stsmc.core.geometry import Transform2D
from dwmr_stsmc.ros.nodes.plan_frames import FrameBuffer, TfLookupError, check_transform, planar
from dwmr_stsmc.ros.wire import adapters, qos

LOG_EVERY_S = 5.0     # s (steady) between two log lines of one reason of refusal
MISSING = "tf2_msgs is missing (not importable): no /tf, so only plans in frame_id are followed"


def _values(ts) -> tuple[float, ...]:
    t, r = ts.transform.translation, ts.transform.rotation
    return (t.x, t.y, t.z, r.x, r.y, r.z, r.w)


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SEVEN = struct.Struct("<7d")


def _string(data: bytes, pos: int) -> tuple[str, int]:
    """A CDR string at ``pos`` (4-aligned from the payload's start, 4 bytes on)."""
    pos = 4 + ((pos - 4 + 3) & ~3)
    (n,) = _U32.unpack_from(data, pos)
    if n == 0 or pos + 4 + n > len(data) or data[pos + 3 + n] != 0:
        raise ValueError("not a CDR string")
    return data[pos + 4:pos + 3 + n].decode(), pos + 4 + n


def transforms_from_cdr(data: bytes, TFMessage=None) -> list[tuple[str, str, int, tuple]]:
    """The transforms of a serialized tf2_msgs/TFMessage (a raw subscription's bytes) as
    ``(frame_id, child_frame_id, stamp_ns, (x, y, z, qx, qy, qz, qw))``, read with
    ``struct`` where they lie: the simulator broadcasts one at every odometry sample, and a
    message object costs 130 us to build here against a few for this. Plain little-endian
    CDR; anything else goes through ``deserialize_message`` (with ``TFMessage``), and bytes
    that are no TFMessage are a ValueError."""
    try:
        if data[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        (count,) = _U32.unpack_from(data, 4)
        pos, out = 8, []
        for _ in range(count):
            sec, nsec = _STAMP.unpack_from(data, pos)
            parent, pos = _string(data, pos + 8)
            child, pos = _string(data, pos)
            pos = 4 + ((pos - 4 + 7) & ~7)
            out.append((parent, child, sec * 1_000_000_000 + nsec, _SEVEN.unpack_from(data, pos)))
            pos += 56
        if pos != len(data):
            raise ValueError("not a TFMessage's length")
        return out
    except (ValueError, struct.error, UnicodeDecodeError, IndexError) as err:
        if TFMessage is None:
            raise ValueError(f"not a tf2_msgs/TFMessage: {err}") from err
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(data, TFMessage)
        except Exception as err2:  # noqa: BLE001 - rclpy raises bare exceptions for bad CDR
            raise ValueError(f"not a tf2_msgs/TFMessage: {err2}") from err2
        return [(ts.header.frame_id, ts.child_frame_id, adapters.time_to_ns(ts.header.stamp),
                 _values(ts)) for ts in msg.transforms]


class _Tf2RosTree:
    """tf2_ros's Buffer behind :class:`TfListener` (its own rules on what it stores); it
    takes messages, so its subscriptions are typed."""

    raw = False

    def __init__(self, tf2_ros) -> None:
        self._buffer = tf2_ros.Buffer()
        self._error = tf2_ros.TransformException

    def add(self, ts, *, static: bool) -> str | None:
        try:
            if static:
                self._buffer.set_transform_static(ts, "dwmr_reference")
            else:
                self._buffer.set_transform(ts, "dwmr_reference")
        except Exception as err:  # noqa: BLE001 - tf2's refusal, whatever its type
            return f"tf2 refused it: {err}"
        return None

    def lookup(self, target: str, source: str) -> Transform2D:
        from rclpy.time import Time

        try:
            ts = self._buffer.lookup_transform(target, source, Time())
        except self._error as err:
            raise TfLookupError(str(err)) from err
        return planar(_values(ts))


class TfListener:
    """The node's view of ``/tf`` and ``/tf_static`` (see the module docstring). With the
    package's own tree the subscriptions are raw (:func:`transforms_from_cdr`)."""

    def __init__(self, node, TFMessage, tree: _Tf2RosTree | None) -> None:
        self._node = node
        self._type = TFMessage
        self._tf2 = tree
        self._own = FrameBuffer() if tree is None else None
        self.backend = "own buffer" if tree is None else "tf2_ros"
        self.refused: Counter[str] = Counter()
        self.received = 0
        self._logged: dict[str, float] = {}
        raw = tree is None
        for topic, profile, static in (("/tf", qos.TF, False), ("/tf_static", qos.TF_STATIC, True)):
            node.create_subscription(TFMessage, topic,
                                     lambda m, static=static: self._on(m, static), profile,
                                     raw=raw)

    def _on(self, msg, static: bool) -> None:
        try:
            self._take(msg, static)
        except Exception as err:  # noqa: BLE001 - a subscription's exception ends the node
            self._refuse(f"message on {'/tf_static' if static else '/tf'}",
                         f"cannot be taken: {err}")

    def _take(self, msg, static: bool) -> None:
        topic = "/tf_static" if static else "/tf"
        if self._own is None:
            items = [(ts.header.frame_id, ts.child_frame_id, ts) for ts in msg.transforms]
        else:
            try:
                items = [(p, c, (t, v)) for p, c, t, v in transforms_from_cdr(msg, self._type)]
            except ValueError as err:
                self._refuse(f"message on {topic}", str(err))
                return
        for parent, child, item in items:
            self.received += 1
            if self._own is None:
                why = check_transform(parent, child, _values(item)) \
                    or self._tf2.add(item, static=static)
            else:
                why = self._own.add(parent, child, item[0], item[1], static=static)
            if why is not None:
                self._refuse(f"transform '{parent}' -> '{child}' on {topic}", why)

    def _refuse(self, what: str, why: str) -> None:
        key = why.split(" (")[0]
        self.refused[key] += 1
        now = time.monotonic()
        if now - self._logged.get(key, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._logged[key] = now
            self._node.get_logger().warning(
                f"tf: {what} refused: {why} ({self.refused[key]} refused for this reason)")

    def refusals(self) -> str:
        """The refusals so far in a few words, for a TF_ERROR's message ('' if none)."""
        if not self.refused:
            return ""
        return "; refused so far: " + ", ".join(f"{n} x {why}" for why, n in
                                                self.refused.most_common(3))

    def lookup(self, target: str, source: str) -> Transform2D:
        """``p_target = T p_source`` from the latest transforms (:class:`TfLookupError`)."""
        return (self._own or self._tf2).lookup(target, source)


def make_listener(node, *, prefer_tf2_ros: bool = True) -> TfListener | None:
    """A :class:`TfListener` on ``node``, or None without tf2_msgs (logged in one line)."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        node.get_logger().info(MISSING)
        return None
    tree = None
    if prefer_tf2_ros:
        try:
            import tf2_ros
            tree = _Tf2RosTree(tf2_ros)
        except ImportError:
            tree = None
    listener = TfListener(node, TFMessage, tree)
    node.get_logger().info(f"tf: /tf and /tf_static subscribed ({listener.backend})")
    return listener
