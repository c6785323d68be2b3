"""The Powerbot simulator node: the core's plant behind ``cmd_vel`` -> ``odom``.

Wraps :class:`dwmr_stsmc.core.plant.Powerbot` (dynamics (2), the 5 ms velocity loop
(5)-(7), the uncertainties (3)). Subscribes ``cmd_vel`` (Twist, or TwistStamped with
``use_stamped``); publishes ``odom`` (each odometry sample of the plant: every
``odom_period``, 0.1 s like the Powerbot's SIP packets in the ``sip100`` and ``harsh``
profiles), ``ground_truth`` (the true pose and twist, at every step of the simulation, so at
least every control period), ``/tf`` odom -> base_link from the odometry when ``tf2_msgs``
imports, and ``/diagnostics``.

Time. Without ``publish_clock`` the plant follows the node's clock on a 5 ms timer.
With ``publish_clock`` the simulator owns the time and publishes ``/clock`` (run the other
nodes with ``use_sim_time``): either freely, ``clock_period`` per step at
``real_time_factor`` (0: as fast as possible), or in ``lockstep``: the clock moves from one
control instant to the next only once the command for the current one has arrived (or
``lockstep_timeout`` of wall time has passed), so a run does not depend on how busy the
machine is. Before each clock step it publishes the odometry and ground truth of the new
instant. The robot is held at rest before ``start_time``; the simulation stops advancing
at ``stop_time``; ``paused`` holds it.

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
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.geometry import Pose
from dwmr_stsmc.core.plant import Powerbot, PowerbotParams, Uncertainty

from . import adapters
from .params import (SIMULATOR_DYNAMIC, SIMULATOR_NODE_PARAMETERS, check_parameters, coerce,
                     declare, simulator_tables)
from .runtime import run_node, set_realtime_priority

try:  # on a robot with ROS from apt; not on PyPI
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None

LATENCY_WINDOW = 4000  # commands in the latency percentiles: the last minute at 15 ms
HOLD_REPUBLISH_S = 0.2
DATA_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


class SimulatorNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("simulator", **kwargs)
        read_only = set(SIMULATOR_NODE_PARAMETERS) - set(SIMULATOR_DYNAMIC)
        cfg = declare(self, SIMULATOR_NODE_PARAMETERS, read_only=read_only)
        physical, uncertain = simulator_tables(cfg["profile"])
        phys = declare(self, physical, read_only=physical)
        unc = declare(self, uncertain, read_only=uncertain)
        check_parameters(self)
        self.cfg = cfg
        self.plant = Powerbot(PowerbotParams(**phys), Uncertainty(**unc),
                              pose=Pose(cfg["x0"], cfg["y0"], cfg["theta0"]))
        if cfg["lockstep"] and not cfg["publish_clock"]:
            raise ConfigError("lockstep needs publish_clock: true")
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"profile {cfg['profile']}: {self.plant.uncertainty}")

        self._odom_pub = self.create_publisher(Odometry, "odom", DATA_QOS)
        self._odom_msg, self._truth_msg, self._clock_msg = Odometry(), Odometry(), ClockMsg()
        self._truth_pub = self.create_publisher(Odometry, "ground_truth", DATA_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._clock_pub = (self.create_publisher(ClockMsg, "/clock", 10)
                           if cfg["publish_clock"] else None)
        self._tf_pub = None
        if cfg["publish_tf"]:
            if TFMessage is None:
                self.get_logger().info("tf2_msgs is not installed: not broadcasting /tf")
            else:
                self._tf_pub = self.create_publisher(TFMessage, "/tf", 100)
        cmd_type = TwistStamped if cfg["use_stamped"] else Twist
        self.create_subscription(cmd_type, "cmd_vel", self._on_cmd, 10)

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # counters for /diagnostics
        self.commands = 0
        self.nonfinite_commands = 0
        self.late_commands = 0
        self.lockstep_timeouts = 0
        self._latency = np.full(LATENCY_WINDOW, np.nan)
        self._latency_count = 0
        self._watchdog_active = False
        self._stop_logged = False
        # time
        self.epoch_ns = int(round(cfg["start_time"] * 1e9)) if cfg["start_time"] > 0 else None
        self.stop_ns = int(round(cfg["stop_time"] * 1e9)) if cfg["stop_time"] > 0 else None
        self.sim_ns = int(round(cfg["clock_start"] * 1e9)) if cfg["publish_clock"] else None
        self._pending_odom = self.plant.take_odometry()  # the first sample, at the start pose
        self._held_odom = self._pending_odom[-1]
        self._cmd = None                # lockstep: the command received for the current instant
        self._waiting_since = None      # lockstep: wall time the current instant was published
        self._anchor = None             # (wall_ns, sim_ns) for real-time pacing and the RTF
        self._last_hold_pub = 0
        self._step_timer = None
        self._make_step_timer()
        self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics, clock=self._steady)
        if self.sim_ns is not None:
            self._publish_instant(self.sim_ns)
        set_realtime_priority(self.get_logger(), cfg["realtime_priority"])
        gc.collect()
        gc.freeze()  # keep start-up objects out of the collector's way while running
        mode = ("lockstep" if cfg["lockstep"] else f"real-time factor {cfg['real_time_factor']}"
                ) if cfg["publish_clock"] else "node clock"
        self.get_logger().info(f"ready: {mode}, odometry every "
                               f"{self.plant.uncertainty.odom_period} s"
                               + (", paused" if cfg["paused"] else ""))

    # --- timers ---------------------------------------------------------------------
    def _make_step_timer(self) -> None:
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
        cfg = self.cfg
        if not cfg["publish_clock"]:
            self._step_timer = self.create_timer(self.plant.params.loop_period, self._follow_clock)
            return
        if cfg["lockstep"]:
            period = 0.001 if cfg["real_time_factor"] > 0 else 0.005
            self._step_timer = self.create_timer(period, self._lockstep_poll, clock=self._steady)
        else:
            rtf = cfg["real_time_factor"]
            period = 0.0 if rtf <= 0 else min(cfg["clock_period"] / rtf, 0.005)
            self._step_timer = self.create_timer(period, self._free_run, clock=self._steady)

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
            self.stop_ns = int(round(stop * 1e9)) if stop > 0 else None
            self._stop_logged = False
        if "paused" in changes:
            self._anchor = None
            self._waiting_since = None
            self.get_logger().info("paused" if changes["paused"] else "running")
        if self.cfg["real_time_factor"] != old_rtf:
            self._anchor = None
            self._make_step_timer()
        return SetParametersResult(successful=True)

    # --- commands -------------------------------------------------------------------
    def _on_cmd(self, msg) -> None:
        v, w, stamp_ns = adapters.twist_from_msg(msg)
        if stamp_ns is not None and self.sim_ns is None:
            now = self.get_clock().now().nanoseconds
            self._latency[self._latency_count % LATENCY_WINDOW] = (now - stamp_ns) * 1e-9
            self._latency_count += 1
        finite = math.isfinite(v) and math.isfinite(w)
        if not finite:
            self.nonfinite_commands += 1
            self.get_logger().warning(f"non-finite command ({v}, {w}) ignored",
                                      throttle_duration_sec=1.0)
        self.commands += 1
        if self.cfg["lockstep"]:
            if stamp_ns is not None and stamp_ns < self.sim_ns:
                self.late_commands += 1   # for an instant already passed (after a timeout)
                return
            self._cmd = (v, w) if finite else ()
            self._lockstep_poll()
            return
        if not finite:
            return
        t_plant = self._plant_time(self.sim_ns if self.sim_ns is not None
                                   else self.get_clock().now().nanoseconds)
        if t_plant is not None:
            self.plant.command(t_plant, v, w)

    # --- time -----------------------------------------------------------------------
    def _plant_time(self, t_ns: int) -> float | None:
        """Plant time (s since the epoch) of node/sim time ``t_ns``; None while held."""
        if self.epoch_ns is None or t_ns < self.epoch_ns:
            return None
        return (t_ns - self.epoch_ns) * 1e-9

    def _advance_to(self, t_ns: int) -> None:
        """Run the plant up to ``t_ns`` and publish what it produced and the instant."""
        if self.epoch_ns is None:
            self.epoch_ns = t_ns
        t_plant = self._plant_time(t_ns)
        if t_plant is not None:
            self.plant.advance(t_plant)
            self._pending_odom.extend(self.plant.take_odometry())
        self._publish_instant(t_ns)
        self._check_watchdog()

    def _publish_instant(self, t_ns: int) -> None:
        """Odometry samples due by ``t_ns``, the ground truth at ``t_ns``, then ``/clock``."""
        epoch = self.epoch_ns
        if epoch is not None and self._pending_odom:
            keep = []
            for sample in self._pending_odom:
                stamp = epoch + int(round(sample.t * 1e9))
                if stamp <= t_ns or self.sim_ns is None:
                    self._publish_odom(stamp, sample)
                else:
                    keep.append(sample)
            self._pending_odom = keep
        p = self.plant
        held = self._plant_time(t_ns) is None
        v, w = (0.0, 0.0) if held else (p.v, p.w)
        self._truth_pub.publish(adapters.odometry_msg(
            t_ns, *p.pose, v, w, frame_id=self.cfg["frame_id"],
            child_frame_id=self.cfg["base_frame_id"], out=self._truth_msg))
        if self._clock_pub is not None:
            msg = self._clock_msg
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self._clock_pub.publish(msg)

    def _publish_odom(self, stamp_ns: int, sample) -> None:
        self._held_odom = sample
        cfg = self.cfg
        self._odom_pub.publish(adapters.odometry_msg(
            stamp_ns, sample.x, sample.y, sample.theta, sample.v, sample.w,
            frame_id=cfg["frame_id"], child_frame_id=cfg["base_frame_id"], out=self._odom_msg))
        if self._tf_pub is not None:
            tf = TransformStamped()
            tf.header.stamp = adapters.ns_to_time(stamp_ns)
            tf.header.frame_id = cfg["frame_id"]
            tf.child_frame_id = cfg["base_frame_id"]
            tf.transform.translation.x = sample.x
            tf.transform.translation.y = sample.y
            (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
             tf.transform.rotation.w) = adapters.yaw_to_quaternion(sample.theta)
            self._tf_pub.publish(TFMessage(transforms=[tf]))

    def _republish_held(self) -> None:
        """While held or paused: the newest odometry again, for late subscribers."""
        now = self._steady.now().nanoseconds
        if now - self._last_hold_pub < HOLD_REPUBLISH_S * 1e9:
            return
        self._last_hold_pub = now
        epoch = self.epoch_ns
        if epoch is None or self._held_odom is None:
            return
        sample = self._held_odom
        self._publish_odom(epoch + int(round(sample.t * 1e9)), sample)
        if self.sim_ns is not None:
            self._publish_instant(self.sim_ns)

    def _stopped(self) -> bool:
        if self.stop_ns is None or self.sim_ns is None or self.sim_ns < self.stop_ns:
            return False
        if not self._stop_logged:
            self._stop_logged = True
            self.get_logger().info(f"stop time {self.sim_ns * 1e-9:.3f} s reached "
                                   f"(real-time factor {self.real_time_factor():.2f})")
            self._publish_diagnostics()
        return True

    def real_time_factor(self) -> float:
        if self._anchor is None or self.sim_ns is None:
            return math.nan
        wall = self._steady.now().nanoseconds - self._anchor[0]
        return (self.sim_ns - self._anchor[1]) / wall if wall > 0 else math.nan

    # --- the three ways of stepping -------------------------------------------------
    def _follow_clock(self) -> None:
        """No /clock of our own: the plant follows the node clock."""
        now = self.get_clock().now().nanoseconds
        if self.cfg["paused"] or now == 0:
            return
        if self.epoch_ns is None:
            self.epoch_ns = now
        self._advance_to(now)

    def _free_run(self) -> None:
        cfg = self.cfg
        if cfg["paused"] or self._stopped():
            self._republish_held()
            return
        step = int(round(cfg["clock_period"] * 1e9))
        now = self._steady.now().nanoseconds
        if self._anchor is None:
            self._anchor = (now, self.sim_ns)
        rtf = cfg["real_time_factor"]
        if rtf <= 0:
            target = self.sim_ns + step
        else:
            target = self._anchor[1] + int((now - self._anchor[0]) * rtf)
        steps = 0
        while self.sim_ns + step <= target and steps < 100:
            if self.stop_ns is not None and self.sim_ns >= self.stop_ns:
                break
            self.sim_ns += step
            self._advance_to(self.sim_ns)
            steps += 1

    def _lockstep_poll(self) -> None:
        cfg = self.cfg
        if cfg["paused"] or self._stopped():
            self._republish_held()
            return
        now = self._steady.now().nanoseconds
        step = int(round(cfg["control_period"] * 1e9))
        if self._waiting_since is None:  # (re)started
            self._anchor = (now, self.sim_ns)
            self._cmd = None
            if self._plant_time(self.sim_ns) is None:
                # The robot is held: the controller already answered for this instant (or
                # its answer does not matter), so go on to the next one at once.
                self.sim_ns += step
                self._advance_to(self.sim_ns)
            else:
                self._publish_instant(self.sim_ns)
            self._waiting_since = self._steady.now().nanoseconds
            return
        arrived = self._cmd is not None
        if not arrived and now - self._waiting_since < cfg["lockstep_timeout"] * 1e9:
            return
        rtf = cfg["real_time_factor"]
        if rtf > 0 and now < self._anchor[0] + (self.sim_ns + step - self._anchor[1]) / rtf:
            return
        if arrived:
            t_plant = self._plant_time(self.sim_ns)
            if t_plant is not None and self._cmd:
                self.plant.command(t_plant, *self._cmd)
        else:
            self.lockstep_timeouts += 1
            self.get_logger().warning(f"no command for t = {self.sim_ns * 1e-9:.3f} s within "
                                      f"{cfg['lockstep_timeout']} s: advancing without",
                                      throttle_duration_sec=1.0)
        self._cmd = None
        self.sim_ns += step
        self._advance_to(self.sim_ns)
        self._waiting_since = self._steady.now().nanoseconds

    # --- health ---------------------------------------------------------------------
    def _check_watchdog(self) -> None:
        p = self.plant
        active = p.t - p.last_command_t > p.params.command_timeout
        if active and not self._watchdog_active and p.last_command_t > -math.inf:
            self.get_logger().warning(f"no command for {p.params.command_timeout} s: robot "
                                      "commanded to rest (watchdog)")
        self._watchdog_active = active

    def _publish_diagnostics(self) -> None:
        p = self.plant
        values = {"sim_time_s": math.nan if self.sim_ns is None else self.sim_ns * 1e-9,
                  "plant_time_s": p.t, "x": p.pose.x, "y": p.pose.y, "theta": p.pose.theta,
                  "v": p.v, "w": p.w, "commands": self.commands,
                  "nonfinite_commands": self.nonfinite_commands,
                  "late_commands": self.late_commands,
                  "lockstep_timeouts": self.lockstep_timeouts,
                  "watchdog_active": self._watchdog_active,
                  "real_time_factor": self.real_time_factor(),
                  "paused": self.cfg["paused"], "stopped": self._stop_logged,
                  "profile": self.cfg["profile"]}
        lat = self._latency[np.isfinite(self._latency)]
        if lat.size:
            p50, p99 = np.percentile(lat, (50, 99))
            values.update(cmd_latency_p50_ms=p50 * 1e3, cmd_latency_p99_ms=p99 * 1e3,
                          cmd_latency_max_ms=float(lat.max()) * 1e3,
                          cmd_latency_samples=int(lat.size))
        level, message = ("WARN", "watchdog: robot commanded to rest") if self._watchdog_active \
            else ("OK", "running")
        stamp = self.sim_ns if self.sim_ns is not None else self.get_clock().now().nanoseconds
        self._diag_pub.publish(adapters.diagnostics_msg(stamp, f"{self.get_name()}: Powerbot",
                                                        level, message, values))

    def on_shutdown(self, reason: str) -> None:
        self._publish_diagnostics()
        self.get_logger().info(f"stopped ({reason}) at plant time {self.plant.t:.3f} s")


def main(args=None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
