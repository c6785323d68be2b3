"""The Powerbot simulator node: the core's plant behind ``cmd_vel`` -> ``odom``.

Wraps :class:`dwmr_stsmc.core.plant.Powerbot` (dynamics (2), the 5 ms velocity loop
(5)-(7), the uncertainties (3)), or with ``plant: mujoco`` the same firmware on MuJoCo
(:class:`dwmr_stsmc.plants.mujoco.MujocoPowerbot`, its floor from ``world``). Subscribes
``cmd_vel`` (Twist, or TwistStamped with ``use_stamped``); publishes ``odom`` (each odometry
sample of the plant: every ``odom_period``, 0.1 s like the Powerbot's SIP packets in the
``sip100`` and ``harsh`` profiles), ``ground_truth`` (the true pose and twist, at every step
of the simulation, so at least every control period), ``/tf`` odom -> base_link from the
odometry when ``tf2_msgs`` imports, and ``/diagnostics``.

Time. Without ``publish_clock`` the plant follows the node's clock on a 5 ms timer.
With ``publish_clock`` the simulator owns the time and publishes ``/clock`` (run the other
nodes with ``use_sim_time``): either freely, ``clock_period`` per step at
``real_time_factor`` (0: as fast as possible), or in ``lockstep``: the clock moves from one
control instant to the next only once the command for the current one has arrived (or
``lockstep_timeout`` of wall time has passed), so a run does not depend on how busy the
machine is. Before each clock step it publishes the odometry of the new instant, then the
instant on ``lockstep`` (std_msgs/Int64MultiArray ``[t_ns, newest_odom_stamp_ns]``: the
stamp of the newest odometry sample published by then, -1 before the first; reliable,
``qos.LOCKSTEP``), from which the lockstep controller takes its time once it has that
odometry sample, and its ground truth after the clock step. ``/clock`` is published in
every mode, for every other node. The robot is held at rest before ``start_time``; the simulation
stops advancing at ``stop_time``; ``paused`` holds it. These decisions are
:class:`.sim_loop.SimLoop`'s, which imports no ROS; this node converts its events to
messages.

Watchdog: the plant's own (no command for ``command_timeout`` = 0.5 s -> commanded to rest,
like the firmware). A non-finite command is ignored and counts as none (it still releases
the lockstep, which is waiting for the controller's answer, not for a good one).
The profile and every uncertainty and physical parameter are read-only parameters.
"""

from __future__ import annotations

import gc
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Int64MultiArray

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose, yaw_to_quaternion
from dwmr_stsmc.core.plant import PowerbotParams, Uncertainty
from dwmr_stsmc.plants import make_plant
from dwmr_stsmc.ros.nodes.sim_loop import SimLoop, SimTiming
from dwmr_stsmc.ros.param_files import check_parameters
from dwmr_stsmc.ros.params import (
    SIMULATOR_DYNAMIC,
    SIMULATOR_NODE_PARAMETERS,
    coerce,
    declare,
    simulator_tables,
)
from dwmr_stsmc.ros.process.runtime import run_node, set_realtime_priority
from dwmr_stsmc.ros.wire import adapters, qos
from dwmr_stsmc.ros.wire import tick as wire

try:  # on a robot with ROS from apt; not on PyPI
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None

LATENCY_WINDOW = 4000  # commands in the latency percentiles: the last minute at 15 ms


class SimulatorNode(Node):
    """See the module docstring; the time-keeping is :class:`SimLoop`'s."""

    def __init__(self, **kwargs) -> None:
        super().__init__("simulator", **kwargs)
        read_only = set(SIMULATOR_NODE_PARAMETERS) - set(SIMULATOR_DYNAMIC)
        cfg = declare(self, SIMULATOR_NODE_PARAMETERS, read_only=read_only)
        physical, uncertain = simulator_tables(cfg["profile"])
        phys = declare(self, physical, read_only=physical)
        unc = declare(self, uncertain, read_only=uncertain)
        check_parameters(self)
        self.cfg = cfg
        world = None
        if cfg["world"]:
            if cfg["plant"] != "mujoco":
                raise ConfigError("parameter world needs plant: mujoco")
            from dwmr_stsmc.plants.mujoco import load_world

            world = load_world(cfg["world"])
        plant = make_plant(cfg["plant"], PowerbotParams(**phys), Uncertainty(**unc),
                           Pose(cfg["x0"], cfg["y0"], cfg["theta0"]), world)
        if cfg["lockstep"] and not cfg["publish_clock"]:
            raise ConfigError("lockstep needs publish_clock: true")
        self.sim = SimLoop(plant, SimTiming(
            publish_clock=cfg["publish_clock"], lockstep=cfg["lockstep"],
            control_period_ns=_ns(cfg["control_period"]), clock_period_ns=_ns(cfg["clock_period"]),
            real_time_factor=cfg["real_time_factor"],
            lockstep_timeout_ns=_ns(cfg["lockstep_timeout"]),
            clock_start_ns=_ns(cfg["clock_start"]),
            start_ns=_ns(cfg["start_time"]) if cfg["start_time"] > 0 else None,
            stop_ns=_ns(cfg["stop_time"]) if cfg["stop_time"] > 0 else None,
            paused=cfg["paused"]))
        self.plant = plant
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"{cfg['plant']} plant, profile {cfg['profile']}: "
                               f"{plant.uncertainty}")

        self._odom_pub = self.create_publisher(Odometry, "odom", qos.DATA,
                                              event_callbacks=qos.subscriber_log(self, "odom"))
        # Odometry, ground truth and /clock as CDR bytes patched in place (wire.OdometryCdr)
        self._odom_cdr = wire.OdometryCdr(frame_id=cfg["frame_id"],
                                              child_frame_id=cfg["base_frame_id"])
        self._clock_cdr = wire.ClockCdr()
        self._truth_pub = self.create_publisher(
            Odometry, "ground_truth", qos.DATA,
            event_callbacks=qos.subscriber_log(self, "ground_truth"))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._clock_pub = (self.create_publisher(
            ClockMsg, "/clock", qos.CLOCK, event_callbacks=qos.subscriber_log(self, "/clock"))
            if cfg["publish_clock"] else None)
        # Lockstep: one instant per control instant, its time and its odometry's stamp; the
        # controller ticks on it only once it holds that odometry (sim_loop's docstring).
        self._instant_pub = (self.create_publisher(
            Int64MultiArray, "lockstep", qos.LOCKSTEP,
            event_callbacks=qos.subscriber_log(self, "lockstep"))
            if cfg["lockstep"] else None)
        self._tf_pub = None
        if cfg["publish_tf"]:
            if TFMessage is None:
                self.get_logger().info("tf2_msgs is not installed: not broadcasting /tf")
            else:
                self._tf_pub = self.create_publisher(TFMessage, "/tf", qos.DATA)
        cmd_type = TwistStamped if cfg["use_stamped"] else Twist
        # Raw: read in place (wire.twist_from_cdr), on the lockstep's critical path.
        self.create_subscription(cmd_type, "cmd_vel", self._on_cmd, 10, raw=True)

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._latency = np.full(LATENCY_WINDOW, np.nan)
        self._latency_count = 0
        self._step_timer = None
        self._make_step_timer()
        self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics, clock=self._steady)
        self._publish(self.sim.start())
        set_realtime_priority(self.get_logger(), cfg["realtime_priority"])
        gc.collect()
        gc.freeze()  # keep start-up objects out of the collector's way while running
        mode = ("lockstep" if cfg["lockstep"] else f"real-time factor {cfg['real_time_factor']}"
                ) if cfg["publish_clock"] else "node clock"
        self.get_logger().info(f"ready: {mode}, odometry every "
                               f"{plant.uncertainty.odom_period} s"
                               + (", paused" if cfg["paused"] else ""))

    # --- timers ---------------------------------------------------------------------
    def _make_step_timer(self) -> None:
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
        if not self.cfg["publish_clock"]:   # the plant follows the node clock (wall or sim)
            self._step_timer = self.create_timer(self.sim.step_period_s, self._follow_clock)
            return
        step = self._lockstep_poll if self.cfg["lockstep"] else self._free_run
        self._step_timer = self.create_timer(self.sim.step_period_s, step, clock=self._steady)

    def _wall(self) -> int:
        return self._steady.now().nanoseconds

    def _follow_clock(self) -> None:
        self._publish(self.sim.follow(self.get_clock().now().nanoseconds))

    def _free_run(self) -> None:
        self._publish(self.sim.free_run(self._wall()))

    def _lockstep_poll(self) -> None:
        self._publish(self.sim.lockstep_poll(self._wall()))

    # --- parameters -----------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {}
        for p in params:
            if p.name not in SIMULATOR_DYNAMIC:
                continue
            try:
                changes[p.name] = coerce(p.name, SIMULATOR_NODE_PARAMETERS[p.name], p.value)
            except ConfigError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not changes:
            return SetParametersResult(successful=True)
        old_rtf = self.cfg["real_time_factor"]
        self.cfg = {**self.cfg, **changes}
        if "stop_time" in changes:
            stop = changes["stop_time"]
            self.sim.set_stop(_ns(stop) if stop > 0 else None)
        if "lockstep_timeout" in changes:
            self.sim.timing.lockstep_timeout_ns = _ns(changes["lockstep_timeout"])
        if "paused" in changes:
            self.sim.set_paused(changes["paused"])
            self.get_logger().info("paused" if changes["paused"] else "running")
        if self.cfg["real_time_factor"] != old_rtf:
            self.sim.set_real_time_factor(self.cfg["real_time_factor"])
            self._make_step_timer()
        return SetParametersResult(successful=True)

    # --- commands -------------------------------------------------------------------
    def _on_cmd(self, data: bytes) -> None:
        try:
            v, w, stamp_ns = wire.twist_from_cdr(data, self.cfg["use_stamped"])
        except adapters.BadMessage as err:
            # As a non-finite command: ignored, counted, and (in lockstep) an answer.
            self.get_logger().warning(f"command ignored: {err}", throttle_duration_sec=1.0)
            v = w = math.nan
            stamp_ns = None
        node_ns = self.get_clock().now().nanoseconds
        if stamp_ns is not None and self.sim.sim_ns is None:
            self._latency[self._latency_count % LATENCY_WINDOW] = (node_ns - stamp_ns) * 1e-9
            self._latency_count += 1
        self._publish(self.sim.on_command(v, w, stamp_ns, node_ns, self._wall()))

    # --- publishing -----------------------------------------------------------------
    def _publish(self, events) -> None:
        """Publish :class:`SimLoop`'s events in their order (odometry, /clock, the
        lockstep's instant, truth)."""
        for event in events:
            kind = event.kind
            if kind == "odom":
                self._publish_odom(event.t_ns, event.sample)
            elif kind == "truth":
                s = event.sample
                self._truth_pub.publish(self._odom_cdr(event.t_ns, s.x, s.y, s.theta, s.v, s.w))
            elif kind == "instant":
                self._instant_pub.publish(wire.instant_cdr(event.t_ns, event.odom_ns))
            elif kind == "clock":
                self._clock_pub.publish(self._clock_cdr(event.t_ns))
            elif kind == "stopped":
                self.get_logger().info(f"stop time {event.t_ns * 1e-9:.3f} s reached "
                                       f"(real-time factor "
                                       f"{self.sim.real_time_factor(self._wall()):.2f})")
                self._publish_diagnostics()
            elif kind == "alert":
                self.get_logger().warning(event.text)
            else:
                self.get_logger().warning(event.text, throttle_duration_sec=1.0)

    def _publish_odom(self, stamp_ns: int, sample) -> None:
        cfg = self.cfg
        self._odom_pub.publish(self._odom_cdr(stamp_ns, sample.x, sample.y, sample.theta,
                                              sample.v, sample.w))
        if self._tf_pub is not None:
            tf = TransformStamped()
            tf.header.stamp = adapters.ns_to_time(stamp_ns)
            tf.header.frame_id = cfg["frame_id"]
            tf.child_frame_id = cfg["base_frame_id"]
            tf.transform.translation.x = sample.x
            tf.transform.translation.y = sample.y
            (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
             tf.transform.rotation.w) = yaw_to_quaternion(sample.theta)
            self._tf_pub.publish(TFMessage(transforms=[tf]))

    # --- health ---------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        p, sim = self.plant, self.sim
        values = {"sim_time_s": math.nan if sim.sim_ns is None else sim.sim_ns * 1e-9,
                  "plant_time_s": p.t, "x": p.pose.x, "y": p.pose.y, "theta": p.pose.theta,
                  "v": p.v, "w": p.w, "commands": sim.commands,
                  "nonfinite_commands": sim.nonfinite_commands,
                  "late_commands": sim.late_commands,
                  "lockstep_timeouts": sim.lockstep_timeouts,
                  "lockstep_timeout_first_s": math.nan if sim.first_timeout_ns is None
                                              else sim.first_timeout_ns * 1e-9,
                  "watchdog_active": sim.watchdog_active,
                  "real_time_factor": sim.real_time_factor(self._wall()),
                  "paused": self.cfg["paused"], "stopped": sim.stop_reached,
                  "profile": self.cfg["profile"]}
        lat = self._latency[np.isfinite(self._latency)]
        if lat.size:
            p50, p99 = np.percentile(lat, (50, 99))
            values.update(cmd_latency_p50_ms=p50 * 1e3, cmd_latency_p99_ms=p99 * 1e3,
                          cmd_latency_max_ms=float(lat.max()) * 1e3,
                          cmd_latency_samples=int(lat.size))
        level, message = ("WARN", "watchdog: robot commanded to rest") if sim.watchdog_active \
            else ("OK", "running")
        stamp = sim.sim_ns if sim.sim_ns is not None else self.get_clock().now().nanoseconds
        self._diag_pub.publish(adapters.diagnostics_msg(stamp, f"{self.get_name()}: Powerbot",
                                                        level, message, values))

    def on_shutdown(self, reason: str) -> None:
        self._publish_diagnostics()
        self.get_logger().info(f"stopped ({reason}) at plant time {self.plant.t:.3f} s")


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def main(args=None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
