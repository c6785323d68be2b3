"""The reference node: a core trajectory published as a time-stamped nav_msgs/Path.

Publishes ``reference`` once, transient-local (late subscribers get it), and again whenever
its parameters change. Each pose's ``header.stamp`` is the time it is due: absolute
(``start_time`` on the node clock, wall or sim) or, with ``start_time`` 0, from zero, which
the controller reads as "starting on reception" (``start_delay`` makes it absolute: that
long after publication). Shapes are the core's (:data:`dwmr_stsmc.core.trajectories.SHAPES`)
or a CSV file of ``t,x,y`` waypoints; endless shapes are published up to ``horizon``. The
poses are ``sample_period`` apart, ``ramp_sample_period`` during the ramp-in (see
:mod:`dwmr_stsmc.core.timed_path` for why and how the controller interpolates them).
"""

from __future__ import annotations

from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from dwmr_stsmc.core.errors import DwmrError
from dwmr_stsmc.core.timed_path import sample_times, sample_trajectory

from . import adapters, qos
from .param_files import check_parameters
from .params import REFERENCE_NODE_PARAMETERS, coerce, declare, trajectory_spec
from .runtime import run_node



def build_trajectory(values: dict):
    """The core trajectory of the reference parameters (``ConfigError`` / ``TrajectoryError``)."""
    return trajectory_spec(values).build(
        x0=values["x0"], y0=values["y0"], theta0=values["theta0"],
        duration=values["duration"] if values["duration"] > 0.0 else None)


def build_path(values: dict, now_ns: int) -> tuple[Path, dict]:
    """The Path message of the reference parameters, and a summary for the log."""
    traj = build_trajectory(values)
    times = sample_times(traj, horizon=values["horizon"], sample_period=values["sample_period"],
                         ramp_sample_period=values["ramp_sample_period"])
    x, y, yaw = sample_trajectory(traj, times)
    if values["start_time"] > 0.0:
        start_ns = int(round(values["start_time"] * 1e9))
    elif values["start_delay"] > 0.0:
        start_ns = now_ns + int(round(values["start_delay"] * 1e9))
    else:
        start_ns = 0
    msg = adapters.path_msg(times + start_ns, x, y, yaw, frame_id=values["frame_id"],
                            stamp_ns=now_ns)
    info = {"name": traj.name, "poses": len(times), "start_ns": start_ns,
            "length_s": float(times[-1]) * 1e-9,
            "direction": "backward" if getattr(traj, "direction", 1) < 0 else "forward"}
    return msg, info


class ReferenceNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("reference", **kwargs)
        self.values = declare(self, REFERENCE_NODE_PARAMETERS)
        check_parameters(self)
        self._pub = self.create_publisher(Path, "reference", qos.REFERENCE)
        self._republish = None
        self.publish_reference()  # raises on a bad configuration: the node does not start
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info("ready")

    def publish_reference(self) -> None:
        msg, info = build_path(self.values, self.get_clock().now().nanoseconds)
        self._pub.publish(msg)
        start = "on reception" if info["start_ns"] == 0 else f"at {info['start_ns'] * 1e-9:.3f} s"
        self.get_logger().info(
            f"published {info['name']} ({info['direction']}): {info['poses']} poses over "
            f"{info['length_s']:.1f} s, starting {start}")

    def _on_set_parameters(self, params) -> SetParametersResult:
        candidate = dict(self.values)
        try:
            for p in params:
                if p.name in REFERENCE_NODE_PARAMETERS:
                    candidate[p.name] = coerce(p.name, REFERENCE_NODE_PARAMETERS[p.name], p.value)
            sample_times(build_trajectory(candidate), horizon=candidate["horizon"],
                         sample_period=candidate["sample_period"],
                         ramp_sample_period=candidate["ramp_sample_period"])
        except (DwmrError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.values = candidate
        # Publish after the parameters are stored, outside this callback.
        if self._republish is None:
            self._republish = self.create_timer(
                0.0, self._do_republish, clock=Clock(clock_type=ClockType.STEADY_TIME))
        return SetParametersResult(successful=True)

    def _do_republish(self) -> None:
        self.destroy_timer(self._republish)
        self._republish = None
        try:
            self.publish_reference()
        except (DwmrError, ValueError) as err:  # validated already; keep the node alive
            self.get_logger().error(f"cannot publish the reference: {err}")


def main(args=None) -> int:
    return run_node(ReferenceNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
