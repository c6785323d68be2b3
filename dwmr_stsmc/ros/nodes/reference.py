"""The reference node: a core trajectory, a planner's plan or a FollowPath goal, published as
a time-stamped nav_msgs/Path.

Publishes ``reference`` transient-local (late subscribers get it). Three sources:

* **Its parameters**, once at start and again whenever they change: a core shape
  (:data:`dwmr_stsmc.core.trajectories.SHAPES`) or a CSV file of ``t,x,y`` waypoints or of
  untimed ``x,y`` points; ``trajectory: none`` publishes nothing and waits for a plan. Each
  pose's ``header.stamp`` is the time it is due: absolute (``start_time`` on the node clock,
  wall or sim) or, with ``start_time`` 0, from zero, which the controller reads as "starting
  when it can first track it" (``start_delay`` makes it absolute: that long after
  publication). Endless shapes are published up to ``horizon``; one that ``duration`` or
  ``horizon`` cuts while moving then comes to rest within ``accel_limit`` (``ramp_out``, on
  by default); poses are ``sample_period`` apart, ``ramp_sample_period`` during the ramp-in
  (see :mod:`dwmr_stsmc.core.timed_path`).
* **``plan``** (nav_msgs/Path from any planner; its stamps are ignored): time-parameterised
  from the robot's pose and speed (``odom``, best effort) within ``v_max``, ``a_max``,
  ``decel_max``, ``w_max``, ``a_lat_max``, ``alpha_max``, ``corner_tolerance``, and
  published with absolute stamps starting ``plan_lead`` after it arrived, at that time, so
  the controller takes it over at once, from where the robot is, at its speed
  (:mod:`dwmr_stsmc.ros.nodes.follow_logic`). A plan that cannot be followed is refused in one
  line and the robot stopped.
* **``follow_path``**, a ``nav2_msgs/action/FollowPath`` action server (ROS 2 Jazzy's
  definition), when ``nav2_msgs`` is importable: each goal's path as a plan; feedback
  (``distance_to_goal``, ``speed``) every ``feedback_period``; success (``error_code``
  NONE) once the reference has ended and the robot is within ``goal_xy_tolerance`` /
  ``goal_theta_tolerance``; ``INVALID_PATH`` for an empty, one-pose, non-finite or
  frameless path or one too long for a Path's poses, ``TF_ERROR`` without odometry or
  without a transform into ``frame_id`` within ``tf_timeout``,
  ``FAILED_TO_MAKE_PROGRESS`` when the robot has not moved for ``progress_time``,
  ``PATIENCE_EXCEEDED`` when the controller has held the robot for ``hold_patience`` (each
  stops the robot; the progress check waits while it is held: the node reads the
  controller's ``controller_state``, its ``held`` and progress time, newest only); a cancel
  stops the robot; a new goal (or plan) preempts the running one, which is aborted, and
  takes over from the robot's speed. The execute callback is a coroutine
  that waits for a timer to finish its goal, so the single-threaded executor is never
  blocked.

**Plans in another frame** (nav2's, in ``map``): carried into ``frame_id`` through ``/tf``
and ``/tf_static`` when they arrive (:mod:`dwmr_stsmc.ros.nodes.tf_listener`), waiting up to
``tf_timeout`` for a transform; the running reference carried onto the plan again when a newer
transform moves what remains of it by more than ``retransform_distance`` /
``retransform_angle``, from the reference's own pose and speed
(:mod:`dwmr_stsmc.ros.nodes.plan_frames`). Without tf2_msgs only plans in ``frame_id``.

**Stopping the robot** is a reference at rest where it is (one pose, stamped now): the
controller's goal check then commands zero at once (``GOAL_REACHED``), as nav2's controller
server publishes a zero velocity on a cancel.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.bag.state import HELD_FIELD
from dwmr_stsmc.core.errors import ConfigError, DwmrError
from dwmr_stsmc.core.geometry import Transform2D
from dwmr_stsmc.core.ramp_out import RampOut
from dwmr_stsmc.core.timed_path import sample_times, sample_trajectory
from dwmr_stsmc.ros.nodes.follow_logic import (
    CODE_NAMES,
    FOLLOW_PARAMETERS,
    INVALID_PATH,
    NONE,
    TF_ERROR,
    UNKNOWN,
    GoalMonitor,
    Outcome,
    Plan,
    PlanError,
    RobotState,
    check_plan,
    reference_poses,
    splice_state,
    timed_plan,
)
from dwmr_stsmc.ros.nodes.plan_frames import (
    TfLookupError,
    correction,
    retransformed_plan,
    transform_plan,
)
from dwmr_stsmc.ros.nodes.tf_listener import MISSING, make_listener
from dwmr_stsmc.ros.param_files import check_parameters
from dwmr_stsmc.ros.params import REFERENCE_NODE_PARAMETERS, coerce, declare, trajectory_spec
from dwmr_stsmc.ros.process.runtime import run_node
from dwmr_stsmc.ros.wire import adapters, qos
from dwmr_stsmc.ros.wire import tick as wire

NO_TRAJECTORY = "none"
IDLE_PAUSE_S = 0.05   # s between looks at parameters and clock with follow_plans false
# The controller's state says whether it holds the robot for this long (its ticks are 15 ms
# apart; the controller's odom_timeout is 0.2 s): past it, a silent controller holds nothing.
CONTROLLER_STATE_FRESH_NS = 500_000_000


def check_source(values: dict) -> None:
    """ConfigError when the node would have nothing to publish, ever."""
    if values["trajectory"].strip().lower() == NO_TRAJECTORY and not values["follow_plans"]:
        raise ConfigError("trajectory none with follow_plans false: nothing to publish")


def build_trajectory(values: dict):
    """The core trajectory of the reference parameters (``ConfigError`` / ``TrajectoryError``):
    cut at ``duration``, or by ``horizon``; with ``ramp_out``, a cut while moving brought to
    rest after it (:class:`~dwmr_stsmc.core.ramp_out.RampOut`)."""
    duration = values["duration"] if values["duration"] > 0.0 else None
    spec = trajectory_spec(values)
    pose = dict(x0=values["x0"], y0=values["y0"], theta0=values["theta0"])
    if values["ramp_out"]:
        whole = spec.build(**pose)
        cut = min(duration or math.inf, values["horizon"])
        if whole.duration > cut:
            return RampOut(whole, cut, values["accel_limit"])
    return spec.build(**pose, duration=duration)


def reference_times(values: dict):
    """The trajectory of the reference parameters and the due times of its poses (ns after
    its start): up to ``horizon``, and through a ramp-out that follows it."""
    traj = build_trajectory(values)
    horizon = values["horizon"] + getattr(traj, "ramp_out", 0.0)
    return traj, sample_times(traj, horizon=horizon, sample_period=values["sample_period"],
                              ramp_sample_period=values["ramp_sample_period"])


def build_path(values: dict, now_ns: int) -> tuple[bytes, dict]:
    """The Path of the reference parameters (its CDR bytes), and a summary for the log."""
    traj, times = reference_times(values)
    x, y, yaw = sample_trajectory(traj, times)
    if values["start_time"] > 0.0:
        start_ns = int(round(values["start_time"] * 1e9))
    elif values["start_delay"] > 0.0:
        start_ns = now_ns + int(round(values["start_delay"] * 1e9))
    else:
        start_ns = 0
    msg = wire.path_cdr(times + start_ns, x, y, yaw, frame_id=values["frame_id"],
                        stamp_ns=now_ns)
    info = {"name": traj.name, "poses": len(times), "start_ns": start_ns,
            "length_s": float(times[-1]) * 1e-9,
            "direction": "backward" if getattr(traj, "direction", 1) < 0 else "forward"}
    return msg, info


class _Goal:
    """A FollowPath goal being served: its handle, its monitor, the future its coroutine
    waits on."""

    def __init__(self, handle, monitor: GoalMonitor | None) -> None:
        self.handle = handle
        self.monitor = monitor
        self.future = Future()
        self.last_feedback_ns = 0


@dataclass
class _Framed:
    """The running reference's plan in a frame of its own: the plan as given, the transform
    into ``frame_id`` the reference was made with, the leg of the plan it was on then."""

    plan: Plan
    used: Transform2D
    leg: int
    t_ns: int


@dataclass
class _Pending:
    """A plan waiting for a transform into ``frame_id`` until ``deadline_ns``; ``goal`` the
    FollowPath goal it is (None: the plan topic's)."""

    plan: Plan
    source: str
    since_ns: int
    deadline_ns: int
    goal: _Goal | None


def _same_frame(a: str, b: str) -> bool:
    return a.lstrip("/") == b.lstrip("/")


class ReferenceNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__("reference", **kwargs)
        self.values = declare(self, REFERENCE_NODE_PARAMETERS, read_only=("follow_plans",))
        self.follow = declare(self, FOLLOW_PARAMETERS)
        check_parameters(self)
        check_source(self.values)   # the node does not start without something to publish
        self._pub = self.create_publisher(Path, "reference", qos.REFERENCE)
        self._republish = None
        self._scheduled = None         # (timer, message) of a plan due to be published
        self._current = None           # the timed plan published last (None after a stop)
        self.robot: RobotState | None = None
        # The controller's newest tick: (its stamp, held, progress time s), ns.
        self.controller: tuple[int, bool, int | None] | None = None
        self._goal: _Goal | None = None
        self._result_type = None
        self._action = self._monitor_timer = None
        self._tf = None                # TfListener: /tf and /tf_static (None without tf2_msgs)
        self._framed: _Framed | None = None
        self._pending: _Pending | None = None
        if self.values["follow_plans"]:
            # Raw: the robot's pose is read from the CDR where it lies
            # (wire.odometry_from_cdr), not built as a message: at 200 Hz odometry that
            # was most of this node's CPU.
            self.create_subscription(Odometry, "odom", self._on_odom, qos.ODOMETRY, raw=True)
            self.create_subscription(Path, "plan", self._on_plan, qos.PLAN)
            self.create_subscription(Float64MultiArray, "controller_state",
                                     self._on_controller_state, qos.CONTROLLER_STATE_NEWEST)
            self._tf = make_listener(self)
            self._action = self._make_action_server()
            self._monitor_timer = self.create_timer(self.follow["feedback_period"],
                                                    self._monitor)
        else:
            # A run with nothing but its own trajectory (dwmr experiment): no wake-up for
            # each odometry sample, which in lockstep competes with the controller for a core.
            self.get_logger().info("follow_plans false: no plan, odom or follow_path")
        self.publish_reference()  # raises on a bad configuration: the node does not start
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info("ready")

    def after_spin_once(self) -> None:
        """With ``follow_plans`` false nothing is on a deadline: the node only answers its
        parameters (a change republishes) and keeps its clock. It then looks every
        :data:`IDLE_PAUSE_S`, not at each ``/clock`` (the time source keeps only the newest):
        in lockstep that wake-up at every tick cost a fifth of the recorded run's speed on
        two cores. (runtime.run_node calls this after each turn of the spin loop.)"""
        if not self.values["follow_plans"]:
            time.sleep(IDLE_PAUSE_S)

    # --- the parameter trajectory ----------------------------------------------------
    def publish_reference(self) -> None:
        if self.values["trajectory"].strip().lower() == NO_TRAJECTORY:
            self.get_logger().info("trajectory none: waiting for a plan"
                                   + (" or a follow_path goal" if self._action else ""))
            return
        msg, info = build_path(self.values, self.get_clock().now().nanoseconds)
        self._unschedule()
        self._current = None
        self._framed = self._pending = None
        self._pub.publish(msg)
        start = "on reception" if info["start_ns"] == 0 else f"at {info['start_ns'] * 1e-9:.3f} s"
        self.get_logger().info(
            f"published {info['name']} ({info['direction']}): {info['poses']} poses over "
            f"{info['length_s']:.1f} s, starting {start}")

    def _on_set_parameters(self, params) -> SetParametersResult:
        candidate, follow = dict(self.values), dict(self.follow)
        try:
            for p in params:
                if p.name in REFERENCE_NODE_PARAMETERS:
                    candidate[p.name] = coerce(p.name, REFERENCE_NODE_PARAMETERS[p.name], p.value)
                elif p.name in FOLLOW_PARAMETERS:
                    follow[p.name] = coerce(p.name, FOLLOW_PARAMETERS[p.name], p.value)
            check_source(candidate)
            if candidate["trajectory"].strip().lower() != NO_TRAJECTORY:
                reference_times(candidate)
        except (DwmrError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        changed = candidate != self.values
        self.values, self.follow = candidate, follow
        if (self._monitor_timer is not None
                and follow["feedback_period"] != self._monitor_timer.timer_period_ns * 1e-9):
            self._monitor_timer.timer_period_ns = int(round(follow["feedback_period"] * 1e9))
        # Publish after the parameters are stored, outside this callback.
        if changed and self._republish is None:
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

    # --- the robot -------------------------------------------------------------------
    def _on_odom(self, data: bytes) -> None:
        try:
            s = wire.odometry_from_cdr(data)
        except adapters.BadMessage:
            return
        if s.frame_id.lstrip("/") != self.values["frame_id"].lstrip("/"):
            return      # a pose in another frame cannot start a plan in frame_id
        if self.robot is None:
            self.get_logger().info("first odometry received: plans start from the robot")
        if self.robot is None or s.t_ns > self.robot.t_ns:
            self.robot = RobotState(s.t_ns, s.x, s.y, s.theta, s.v, s.w)

    def _on_controller_state(self, msg) -> None:
        try:
            fields = adapters.controller_state_from_msg(msg)
            t_ns = int(fields["stamp_sec"]) * 1_000_000_000 + int(fields["stamp_nsec"])
            s_sec, s_nsec = fields.get("s_sec", math.nan), fields.get("s_nsec", math.nan)
            s_ns = (int(s_sec) * 1_000_000_000 + int(s_nsec)
                    if math.isfinite(s_sec) and math.isfinite(s_nsec) else None)
            held = fields.get(HELD_FIELD, 0.0) == 1.0
        except (adapters.BadMessage, KeyError, ValueError, OverflowError):
            return      # not the controller's layout: nothing to learn from it
        if self.controller is None or t_ns > self.controller[0]:
            self.controller = (t_ns, held, s_ns)

    def _controller_now(self, now_ns: int, start_ns: int) -> tuple[bool, int | None]:
        """Whether the controller holds the robot now, and its progress time along the
        reference that started at ``start_ns``: from its newest state if that is fresh (a
        controller gone silent holds nothing) and of a tick since that start (before it,
        the controller followed another reference)."""
        c = self.controller
        if c is None or abs(now_ns - c[0]) > CONTROLLER_STATE_FRESH_NS or c[0] < start_ns:
            return False, None
        return c[1], c[2]

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- plans -----------------------------------------------------------------------
    def _on_plan(self, msg: Path) -> None:
        if self._goal is not None:
            self._finish(Outcome(False, NONE, "preempted by a plan on the plan topic"),
                         stop=False)
        try:
            self._start_any(adapters.plan_from_msg(msg), "plan", None)
        except (PlanError, adapters.BadMessage) as err:
            self.get_logger().error(f"plan refused: {err}")
            self._stop_robot("the plan was refused")

    def _start_plan(self, plan, source: str) -> GoalMonitor:
        """Time-parameterise ``plan`` from the robot and publish it when due (PlanError).

        From a robot at rest (and no reference of this node running) the Path is relative
        (stamps from zero): the controller starts it at its first tick that can track it,
        however long the time-parameterisation took or the Path travelled. Otherwise it is
        due ``plan_lead`` from now, from the robot's state then, on the running reference
        where the robot is (:func:`splice_state`), and published at that time."""
        now = self._now()
        lead_ns = int(round(self.follow["plan_lead"] * 1e9))
        current = self._current if self._current is not None and \
            self._current.end > now * 1e-9 else None
        at_rest = current is None and self.robot is not None and \
            abs(self.robot.v) < 1e-3 and abs(self.robot.w) < 1e-3
        start_ns = now + lead_ns
        try:
            traj, notes = timed_plan(plan, self.robot, self.follow,
                                     frame_id=self.values["frame_id"], now_ns=now,
                                     start_ns=start_ns, current=current)
        except adapters.BadMessage as err:
            raise PlanError(str(err)) from err
        stamps, x, y, yaw = reference_poses(traj, 0, self.values["sample_period"])
        msg = wire.path_cdr(stamps + (0 if at_rest else start_ns), x, y, yaw,
                            frame_id=self.values["frame_id"], stamp_ns=now)
        if at_rest:
            # Relative: the controller starts it at its first tick that can track it,
            # however long the above took or the Path travelled; about now, for this node.
            start_ns = self._now()
            traj.shift(start_ns * 1e-9)
        self._current = traj
        for note in notes:
            self.get_logger().warning(f"{source}: {note}")
        self.get_logger().info(
            f"{source}: {len(plan.xy)} poses time-parameterised into {len(stamps)}: "
            f"{traj.length:.2f} m in {traj.duration:.2f} s, {traj.cusps} cusp(s), from "
            f"{self.robot.v:+.3f} m/s, "
            + ("relative (the robot at rest)" if at_rest else f"due at {start_ns * 1e-9:.3f} s"))
        self._schedule(msg, 0 if at_rest else start_ns)   # at rest: publish at once
        return GoalMonitor(traj, self.follow, start_ns=start_ns)

    # --- plans in another frame ------------------------------------------------------
    def _start_any(self, plan, source: str, goal: _Goal | None) -> GoalMonitor | None:
        """:meth:`_start_plan` for a plan in any frame: one in ``frame_id`` at once; one in
        another frame carried into it through TF when a transform is there, else kept
        waiting for one (None; :meth:`_tf_tick` starts it or ends it with TF_ERROR after
        ``tf_timeout``). PlanError at once for a plan that cannot be followed in any frame,
        and TF_ERROR without tf2_msgs."""
        self._pending = None
        frame = self.values["frame_id"]
        if not plan.frame_id.lstrip("/") or _same_frame(plan.frame_id, frame):
            self._framed = None
            return self._start_plan(plan, source)
        check_plan(plan, frame_id=plan.frame_id)
        if self._tf is None:
            raise PlanError(f"the plan is in frame '{plan.frame_id}', not '{frame}' (frame_id), "
                            f"and {MISSING}", TF_ERROR)
        try:
            tf = self._tf.lookup(frame, plan.frame_id)
        except TfLookupError as err:
            wait = self.follow["tf_timeout"]
            now = self._now()
            self._pending = _Pending(plan, source, now, now + int(round(wait * 1e9)), goal)
            self.get_logger().info(f"{source}: plan in '{plan.frame_id}': waiting up to "
                                   f"{wait:g} s (tf_timeout) for a transform into '{frame}' "
                                   f"({err})")
            return None
        return self._start_transformed(plan, tf, source)

    def _start_transformed(self, plan, tf: Transform2D, source: str) -> GoalMonitor:
        frame = self.values["frame_id"]
        monitor = self._start_plan(transform_plan(plan, tf, frame),
                                   f"{source} (from '{plan.frame_id}')")
        self._framed = _Framed(plan, tf, 0, self._now())
        self.get_logger().info(f"{source}: '{plan.frame_id}' -> '{frame}' is x {tf.x:+.3f} m, "
                               f"y {tf.y:+.3f} m, yaw {math.degrees(tf.yaw):+.2f} deg")
        return monitor

    def _tf_tick(self) -> None:
        """Every feedback_period: a plan waiting for its transform started, or ended with
        TF_ERROR at its deadline; the running reference carried onto its plan again when
        the transform has moved it by more than ``retransform_distance`` /
        ``retransform_angle``."""
        pending = self._pending
        if pending is not None:
            if pending.goal is not None and pending.goal is not self._goal:
                self._pending = None                 # its goal has ended meanwhile
            elif pending.goal is not None and pending.goal.handle.is_cancel_requested:
                self._pending = None
                self._finish(Outcome(False, NONE, "canceled by the client"), stop=True,
                             canceled=True)
            else:
                try:
                    self._wait_transform(pending)
                except Exception as err:  # noqa: BLE001 - a timer's exception ends the node
                    self._pending = None
                    self._fail(PlanError(f"starting the plan failed: {err}", UNKNOWN),
                               pending.goal, pending.source)
        if self._framed is not None and self._pending is None:
            try:
                self._follow_transform()
            except PlanError as err:
                self._fail(err, self._goal, "the plan carried into the frame again")
            except Exception as err:  # noqa: BLE001 - a timer's exception ends the node
                self._fail(PlanError(f"carrying the plan into the frame again failed: {err}",
                                     UNKNOWN), self._goal, "the plan carried into the frame again")

    def _wait_transform(self, pending: _Pending) -> None:
        frame = self.values["frame_id"]
        try:
            tf = self._tf.lookup(frame, pending.plan.frame_id)
        except TfLookupError as err:
            now = self._now()
            if now < pending.deadline_ns:
                return
            self._pending = None
            self._fail(PlanError(f"no transform from '{pending.plan.frame_id}' to '{frame}' "
                                 f"within tf_timeout {self.follow['tf_timeout']:g} s (waited "
                                 f"{(now - pending.since_ns) * 1e-9:.2f} s): {err}"
                                 f"{self._tf.refusals()}", TF_ERROR),
                       pending.goal, pending.source)
            return
        self._pending = None
        try:
            monitor = self._start_transformed(pending.plan, tf, pending.source)
        except PlanError as err:
            self._fail(err, pending.goal, pending.source)
            return
        if pending.goal is not None:
            pending.goal.monitor = monitor

    def _fail(self, err: PlanError, goal: _Goal | None, source: str) -> None:
        """A plan that cannot go on: its goal ended with the error's code, or (the plan
        topic's) refused in one line; the robot stopped either way."""
        if goal is not None and goal is self._goal:
            self.get_logger().error(f"follow_path goal refused ({CODE_NAMES[err.code]}): {err}")
            self._finish(Outcome(False, err.code, str(err)), stop=True)
        else:
            self.get_logger().error(f"plan refused ({source}): {err}")
            self._stop_robot("the plan was refused")

    def _follow_transform(self) -> None:
        """The running reference onto its plan as the newest transform puts it (see
        :meth:`_tf_tick`); what remains of the plan is what is measured."""
        framed, frame = self._framed, self.values["frame_id"]
        try:
            tf = self._tf.lookup(frame, framed.plan.frame_id)
        except TfLookupError:
            return          # a link lost: the reference made with the last one goes on
        dist, turn = correction(framed.used, tf, framed.plan.xy[framed.leg:])
        if dist <= self.follow["retransform_distance"] and turn <= self.follow["retransform_angle"]:
            return
        if self.robot is None:
            return
        now = self._now()
        start_ns = now + int(round(self.follow["plan_lead"] * 1e9))
        current = self._current
        goal = self._goal if self._goal is not None and self._goal.monitor is not None else None
        what = (f"'{framed.plan.frame_id}' -> '{frame}' moved the remaining plan by "
                f"{dist * 1e3:.1f} mm, {math.degrees(turn):.2f} deg")
        if current is None or current.end <= start_ns * 1e-9:
            if goal is None:
                self._framed = None      # a plan (no goal) ended: nothing left to carry
                return
            # The reference has ended, the goal not yet: the goal where the plan's end is.
            (end,), (end_yaw,) = tf.apply(framed.plan.xy[-1:], framed.plan.yaw[-1:])
            here = self.robot.predicted(now)
            framed.used, framed.leg, framed.t_ns = tf, len(framed.plan.xy) - 2, now
            monitor = goal.monitor
            monitor.goal = monitor.goal._replace(x=float(end[0]), y=float(end[1]),
                                                 theta=float(end_yaw))
            if monitor.at_goal(here)[0]:
                self.get_logger().info(f"tf: {what}: the robot is within the goal tolerance "
                                       "of the plan's end there")
                return
            if math.hypot(end[0] - here.x, end[1] - here.y) < 1e-3:
                return      # no leg to drive: the goal check judges the heading
            self.get_logger().info(f"tf: {what}: to the plan's end from the robot")
            monitor = self._start_plan(Plan(frame, np.array([[here.x, here.y], end]),
                                            np.array([here.theta, float(end_yaw)])), "tf")
        else:
            here = splice_state(self.robot, current, start_ns)
            reach = self.follow["v_max"] * max((now - framed.t_ns) * 1e-9, 0.0) \
                + self.follow["plan_start_tolerance"] + 1.0
            moved = retransformed_plan(framed.plan, tf, framed.used, here, framed.leg, reach,
                                       self.follow["corner_tolerance"])
            if moved is None:
                return      # turning, or at a vertex: on a later tick
            self.get_logger().info(f"tf: {what}: carried onto it again from the reference "
                                   f"on leg {moved.leg}")
            monitor = self._start_plan(Plan(frame, moved.xy, moved.yaw), "tf")
            framed.used, framed.leg, framed.t_ns = tf, moved.leg, now
        if goal is not None and goal is self._goal:
            goal.monitor = monitor.carry_on(goal.monitor)

    def _schedule(self, msg: bytes, due_ns: int) -> None:
        """Publish ``msg`` (a Path's bytes) at ``due_ns`` on the node clock (at once if that
        has passed)."""
        self._unschedule()
        if due_ns == 0:                      # relative: as soon as possible
            self._pub.publish(msg)
            return
        wait = (due_ns - self._now()) * 1e-9
        if wait <= 0.0:
            if wait < -0.01:
                self.get_logger().warning(f"reference published {-wait * 1e3:.0f} ms after its "
                                          "start (plan_lead too short for this machine)")
            self._pub.publish(msg)
            return
        timer = self.create_timer(wait, self._publish_scheduled)
        self._scheduled = (timer, msg)

    def _publish_scheduled(self) -> None:
        if self._scheduled is None:
            return
        timer, msg = self._scheduled
        self._scheduled = None
        self.destroy_timer(timer)
        self._pub.publish(msg)

    def _unschedule(self) -> None:
        if self._scheduled is not None:
            self.destroy_timer(self._scheduled[0])
            self._scheduled = None

    def _stop_robot(self, reason: str) -> None:
        """A reference at rest where the robot is: the controller commands zero at once."""
        self._unschedule()
        self._current = None
        self._framed = self._pending = None
        now = self._now()
        frame = self.values["frame_id"]
        if self.robot is None:
            msg = wire.path_cdr([], [], [], [], frame_id=frame, stamp_ns=now)
        else:
            r = self.robot.predicted(now)
            msg = wire.path_cdr([now], [r.x], [r.y], [r.theta], frame_id=frame, stamp_ns=now)
        self._pub.publish(msg)
        self.get_logger().warning(f"robot stopped: {reason}")

    # --- FollowPath --------------------------------------------------------------------
    def _make_action_server(self):
        try:
            from nav2_msgs.action import FollowPath
        except ImportError:
            self.get_logger().info("nav2_msgs is not importable: follow_path (FollowPath) "
                                   "is not served; plan is")
            return None
        from rclpy.action import ActionServer, CancelResponse, GoalResponse

        self._result_type = FollowPath.Result
        self._feedback_type = FollowPath.Feedback
        return ActionServer(self, FollowPath, "follow_path", execute_callback=self._execute,
                            goal_callback=lambda _goal: GoalResponse.ACCEPT,
                            cancel_callback=lambda _handle: CancelResponse.ACCEPT,
                            callback_group=ReentrantCallbackGroup(),
                            goal_service_qos_profile=qos.ACTION_SERVICES,
                            cancel_service_qos_profile=qos.ACTION_SERVICES,
                            result_service_qos_profile=qos.ACTION_SERVICES)

    async def _execute(self, handle):
        """Serve one goal: start it, then wait (without blocking the executor) until the
        monitor timer, a cancel, a preemption or a refusal finishes it."""
        if self._goal is not None:
            self._finish(Outcome(False, NONE, "preempted by a new goal"), stop=False)
        goal = _Goal(handle, None)
        self._goal = goal
        try:
            plan = adapters.plan_from_msg(handle.request.path)
            goal.monitor = self._start_any(plan, "follow_path", goal)
        except (PlanError, adapters.BadMessage) as err:
            code = err.code if isinstance(err, PlanError) else INVALID_PATH
            self.get_logger().error(f"follow_path goal refused ({CODE_NAMES[code]}): {err}")
            self._finish(Outcome(False, code, str(err)), stop=True)
        except Exception as err:  # noqa: BLE001 - an unexpected failure still answers the client
            self.get_logger().error(f"follow_path goal failed: {err}")
            self._finish(Outcome(False, UNKNOWN, str(err)), stop=True)
        return await goal.future

    def _finish(self, outcome: Outcome, *, stop: bool, canceled: bool = False) -> None:
        """End the current goal with ``outcome`` (and stop the robot with ``stop``)."""
        goal, self._goal = self._goal, None
        if goal is None:
            return
        self._framed = None     # a goal ended: a later transform moves nothing
        if stop:
            self._stop_robot(outcome.message)
        result = self._result_type(error_code=outcome.code, error_msg=outcome.message)
        if canceled:
            goal.handle.canceled()
        elif outcome.succeeded:
            goal.handle.succeed()
        else:
            goal.handle.abort()
        if canceled or outcome.succeeded:   # (rclpy wants one severity per call site)
            self.get_logger().info(f"follow_path goal {'canceled' if canceled else 'succeeded'}"
                                   f": {outcome.message}")
        else:
            self.get_logger().warning(f"follow_path goal aborted "
                                      f"({CODE_NAMES.get(outcome.code, outcome.code)}): "
                                      f"{outcome.message}")
        goal.future.set_result(result)

    def _monitor(self) -> None:
        """The running goal, every feedback_period: cancel, outcome, feedback."""
        self._tf_tick()
        goal = self._goal
        if goal is None or goal.monitor is None:
            return
        now = self._now()
        if goal.handle.is_cancel_requested:
            self._finish(Outcome(False, NONE, "canceled by the client"), stop=True,
                         canceled=True)
            return
        held, progress_ns = self._controller_now(now, goal.monitor.start_ns)
        outcome = goal.monitor.update(now, self.robot, held=held)
        if outcome is not None:
            self._finish(outcome, stop=not outcome.succeeded)
            return
        feedback = self._feedback_type()
        feedback.distance_to_goal = goal.monitor.distance_to_goal(now, self.robot, progress_ns)
        feedback.speed = math.nan if self.robot is None else abs(self.robot.v)
        goal.handle.publish_feedback(feedback)

    def on_shutdown(self, reason: str) -> None:
        if self._goal is not None:
            self._finish(Outcome(False, UNKNOWN, f"the reference node stopped ({reason})"),
                         stop=True)


def main(args=None) -> int:
    return run_node(ReferenceNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
