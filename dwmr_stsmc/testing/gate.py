"""A gate between the controller and the robot, for tests: what nav2's collision_monitor does
to ``cmd_vel``, on a schedule of sim time (``python -m dwmr_stsmc.testing.gate``, or
``NodeGroup.start("gate")``).

Subscribes ``cmd_vel_in`` and publishes, for every command it gets, one on ``cmd_vel``: the
command times the factor in force (1: pass, 0: stop, in between: slow down to that share,
as the monitor's ``slowdown_ratio``). Every command is answered, so a lockstep run keeps
running while the robot is stopped. With ``use_stamped`` the messages are TwistStamped and
the one sent keeps the stamp of the one received: the simulator in lockstep takes a
command for the instant its stamp names.

Parameters: ``use_stamped``; ``times`` (s of sim or node time, ascending) and ``factors``
(one each): from ``times[i]`` on, ``factors[i]`` holds; before the first, 1. The time of a
command is its stamp (TwistStamped), else the node's clock. A command whose factor changed
is logged (``gate: factor F from T s``). ``state_topic`` (default empty: none, as
collision_monitor's own default): at each change of the factor, a
``nav2_msgs/CollisionMonitorState`` on that topic, as collision_monitor publishes one at each
change of its action: STOP for 0, SLOWDOWN between 0 and 1, DO_NOTHING for 1 (polygon
``gate``; DO_NOTHING's polygon name is empty, as the monitor's is).
"""

from __future__ import annotations

import bisect

from dwmr_stsmc.ros.process.runtime import run_node


def factor_at(times, factors, t: float) -> float:
    """The factor in force at ``t`` s: that of the last ``times[i] <= t``, 1 before all."""
    i = bisect.bisect_right(list(times), t)
    return 1.0 if i == 0 else float(factors[i - 1])


def monitor_action(factor: float) -> int:
    """collision_monitor's action_type for a factor (Jazzy's values): STOP 1, SLOWDOWN 2,
    DO_NOTHING 0."""
    return 1 if factor == 0.0 else 0 if factor >= 1.0 else 2


def _node_class():
    from geometry_msgs.msg import Twist, TwistStamped
    from rclpy.node import Node

    from dwmr_stsmc.ros.wire import adapters, qos

    class GateNode(Node):
        def __init__(self, **kwargs) -> None:
            super().__init__("gate", **kwargs)
            self.stamped = bool(self.declare_parameter("use_stamped", False).value)
            self.times = list(self.declare_parameter("times", [0.0]).value)
            self.factors = list(self.declare_parameter("factors", [1.0]).value)
            if len(self.times) != len(self.factors) or self.times != sorted(self.times):
                raise ValueError("gate: times must ascend and match factors one to one")
            kind = TwistStamped if self.stamped else Twist
            self._pub = self.create_publisher(
                kind, "cmd_vel", qos.DATA, event_callbacks=qos.subscriber_log(self, "cmd_vel"))
            self.create_subscription(kind, "cmd_vel_in", self._on_cmd, qos.DATA)
            state_topic = str(self.declare_parameter("state_topic", "").value)
            self._state_pub = None
            if state_topic:
                from nav2_msgs.msg import CollisionMonitorState
                self._state_msg = CollisionMonitorState
                self._state_pub = self.create_publisher(
                    CollisionMonitorState, state_topic, qos.COLLISION_MONITOR_STATE)
            self._factor = None
            self.passed = 0
            self.get_logger().info(f"ready: factors {self.factors} from {self.times} s")

        def _on_cmd(self, msg) -> None:
            v, w, stamp_ns = adapters.twist_from_msg(msg)
            if stamp_ns is None:
                stamp_ns = self.get_clock().now().nanoseconds
            factor = factor_at(self.times, self.factors, stamp_ns * 1e-9)
            if factor != self._factor:
                self._factor = factor
                self.get_logger().info(f"gate: factor {factor:g} from {stamp_ns * 1e-9:.3f} s")
                if self._state_pub is not None:
                    action = monitor_action(factor)
                    self._state_pub.publish(self._state_msg(
                        action_type=action, polygon_name="" if action == 0 else "gate"))
            out = adapters.twist_msg(factor * v, factor * w, stamped=self.stamped,
                                     stamp_ns=stamp_ns,
                                     frame_id=msg.header.frame_id if self.stamped else "")
            self._pub.publish(out)
            self.passed += 1

        def on_shutdown(self, reason: str) -> None:
            self.get_logger().info(f"stopped ({reason}): {self.passed} commands passed")

    return GateNode


def main(args=None) -> int:
    return run_node(lambda: _node_class()(), args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
