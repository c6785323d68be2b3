"""The controller node: the kinematic controller at 15 ms on the node clock (wall or sim).

Subscribes ``odom`` (nav_msgs/Odometry, best-effort so that reliable and best-effort
publishers both match) and ``reference`` (nav_msgs/Path, transient-local; each pose's
``header.stamp`` is when it is due, a first stamp of zero means "from reception").
Publishes each tick ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``use_stamped``),
``reference_sample`` (nav_msgs/Odometry of the reference robot), ``controller_state``
(std_msgs/Float64MultiArray, fields in :mod:`dwmr_stsmc.ros.wire.adapters`) and ``/diagnostics``.

Parameters: every gain, limit and option of ``core.controllers.PARAMETERS`` and the node's
own (:data:`dwmr_stsmc.ros.params.CONTROLLER_NODE_PARAMETERS`). A set is checked in one
callback and applied at the next tick, or refused with the reason and the old values kept.
Safety decisions live in :class:`dwmr_stsmc.ros.nodes.control_loop.ControlLoop` (latched stops,
when a relative reference starts, clock jumps). Service ``~/reset`` (std_srvs/Trigger)
releases a latched stop. Once the reference has ended the controller closes on its last
pose (the goal) until it is within ``goal_xy_tolerance`` / ``goal_theta_tolerance`` (or
``goal_settle_time`` has passed), then commands zero and reports ``GOAL_REACHED`` on
``/diagnostics`` (``goal_reached``, ``goal_distance_m``). With ``use_sim_time`` a wall-clock
watchdog publishes a zero command when ``/clock`` never comes or stops (``clock_timeout``),
since no tick runs then.
With ``lockstep`` (and ``use_sim_time``, on this package's simulator in lockstep) the node
takes its time not from ``/clock`` but from the simulator's ``lockstep`` topic
(std_msgs/Int64MultiArray ``[t_ns, newest_odom_stamp_ns]``, one per control instant), and
``odom``, both through reliable subscriptions (:data:`dwmr_stsmc.ros.wire.qos.LOCKSTEP`,
``LOCKSTEP_ODOMETRY``): every instant the simulator sends is answered. An instant sets the
node's time only once the newest odometry sample received (accepted or refused) is stamped
at least at the instant's odometry stamp: the two topics come from two DDS writers, and a
sample DDS had to drop and send again (a starved process's full shared-memory port) can
come after the other writer's next one; the tick would then run on the previous instant's
odometry. An instant whose odometry has not come within :data:`LOCKSTEP_ODOM_WAIT_S` of
wall time sets the time anyway (a warning, counted as ``lockstep_odometry_timeouts`` on
``/diagnostics``), so nothing hangs; the clock watchdog then watches the ``lockstep`` topic.
SIGINT, SIGTERM and destruction publish a zero command first.

Speed limits: the ``speed_limit`` parameter (m/s, 0: none) and, where ``nav2_msgs`` is
importable, the ``speed_limit`` topic (``nav2_msgs/msg/SpeedLimit``, as nav2's
controller_server takes it: ``speed_limit`` in m/s or, with ``percentage``, percent of
``v_max``; 0: none; the header ignored; QoS :data:`dwmr_stsmc.ros.wire.qos.SPEED_LIMIT`). The
smaller of the two holds: the reference is slowed down to keep its speed within it
(:mod:`dwmr_stsmc.ros.nodes.control_loop`), and ``reference_sample`` is the slowed one. A
negative or non-finite limit is refused: as a parameter with the reason, as a message
ignored, logged and counted (``speed_limits_refused`` on ``/diagnostics``); the last good
one stays. ``/diagnostics`` says the limit in force (``speed_limit_mps``), the progress rate
(``ds_dt``) and the delay accumulated (``delay_s``); ``controller_state`` the progress time
and rate of each tick.

A held robot: when the robot does not follow the command for ``hold_detect_time`` (its
wheels follow less than a fifth of the commanded wheel speeds,
:mod:`dwmr_stsmc.core.following`: a collision monitor's stop, or no one driving it yet), or a
``collision_monitor_state`` (nav2_msgs/CollisionMonitorState, where nav2_msgs imports)
says STOP, the reference waits for it (``ds/dt`` to 0 within the rate limits), STSMC's
integral terms freeze, and the command still asks it towards the waiting reference; the
status is ``HELD`` (WARN; ``held``, ``held_ticks``, ``collision_monitor`` on
``/diagnostics``). ``dist_stop`` is judged as ever. Once the robot follows again the rate
ramps back to 1 and the reference resumes where it waited; a robot that follows only part
of the command (a monitor's slowdown) is slowed to that share
(:mod:`dwmr_stsmc.ros.nodes.control_loop`).
"""

from __future__ import annotations

import gc
import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.ros.nodes.control_loop import MONITOR_ACTIONS, ControlLoop
from dwmr_stsmc.ros.nodes.control_status import (
    REJECT_REASONS,
    ClockWatch,
    Status,
    frame_without_slash,
)
from dwmr_stsmc.ros.nodes.loop_timing import LoopTiming
from dwmr_stsmc.ros.nodes.ordered_reader import OrderedReader
from dwmr_stsmc.ros.param_files import check_parameters
from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS, controller_config, declare
from dwmr_stsmc.ros.process.executor import drain
from dwmr_stsmc.ros.process.runtime import run_node, set_realtime_priority
from dwmr_stsmc.ros.wire import adapters, qos
from dwmr_stsmc.ros.wire import tick as wire

STATS_EVERY_NS = 1_000_000_000
HEARTBEAT_S = 1.0         # /diagnostics at least this often in wall time, even if time stands
CLOCK_CHECK_S = 0.05      # wall time between checks of the node's clock (use_sim_time)
# The tick's wait ends this long before it is due, and the executor polls until it is
# (executor.MAX_WAKE_EARLY_NS): 2 % of a core at 15 ms, for a tick on time.
TICK_WAKE_EARLY_NS = 300_000
# Lockstep: wall time an instant waits for the odometry it names before it sets the node's
# time without it. DDS repairs a dropped sample within tens of ms (the writers' 20 ms
# heartbeat, rosenv's Fast DDS profile); this only bounds a sample that never comes.
LOCKSTEP_ODOM_WAIT_S = 1.0


class ControllerNode(Node):
    """Thin node around :class:`ControlLoop` (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        values = declare(self, CONTROLLER_NODE_PARAMETERS, read_only=("lockstep",))
        values.update(declare(self, PARAMETERS))
        check_parameters(self)
        self.config = controller_config(values)
        self.loop = ControlLoop(self.config)
        self._pending = None
        self._stopped = False
        self._last_diag_ns = None
        self.timing = LoopTiming()
        self._last_stats_ns = 0
        self._last_status = None
        self._was_tracking = False
        self._odom_received = 0
        self._odom_held = False
        self._reference_poses = 0
        self._odom_publishers = 0
        self._clock_jumps_logged = 0
        self._clock_state = "ok"
        self._time_topic = "/clock"      # what the node's time comes from (use_sim_time)
        self._instant = None             # lockstep: (t_ns, odom_ns, wall_ns) not yet set
        self._last_odom_ns = -1          # lockstep: stamp of the last odometry received
        self._instants_held = 0          # lockstep: instants that came before their odometry
        self._odom_wait_timeouts = 0     # ... and set the time without it
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._cmd_pub = self._make_cmd_publisher(self.config)
        self._ref_pub = self.create_publisher(
            Odometry, "reference_sample", qos.DATA,
            event_callbacks=qos.subscriber_log(self, "reference_sample"))
        self._state_pub = self.create_publisher(
            Float64MultiArray, "controller_state", qos.DATA,
            event_callbacks=qos.subscriber_log(self, "controller_state"))
        # Every tick's messages as CDR bytes patched in place (wire.OdometryCdr & co.):
        # a message object's conversion costs more than its publication.
        self._ref_cdr = wire.OdometryCdr(frame_id=self.config.frame_id,
                                             child_frame_id="reference")
        self._state_cdr = wire.StateCdr()
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        if self.config.lockstep:
            if not self._sim_time:
                raise ConfigError("lockstep needs use_sim_time: true")
            self._take_time_from_instants()
        # Raw: read in place (wire.odometry_from_cdr), three samples a tick at 5 ms.
        self._odom_sub = self.create_subscription(
            Odometry, "odom", self._on_odom,
            qos.LOCKSTEP_ODOMETRY if self.config.lockstep else qos.ODOMETRY, raw=True)
        # Raw: the CDR is read in place (adapters.path_from_cdr); a long Path turned into
        # Python objects would hold the executor, and every tick, for tenths of a second.
        # Read in a thread of its own and applied here in the order they came: read in
        # the callback, a long one held the tick behind it (tick gaps up to 36 ms).
        self._ref_reader = OrderedReader(self, self._read_reference, self._apply_reference,
                                         self._refuse_reference, errors=(adapters.BadMessage,),
                                         name="reference")
        self.create_subscription(Path, "reference", self._on_reference, qos.REFERENCE,
                                 raw=True)
        self._timer = self.create_timer(self.config.period, self._tick)
        self._timer.wake_early_ns = TICK_WAKE_EARLY_NS    # executor.LeanExecutor: on time
        self._timer.before_due = self._before_tick
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._speed_limit_sub = self._subscribe_speed_limits()
        self._monitor_sub = self._subscribe_monitor_state()
        self._last_diag_wall = 0
        self.create_timer(HEARTBEAT_S, self._heartbeat, clock=self._steady)
        self._clock_watch = None
        if self._sim_time:
            self._clock_watch = ClockWatch(self.config.clock_timeout,
                                           self._steady.now().nanoseconds)
            self.create_timer(CLOCK_CHECK_S, self._watch_clock, clock=self._steady)
        self._set_priority(self.config.realtime_priority)
        gc.collect()
        gc.freeze()  # what exists now is never garbage: keep it out of the collector's way
        self.get_logger().info(
            f"ready: {self.config.controller} every {self.config.period * 1e3:.1f} ms, "
            f"odom_timeout {self.config.odom_timeout} s, predict_odometry "
            f"{self.config.predict_odometry}, cmd_vel as "
            f"{'TwistStamped' if self.config.use_stamped else 'Twist'}")

    def _take_time_from_instants(self) -> None:
        """Lockstep: the node's time from the simulator's instants (the module docstring),
        through a reliable subscription. rclpy's time source subscribes ``/clock`` best
        effort, depth 1, and a sample DDS drops there is an instant this node never answers
        (the simulator then waits ``lockstep_timeout`` and advances without its command);
        its subscription goes, so that no copy of ``/clock`` can set the time as well."""
        for sub in list(self.subscriptions):
            if sub.topic_name == "/clock":
                self.destroy_subscription(sub)
        # Raw: read in place (wire.instant_from_cdr).
        sub = self.create_subscription(Int64MultiArray, "lockstep", self._on_instant,
                                       qos.LOCKSTEP, raw=True)
        self._time_topic = sub.topic_name

    def _on_instant(self, data: bytes) -> None:
        try:
            t_ns, odom_ns = wire.instant_from_cdr(data)
        except adapters.BadMessage as err:
            self.get_logger().warning(f"{self._time_topic} ignored: {err}",
                                      throttle_duration_sec=1.0)
            return
        # A newer instant replaces one still waiting: its odometry comes after that one's.
        self._instant = (t_ns, odom_ns, self._steady.now().nanoseconds)
        if self._last_odom_ns < odom_ns:
            # Its odometry is usually here already, queued behind it in this wait: taken
            # now, so that only an instant that came before its odometry waits (counted).
            drain(self._odom_sub, self._take_odom)
        if not self._release_instant():
            self._instants_held += 1

    def _release_instant(self, *, force: bool = False) -> bool:
        """Set the node's time to the waiting instant if its odometry has come (or
        ``force``); whether no instant is left waiting."""
        if self._instant is None:
            return True
        t_ns, odom_ns, _ = self._instant
        if self._last_odom_ns < odom_ns and not force:
            return False
        self._instant = None
        self.get_clock().set_ros_time_override(Time(nanoseconds=t_ns,
                                                    clock_type=ClockType.ROS_TIME))
        return True

    def _check_instant_wait(self, wall_ns: int) -> None:
        """An instant that waited :data:`LOCKSTEP_ODOM_WAIT_S` for its odometry goes on
        without it."""
        t_ns, odom_ns, since = self._instant
        if wall_ns - since < LOCKSTEP_ODOM_WAIT_S * 1e9:
            return
        self._odom_wait_timeouts += 1
        self.get_logger().warning(
            f"{self._time_topic}: no odometry stamped {odom_ns * 1e-9:.3f} s within "
            f"{LOCKSTEP_ODOM_WAIT_S} s of the instant {t_ns * 1e-9:.3f} s (the last one "
            f"received: {self._last_odom_ns * 1e-9:.3f} s): ticking without it",
            throttle_duration_sec=1.0)
        self._release_instant(force=True)

    def _set_priority(self, priority: int) -> None:
        set_realtime_priority(self.get_logger(), priority)

    def _make_cmd_publisher(self, config):
        self._cmd_cdr = wire.TwistCdr(stamped=config.use_stamped,
                                          frame_id=config.base_frame_id)
        return self.create_publisher(TwistStamped if config.use_stamped else Twist, "cmd_vel",
                                     qos.DATA, event_callbacks=qos.subscriber_log(self, "cmd_vel"))

    def _publish_cmd(self, v: float, w: float, stamp_ns: int) -> None:
        self._cmd_pub.publish(self._cmd_cdr(v, w, stamp_ns))

    # --- parameters -----------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params
                   if p.name in CONTROLLER_NODE_PARAMETERS or p.name in PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        base = self._pending or self.config
        try:
            candidate = base.with_values(changes, direction=self.loop.direction)
        except ConfigError as err:
            self.get_logger().warning(f"parameter change refused: {err}")
            return SetParametersResult(successful=False, reason=str(err))
        self._pending = candidate
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        new, self._pending = self._pending, None
        old = self.config
        rebuilt = self.loop.configure(new)
        if new.period != old.period:
            self._timer.timer_period_ns = int(round(new.period * 1e9))
        if new.realtime_priority != old.realtime_priority:
            self._set_priority(new.realtime_priority)
        if new.use_stamped != old.use_stamped:
            self.destroy_publisher(self._cmd_pub)
            self._cmd_pub = self._make_cmd_publisher(new)
        elif new.base_frame_id != old.base_frame_id:
            self._cmd_cdr = wire.TwistCdr(stamped=new.use_stamped,
                                              frame_id=new.base_frame_id)
        if new.frame_id != old.frame_id:
            self._ref_cdr = wire.OdometryCdr(frame_id=new.frame_id,
                                                 child_frame_id="reference")
        if self._clock_watch is not None and new.clock_timeout != old.clock_timeout:
            self._clock_watch.timeout_ns = int(round(new.clock_timeout * 1e9))
        self.config = new
        what = f"controller {new.controller} (state reset)" if rebuilt else "new parameters"
        self.get_logger().info(f"applied {what}")

    # --- inputs ---------------------------------------------------------------------
    def _on_odom(self, data: bytes, info) -> None:
        self._take_odom(data, info)
        if self._instant is not None:
            self._release_instant()

    def _take_odom(self, data: bytes, info) -> None:
        """One odometry sample (the tick drains them with this: an instant waiting for one
        is set after the tick, not in the middle of it)."""
        now = self.get_clock().now().nanoseconds
        try:
            sample = wire.odometry_from_cdr(data)
        except adapters.BadMessage as err:
            self.loop.reject_odometry()
            self.get_logger().warning(f"odometry ignored: {err}", throttle_duration_sec=1.0)
            return
        self._last_odom_ns = sample.t_ns   # received, whether held or refused below
        latched = self.loop.latch
        held = self.loop.on_odometry(sample, now, sequence=info.get("publication_sequence_number"))
        if not held:
            reason = self.loop.last_rejection
            detail = (f" ('{sample.frame_id}' -> '{sample.child_frame_id}', expected "
                      f"'{self.config.frame_id}' -> '{self.config.base_frame_id}'; set "
                      f"frame_id and base_frame_id to the odometry's frames)"
                      if reason == "frame" else "")
            self.get_logger().warning(f"odometry ignored: {REJECT_REASONS[reason]}{detail} "
                                      f"(stamp {sample.t_ns * 1e-9:.3f} s)",
                                      throttle_duration_sec=1.0)
        self._log_clock_jumps()
        if self.loop.latch is not None and latched is None:
            self._log_latch()
        self._odom_received += 1
        # Said of the first sample it holds, not the first it got: under sim time the first
        # can come before the first /clock and be refused (dwmr experiment waits for this line
        # and then lets time run: a first tick without odometry is not the core's).
        if held and not self._odom_held:
            self._odom_held = True
            self.get_logger().info("first odometry received")
            self._publish_diagnostics(now, force=True)

    def _on_reference(self, data: bytes) -> None:
        self._ref_reader.submit(data, self.get_clock().now().nanoseconds)

    def _read_reference(self, data: bytes):
        """The reference's TimedPath (in the reader thread), or BadMessage."""
        path = adapters.path_from_cdr(data)
        if self.config.check_frames and (frame_without_slash(path.frame_id)
                                         != frame_without_slash(self.config.frame_id)):
            raise adapters.BadMessage(f"the reference is in frame '{path.frame_id}', not "
                                      f"'{self.config.frame_id}' (frame_id)")
        return path

    def _refuse_reference(self, err: adapters.BadMessage, now: int) -> None:
        self.loop.set_reference(None)
        self._reference_poses = 0
        self.get_logger().error(f"reference refused, holding still: {err}")
        self._publish_diagnostics(now, force=True)

    def _apply_reference(self, path, now: int) -> None:
        conflicts = [d for d in sorted(path.directions) if self.loop.controller.k2_conflicts(d)]
        if conflicts:
            way = ("forward and backward (a cusp)" if len(path.directions) > 1 else
                   "backward" if conflicts[0] < 0 else "forward")
            self.get_logger().error(f"reference drives {way} but k2 = "
                                    f"{self.loop.controller.gains.k2} with k2_sign_rule off: "
                                    "holding still (Theorem 2)")
        released = self.loop.set_reference(path)
        self._reference_poses = path.size
        gc.collect()  # the message's objects, now, rather than in the middle of a tick
        gc.freeze()
        way = "backward" if path.direction < 0 else "forward"
        if path.relative:
            self.get_logger().info(
                f"reference: {path.size} poses over {path.end_ns * 1e-9:.3f} s, {way}, "
                "relative: starting at the first tick with fresh odometry")
        else:
            self.get_logger().info(
                f"reference: {path.size} poses from {path.start_ns * 1e-9:.3f} s to "
                f"{path.end_ns * 1e-9:.3f} s, {way}")
        if released is not None:
            self.get_logger().warning(f"a new reference releases the latched stop "
                                      f"({released.status.name}: {released.detail})")
        self._publish_diagnostics(now, force=True)

    def _subscribe_speed_limits(self):
        """nav2's ``speed_limit`` topic, where nav2_msgs is importable (the parameter
        alone otherwise)."""
        try:
            from nav2_msgs.msg import SpeedLimit
        except ImportError:
            self.get_logger().info("nav2_msgs is not importable: no speed_limit topic "
                                   "(the speed_limit parameter holds)")
            return None
        return self.create_subscription(SpeedLimit, "speed_limit", self._on_speed_limit,
                                        qos.SPEED_LIMIT)

    def _on_speed_limit(self, msg) -> None:
        before = self.loop.speed_limit
        if not self.loop.set_speed_limit(msg.speed_limit, msg.percentage):
            self.get_logger().warning(
                f"speed_limit ignored: {msg.speed_limit!r}"
                f"{' %' if msg.percentage else ' m/s'} is not a finite limit >= 0 (the "
                f"limit in force stays {before:g} m/s)", throttle_duration_sec=1.0)
        elif self.loop.speed_limit != before:
            self.get_logger().info(f"speed limit in force: {self.loop.speed_limit:g} m/s "
                                   "(0: none)")
        self._publish_diagnostics(self.get_clock().now().nanoseconds, force=True)

    def _subscribe_monitor_state(self):
        """nav2 collision_monitor's state, where nav2_msgs is importable (the hold is
        detected from the odometry alone otherwise, as it is when the monitor publishes no
        state: its ``state_topic`` is empty by default)."""
        try:
            from nav2_msgs.msg import CollisionMonitorState
        except ImportError:
            self.get_logger().info("nav2_msgs.msg.CollisionMonitorState is not importable: "
                                   "a held robot is seen in its odometry alone")
            return None
        return self.create_subscription(CollisionMonitorState, "collision_monitor_state",
                                        self._on_monitor_state, qos.COLLISION_MONITOR_STATE)

    def _on_monitor_state(self, msg) -> None:
        before = self.loop.monitor_action
        if not self.loop.set_monitor_state(msg.action_type):
            self.get_logger().warning(
                f"collision_monitor_state ignored: action_type {msg.action_type} is none of "
                f"nav2's 0-{len(MONITOR_ACTIONS) - 1} (the state in force stays "
                f"{MONITOR_ACTIONS[before]})", throttle_duration_sec=1.0)
        elif self.loop.monitor_action != before:
            self.get_logger().info(
                f"collision monitor: {MONITOR_ACTIONS[self.loop.monitor_action]} "
                f"(polygon {msg.polygon_name!r})")
        self._publish_diagnostics(self.get_clock().now().nanoseconds, force=True)

    def _on_reset(self, request, response):
        """``~/reset``: release a latched stop (the next tick stops again if its cause
        persists)."""
        released = self.loop.release()
        response.success = True
        if released is None:
            response.message = f"nothing latched (status {self.loop.status.name})"
        else:
            response.message = (f"released the latched stop {released.status.name}: "
                                 f"{released.detail}")
            self.get_logger().warning(f"~/reset: {response.message}")
        self._publish_diagnostics(self.get_clock().now().nanoseconds, force=True)
        return response

    def _log_clock_jumps(self) -> None:
        if self.loop.clock_jumps == self._clock_jumps_logged:
            return
        self._clock_jumps_logged = self.loop.clock_jumps
        before, after = self.loop.last_clock_jump
        self.get_logger().warning(
            f"clock jumped back from {before * 1e-9:.3f} s to {after * 1e-9:.3f} s: odometry "
            "held, controller state and a relative reference's start reset")
        self._publish_diagnostics(after, force=True)

    def _log_latch(self) -> None:
        latch = self.loop.latch
        self.get_logger().error(f"{latch.status.name.lower()}: {latch.detail}: stopped until "
                                "~/reset or a new reference")

    # --- the tick -------------------------------------------------------------------
    def _before_tick(self) -> None:
        """At the tick's early wake (wall time only): its reference segment, ahead of it."""
        self.loop.prepare(self.get_clock().now().nanoseconds
                          + self._timer.time_until_next_call())

    def _tick(self) -> None:
        clock = self.get_clock()
        now_ns = clock.now().nanoseconds
        if self._pending is not None:
            self._apply_pending()
        if self._clock_state != "ok":
            # A tick runs only when the clock has moved: it is back now, not at the next
            # check (CLOCK_CHECK_S later), so no zero command of the watchdog comes between
            # ticks (in lockstep it would release the simulator without this tick's command).
            self._clock_watch.state(now_ns, self._steady.now().nanoseconds)
            self._clock_back(now_ns)
        drain(self._odom_sub, self._take_odom)
        latched = self.loop.latch
        tick = self.loop.tick(now_ns)
        self._log_clock_jumps()
        if self.loop.latch is not None and latched is None:
            self._log_latch()
        cfg = self.config
        self._publish_cmd(tick.v, tick.w, clock.now().nanoseconds)
        # rcl has already moved the timer on by one period: its due instant is one period
        # before the next call (read after the publish, to keep it off the tick's path;
        # the time left first, so the figure errs long, not short).
        left_ns = self._timer.time_until_next_call()
        published_ns = clock.now().nanoseconds
        due_ns = published_ns + left_ns - self._timer.timer_period_ns
        tracking = tick.status is Status.TRACKING
        if tracking and self._was_tracking:  # loop timing while in control
            self.timing.add(tick.period - cfg.period, (published_ns - due_ns) * 1e-9)
        self._was_tracking = tracking
        ref = tick.ref
        if ref is not None:
            self._ref_pub.publish(self._ref_cdr(now_ns, ref.x, ref.y, ref.theta, ref.v, ref.w))
        self._state_pub.publish(self._state_cdr(self.loop.state_values(tick)))
        if tick.status is not self._last_status:
            text = f"{tick.status.name.lower()}: {tick.status.message}"
            if tick.status in (Status.GOAL_REACHED, Status.ENDED) and self.loop.goal_error:
                dist, dth = self.loop.goal_error
                text += f" ({dist * 1e3:.1f} mm, {dth:.4f} rad from the goal)"
            # (rclpy wants one severity per call site)
            if tick.status.level == "OK":
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)
            self._last_status = tick.status
        if now_ns - self._last_stats_ns >= STATS_EVERY_NS or self._last_stats_ns > now_ns:
            self._last_stats_ns = now_ns
            self.timing.summarize()
        self._publish_diagnostics(now_ns, tick=tick)
        if self._instant is not None:       # one that came during the tick, now it is done
            self._release_instant()

    def _heartbeat(self) -> None:
        """Diagnostics while the node clock stands still (sim time paused, no ticks), and a
        zero command again while the clock is missing; who publishes odometry."""
        publishers = self.count_publishers(self._odom_sub.topic_name)
        if publishers > 1 and publishers != self._odom_publishers:
            names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in
                            self.get_publishers_info_by_topic(self._odom_sub.topic_name)})
            self.get_logger().warning(
                f"{publishers} publishers on {self._odom_sub.topic_name} ({', '.join(names)}): "
                "odometry in other frames is refused, a pose that jumps stops the robot")
        self._odom_publishers = publishers
        if self._clock_state != "ok":
            self._publish_zero_for(self._clock_status())
            return
        if self._steady.now().nanoseconds - self._last_diag_wall >= HEARTBEAT_S * 1e9:
            self._publish_diagnostics(self.get_clock().now().nanoseconds, force=True)

    def _clock_status(self) -> Status:
        return Status.NO_CLOCK if self._clock_state == "never" else Status.CLOCK_LOST

    def _watch_clock(self) -> None:
        """No /clock (in lockstep, no instant), or one that stopped: no tick runs, so say so
        and stop here. An instant waiting for its odometry is a clock that runs."""
        wall = self._steady.now().nanoseconds
        if self._instant is not None:
            self._check_instant_wait(wall)
            if self._instant is not None:    # its own wait bounds it; its time comes next
                return
        now = self.get_clock().now().nanoseconds
        state = self._clock_watch.state(now, wall)
        last = self.loop._prev_tick_ns
        if state == "lost" and (last is None or now - last >= self._timer.timer_period_ns):
            state = "ok"    # a tick is due at this time: the timer runs it, time is not stuck
        if state == self._clock_state:
            return
        if state == "ok":
            self._clock_back(now)
            return
        self._clock_state = state
        text = (f"no {self._time_topic} within {self.config.clock_timeout} s (use_sim_time)"
                if state == "never" else
                f"{self._time_topic} stopped at {now * 1e-9:.3f} s for "
                f"{self.config.clock_timeout} s")
        self.get_logger().error(f"{self._clock_status().name.lower()}: {text}: zero command")
        self._publish_zero_for(self._clock_status())

    def _clock_back(self, now: int) -> None:
        self._clock_state = "ok"
        self.get_logger().info(f"{self._time_topic} is back ({now * 1e-9:.3f} s)")
        self._publish_diagnostics(now, force=True)

    def _publish_zero_for(self, status: Status) -> None:
        now = self.get_clock().now().nanoseconds
        tick = self.loop.hold(now, status)
        self._publish_cmd(0.0, 0.0, now)
        self._publish_diagnostics(now, tick=tick, force=True)

    def _publish_diagnostics(self, now_ns: int, *, tick=None, force: bool = False) -> None:
        period_ns = int(self.config.diagnostics_period * 1e9)
        last = self._last_diag_ns
        if not force and last is not None and 0 <= now_ns - last < period_ns:
            return
        self._last_diag_ns = now_ns
        self._last_diag_wall = self._steady.now().nanoseconds
        status = self.loop.status if tick is None else tick.status
        values = {"controller": self.config.controller, "status": status.name,
                  "period_s": self.config.period,
                  "measured_period_s": math.nan if tick is None else tick.period,
                  "odom_age_s": math.nan if tick is None else tick.odom_age,
                  "odom_received": self._odom_received,
                  "odom_rejected": self.loop.rejected_odometry,
                  **{f"odom_rejected_{reason}": n
                     for reason, n in self.loop.rejected_by_reason.items()},
                  "odom_publishers": self._odom_publishers,
                  "odom_sequence_resets": self.loop.sequence_resets,
                  "reference_poses": self._reference_poses,
                  "reference_start": self.loop.reference_start,
                  "latched": self.loop.latch is not None,
                  "latch": "" if self.loop.latch is None else
                           f"{self.loop.latch.status.name}: {self.loop.latch.detail}",
                  "clock": self._clock_state if self._sim_time else "system",
                  "clock_jumps": self.loop.clock_jumps,
                  **({"lockstep_instants_held": self._instants_held,
                      "lockstep_odometry_timeouts": self._odom_wait_timeouts}
                     if self.config.lockstep else {}),
                  "goal_reached": self.loop.goal_reached_ns is not None,
                  "goal_distance_m": math.nan if self.loop.goal_error is None
                                     else self.loop.goal_error[0],
                  "goal_heading_error_rad": math.nan if self.loop.goal_error is None
                                            else self.loop.goal_error[1],
                  "predict_odometry": self.config.predict_odometry,
                  "speed_limit_mps": self.loop.speed_limit,
                  "speed_limits_refused": self.loop.speed_limits_refused,
                  "ds_dt": self.loop.scaling.rate,
                  "delay_s": self.loop.scaling.delay_ns * 1e-9,
                  "held": self.loop.held,
                  "collision_monitor": MONITOR_ACTIONS[self.loop.monitor_action],
                  "collision_monitor_states_refused": self.loop.monitor_states_refused,
                  "held_ticks": self.loop.counts[Status.HELD]}
        values.update({f"count_{s.name.lower()}": n for s, n in self.loop.counts.items() if n})
        values.update(self.timing.summary)
        self._diag_pub.publish(adapters.diagnostics_msg(
            now_ns, f"{self.get_name()}: trajectory tracking", status.level, status.message,
            values))

    # --- stopping -------------------------------------------------------------------
    def publish_zero(self) -> None:
        """Publish a zero command and wait (at most 0.2 s) until it is acknowledged."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self._cmd_pub.publish(adapters.twist_msg(
                0.0, 0.0, stamped=self.config.use_stamped,
                stamp_ns=self.get_clock().now().nanoseconds, frame_id=self.config.base_frame_id))
            self._cmd_pub.wait_for_all_acked(Duration(seconds=0.2))
        except Exception as err:  # noqa: BLE001 - the context may already be gone
            self.get_logger().error(f"could not publish the final zero command: {err}")

    def on_shutdown(self, reason: str) -> None:
        self.publish_zero()
        self.get_logger().info(f"stopped ({reason}): zero command published")

    def destroy_node(self):
        self.publish_zero()
        self._ref_reader.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
