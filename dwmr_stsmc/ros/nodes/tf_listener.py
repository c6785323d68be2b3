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
:class:`~dwmr_stsmc.ros.nodes.plan_frames.FrameBuffer`; both are looked up at the latest
transform of every link, as nav2 does. Without tf2_msgs there is nothing to subscribe:
:func:`make_listener` returns None and the node serves plans in its own frame only.
"""

from __future__ import annotations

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


class _Tf2RosTree:
    """tf2_ros's Buffer behind :class:`TfListener` (its own rules on what it stores)."""

    def __init__(self, tf2_ros) -> None:
        self._buffer = tf2_ros.Buffer()
        self._error = tf2_ros.TransformException

    def add(self, ts, values, *, static: bool) -> str | None:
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


class _OwnTree:
    """The package's FrameBuffer behind :class:`TfListener`."""

    def __init__(self) -> None:
        self._buffer = FrameBuffer()

    def add(self, ts, values, *, static: bool) -> str | None:
        return self._buffer.add(ts.header.frame_id, ts.child_frame_id,
                                adapters.time_to_ns(ts.header.stamp), values, static=static)

    def lookup(self, target: str, source: str) -> Transform2D:
        return self._buffer.lookup(target, source)


class TfListener:
    """The node's view of ``/tf`` and ``/tf_static`` (see the module docstring)."""

    def __init__(self, node, TFMessage, tree) -> None:
        self._node = node
        self._tree = tree
        self.backend = "tf2_ros" if isinstance(tree, _Tf2RosTree) else "own buffer"
        self.refused: Counter[str] = Counter()
        self.received = 0
        self._logged: dict[str, float] = {}
        node.create_subscription(TFMessage, "/tf", lambda m: self._on(m, False), qos.TF)
        node.create_subscription(TFMessage, "/tf_static", lambda m: self._on(m, True),
                                 qos.TF_STATIC)

    def _on(self, msg, static: bool) -> None:
        for ts in msg.transforms:
            self.received += 1
            values = _values(ts)
            why = check_transform(ts.header.frame_id, ts.child_frame_id, values)
            if why is None:
                why = self._tree.add(ts, values, static=static)
            if why is not None:
                self._refuse(f"'{ts.header.frame_id}' -> '{ts.child_frame_id}' on "
                             f"{'/tf_static' if static else '/tf'}", why)

    def _refuse(self, what: str, why: str) -> None:
        key = why.split(" (")[0]
        self.refused[key] += 1
        now = time.monotonic()
        if now - self._logged.get(key, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._logged[key] = now
            self._node.get_logger().warning(
                f"tf: transform {what} refused: {why} ({self.refused[key]} refused for "
                "this reason)")

    def refusals(self) -> str:
        """The refusals so far in a few words, for a TF_ERROR's message ('' if none)."""
        if not self.refused:
            return ""
        return "; refused so far: " + ", ".join(f"{n} x {why}" for why, n in
                                                self.refused.most_common(3))

    def lookup(self, target: str, source: str) -> Transform2D:
        """``p_target = T p_source`` from the latest transforms (:class:`TfLookupError`)."""
        return self._tree.lookup(target, source)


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
    listener = TfListener(node, TFMessage, tree or _OwnTree())
    node.get_logger().info(f"tf: /tf and /tf_static subscribed ({listener.backend})")
    return listener
