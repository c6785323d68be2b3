"""Untimed paths on the simulator, end to end: the ``plan`` topic and nav2's FollowPath action
served by the reference node, against the simulator and the controller as processes over
DDS (sim time, lockstep), with a FollowPath client in the test process.

One rig for the module: every test sends its path from where the robot stands after the
previous one (the test path ``config/trajectories/corners_cusp.csv`` put on the robot's
pose). Figures come from what the probe receives: ``cmd_vel``, ``reference_sample``,
``controller_state``, ``ground_truth`` and the controller's ``/diagnostics``."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.ros.nodes.follow_logic import FOLLOW_PARAMETERS
from dwmr_stsmc.ros.wire import adapters
from support.defaults import ACCEL_V, PERIOD
from support.nav2 import plan_msg, provide_nav2_msgs, require_nav2_msgs, skip_without_nav2_msgs
from support.nodes import RosRun, ros_runs, wait_log
from support.paths import TEST_PATH
from support.robots import FakeRobot, yaw_of

TEST_POINTS = np.loadtxt(TEST_PATH, delimiter=",", comments="#", skiprows=5)
LIMITS = {"v_max": 0.8, "a_max": 0.5, "w_max": 1.0, "a_lat_max": 0.5}
# The controller's and the action's goal tolerance (their defaults, passed to both).
GOAL_XY = FOLLOW_PARAMETERS["goal_xy_tolerance"].default
GOAL_THETA = FOLLOW_PARAMETERS["goal_theta_tolerance"].default
WALL_TIMEOUT = 90.0
SPEED_UP = 2.0        # sim seconds a wall second: what the probe's inboxes keep up with


class Rig:
    """The simulator (lockstep, /clock), the controller and the reference node (trajectory
    none) on sim time; the probe's inboxes and, with nav2_msgs, a FollowPath client (without
    it, ``nav2_missing`` says why: the plan topic needs none)."""

    def __init__(self, tmp_path, **reference_params) -> None:
        self.nav2_missing = provide_nav2_msgs()     # before the nodes start: their imports
        self.run = RosRun(tmp_path)
        probe = self.probe = self.run.probe
        self.cmds = probe.subscribe("cmd_vel", Twist, 100000)
        self.refs = probe.subscribe("reference_sample", Odometry, 100000)
        self.states = probe.subscribe("controller_state", Float64MultiArray, 100000)
        self.truth = probe.subscribe("ground_truth", Odometry, 100000)
        self.diags = probe.subscribe("/diagnostics", DiagnosticArray, 100000)
        self.plan_pub = probe.publisher("plan", Path, 1)
        self._parsed, self._status_log = 0, []
        self.sim = self.run.start("simulator", params={
            "publish_clock": True, "lockstep": True, "real_time_factor": SPEED_UP,
            "odom_period": 0.01})
        self.ctrl = self.run.start("controller", params={
            "use_sim_time": True, "goal_xy_tolerance": GOAL_XY,
            "goal_theta_tolerance": GOAL_THETA, "diagnostics_period": 0.05})
        self.ref = self.run.start("reference", params={
            "use_sim_time": True, "trajectory": "none", **LIMITS,
            "goal_xy_tolerance": GOAL_XY, "goal_theta_tolerance": GOAL_THETA,
            "plan_lead": 0.1 * SPEED_UP, **reference_params})
        self.client = None
        if self.nav2_missing is None:
            from nav2_msgs.action import FollowPath
            from rclpy.action import ActionClient

            self.FollowPath = FollowPath
            self.client = ActionClient(probe.node, FollowPath, "follow_path")
        self.ref.wait_for_log(r"first odometry received", 30.0)   # discovery can be slow
        # The clock running (lockstep with the controller), every endpoint discovered.
        assert probe.spin_until(lambda: (self.client is None or self.client.server_is_ready())
                                and len(self.truth) > 100 and len(self.diags) > 0,
                                30.0), self.run.logs()

    # --- the robot --------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float]:
        p = self.truth.last.pose.pose
        return p.position.x, p.position.y, yaw_of(p.orientation)

    def on_robot(self, local) -> np.ndarray:
        """Points given in the robot's frame (its pose now), in odom."""
        x, y, th = self.pose()
        local = np.asarray(local, dtype=float)
        c, s = math.cos(th), math.sin(th)
        return np.column_stack((x + c * local[:, 0] - s * local[:, 1],
                                y + s * local[:, 0] + c * local[:, 1]))

    def _statuses(self) -> list[tuple[int, str]]:
        """The controller's statuses on /diagnostics with their reception times (parsed
        once each)."""
        items = self.diags.items
        for t, msg in items[self._parsed:]:
            values = adapters.diagnostics_values(msg, "controller")
            if values is not None:
                self._status_log.append((t, values["status"]))
        self._parsed = len(items)
        return self._status_log

    def status(self) -> str | None:
        log = self._statuses()
        return log[-1][1] if log else None

    def statuses_since(self, t_ns: int) -> list[str]:
        return [s for t, s in self._statuses() if t >= t_ns]

    def commands(self, since_ns: int = 0) -> np.ndarray:
        return np.array([(t, m.linear.x, m.angular.z) for t, m in self.cmds.items
                         if t >= since_ns]).reshape(-1, 3)

    def references(self, since_ns: int = 0) -> np.ndarray:
        """``(sim_ns, x, y, theta, v, w)`` of the reference samples received since."""
        return np.array([(adapters.time_to_ns(m.header.stamp), m.pose.pose.position.x,
                          m.pose.pose.position.y, yaw_of(m.pose.pose.orientation),
                          m.twist.twist.linear.x, m.twist.twist.angular.z)
                         for t, m in self.refs.items if t >= since_ns]).reshape(-1, 6)

    def errors(self, since_ns: int = 0) -> np.ndarray:
        rows = [adapters.controller_state_from_msg(m) for t, m in self.states.items
                if t >= since_ns]
        return np.array([r["e"] for r in rows if math.isfinite(r["e"])])

    def wait_status(self, status: str, since_ns: int, timeout: float = WALL_TIMEOUT) -> bool:
        return self.probe.spin_until(lambda: status in self.statuses_since(since_ns), timeout,
                                     check=self.run.nodes.check_alive)

    def current(self) -> bool:
        """The probe has caught up: its newest ground truth is within 50 ms (sim) of the
        controller's newest reference sample (it can fall behind the lockstep)."""
        if not (self.truth.items and self.refs.items):
            return True
        return (adapters.time_to_ns(self.refs.last.header.stamp)
                - adapters.time_to_ns(self.truth.last.header.stamp)) < 50_000_000

    def settle(self, timeout: float = 30.0) -> None:
        """Until the robot stands (the controller holding still) in the probe's view."""
        def still():
            tw = self.truth.last.twist.twist
            return (self.status() in ("GOAL_REACHED", "ENDED", "NO_REFERENCE") and self.current()
                    and abs(tw.linear.x) < 1e-3 and abs(tw.angular.z) < 1e-3)
        assert self.probe.spin_until(still, timeout), self.run.logs()

    # --- the action -------------------------------------------------------------------
    def send(self, path: Path, *, feedback=None):
        goal = self.FollowPath.Goal(path=path)
        future = self.client.send_goal_async(goal, feedback_callback=feedback)
        assert self.probe.spin_until(future.done, 20.0)
        handle = future.result()
        assert handle.accepted
        return handle

    def result(self, handle, timeout: float = WALL_TIMEOUT):
        future = handle.get_result_async()
        assert self.probe.spin_until(future.done, timeout, check=self.run.nodes.check_alive), \
            self.run.logs()
        return future.result()

    def close(self) -> None:
        print(self.run.logs())
        if self.client is not None:
            self.client.destroy()
        self.run.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The module's rig, whether or not nav2_msgs is there (the plan topic needs none)."""
    rig = Rig(tmp_path_factory.mktemp("follow_path"))
    yield rig
    rig.close()


@pytest.fixture
def action(rig):
    """For a test of the FollowPath action on the rig: skipped without nav2_msgs."""
    skip_without_nav2_msgs(rig.nav2_missing)


needs_action = pytest.mark.usefixtures("action")


def _check_reference_limits(refs: np.ndarray, label: str) -> None:
    v, w = refs[:, 4], refs[:, 5]
    lat = np.abs(v * w)
    print(f"{label}: reference |v| max {np.abs(v).max():.4f} m/s, |w| max {np.abs(w).max():.4f} "
          f"rad/s, |v w| max {lat.max():.4f} m/s^2 ({len(refs)} samples)")
    assert np.abs(v).max() <= LIMITS["v_max"] * 1.005
    assert np.abs(w).max() <= LIMITS["w_max"] * 1.005
    assert lat.max() <= LIMITS["a_lat_max"] * 1.005
    t = refs[:, 0] * 1e-9
    dt = np.diff(t)
    # Consecutive ticks while moving (a relative reference starts at the controller's first
    # tick that can track it: the tick before it is the previous reference at rest).
    ok = (dt > 1e-4) & (dt < 1.5 * PERIOD) & (np.abs(v[:-1]) > 0.05) & (np.abs(v[1:]) > 0.05)
    accel = np.diff(np.abs(v))[ok] / dt[ok]
    k = int(np.argmax(np.abs(accel)))
    print(f"{label}: d|v_r|/dt {accel.min():.4f} .. {accel.max():.4f} m/s^2 (largest at "
          f"{t[:-1][ok][k]:.3f} s: v {v[:-1][ok][k]:.4f} -> {v[1:][ok][k]:.4f})")
    assert accel.max() <= LIMITS["a_max"] * 1.05 and accel.min() >= -LIMITS["a_max"] * 1.05


def _check_commands(cmds: np.ndarray, label: str) -> float:
    """Every command within the rate limits (one period of accel_v_max, accel_w_max); the
    largest step of v, for the printout."""
    dv = np.abs(np.diff(cmds[:, 1]))
    dw = np.abs(np.diff(cmds[:, 2]))
    moving = (np.abs(cmds[1:, 1]) > 0) | (np.abs(cmds[:-1, 1]) > 0)
    steps = dv[moving & (cmds[1:, 1] != 0)]        # a stop to zero is immediate, by design
    print(f"{label}: {len(cmds)} commands, largest step of v while driving "
          f"{steps.max(initial=0) * 1e3:.1f} mm/s, of w {dw.max(initial=0):.3f} rad/s")
    assert steps.max(initial=0.0) <= ACCEL_V * PERIOD * 1.01
    return float(steps.max(initial=0.0))


def test_plan_topic_path_with_corners_and_a_cusp_is_followed_to_rest(rig):
    rig.settle()
    points = rig.on_robot(TEST_POINTS)
    since = time.time_ns()
    rig.plan_pub.publish(plan_msg(points))
    assert rig.wait_status("TRACKING", since, 20.0), rig.run.logs()
    assert rig.wait_status("GOAL_REACHED", since), rig.run.logs()
    rig.settle()
    refs = rig.references(since)
    _check_reference_limits(refs, "plan topic")
    _check_commands(rig.commands(since), "plan topic")
    assert (refs[:, 4] < -0.1).any() and (refs[:, 4] > 0.1).any()     # the cusp
    e = rig.errors(since)
    x, y, th = rig.pose()
    dist = math.hypot(x - points[-1, 0], y - points[-1, 1])
    print(f"plan topic: tracking error max {e.max() * 1e3:.2f} mm, rms "
          f"{math.sqrt(np.mean(e ** 2)) * 1e3:.2f} mm; at rest {dist * 1e3:.2f} mm from the "
          f"last point; {(refs[-1, 0] - refs[0, 0]) * 1e-9:.1f} s of sim time")
    assert e.max() < 0.02 and dist < GOAL_XY
    assert abs(rig.truth.last.twist.twist.linear.x) < 1e-3


@needs_action
def test_follow_path_succeeds_with_none_and_the_robot_at_rest_within_tolerance(rig):
    from action_msgs.msg import GoalStatus

    rig.settle()
    points = rig.on_robot(TEST_POINTS)
    feedback = []
    since = time.time_ns()
    handle = rig.send(plan_msg(points), feedback=lambda f: feedback.append(
        (f.feedback.distance_to_goal, f.feedback.speed)))
    answer = rig.result(handle)
    rig.settle()
    fb = np.array(feedback)
    x, y, th = rig.pose()
    dist = math.hypot(x - points[-1, 0], y - points[-1, 1])
    print(f"FollowPath: status {answer.status}, error_code {answer.result.error_code} "
          f"({answer.result.error_msg}); {len(fb)} feedback messages, distance_to_goal "
          f"{fb[0, 0]:.2f} -> {fb[-1, 0]:.3f} m, speed max {fb[:, 1].max():.3f} m/s; robot "
          f"{dist * 1e3:.2f} mm from the end")
    assert answer.status == GoalStatus.STATUS_SUCCEEDED
    assert answer.result.error_code == rig.FollowPath.Result.NONE
    assert dist < GOAL_XY and abs(rig.truth.last.twist.twist.linear.x) < 1e-3
    assert fb[0, 0] > 10.0 and fb[-1, 0] < 0.1 and fb[:, 1].max() > 0.5
    assert "GOAL_REACHED" in rig.statuses_since(since)
    _check_reference_limits(rig.references(since), "FollowPath")


@needs_action
@pytest.mark.parametrize("kind, expect", [
    ("empty", "the plan is empty"),
    ("one-pose", "the plan has one pose"),
    ("nan", "pose 1 of the plan is not finite"),
    ("duplicates", "at least two distinct points, got 1"),
    ("no-frame", "the plan is in frame '', not 'odom'"),
    ("far-away", "m from the robot, more than plan_start_tolerance 0.5 m"),
], ids=lambda v: v if isinstance(v, str) and " " not in v else None)
def test_follow_path_refuses_a_bad_path_with_invalid_path_and_a_zero_command(rig, kind, expect):
    from action_msgs.msg import GoalStatus

    rig.settle()
    here = rig.on_robot([[0.0, 0.0], [1.0, 0.0]])
    paths = {"empty": plan_msg(np.zeros((0, 2))), "one-pose": plan_msg(here[:1]),
             "nan": plan_msg([here[0], [math.nan, 0.0], here[1]]),
             "duplicates": plan_msg([here[0], here[0], here[0]]),
             "no-frame": plan_msg(here, frame=""),
             "far-away": plan_msg(here + 5.0)}
    since = time.time_ns()
    answer = rig.result(rig.send(paths[kind]))
    rig.probe.spin_for(0.5)
    cmds = rig.commands(since)
    print(f"{kind}: status {answer.status}, error_code {answer.result.error_code}: "
          f"{answer.result.error_msg}; {len(cmds)} commands after, all zero: "
          f"{bool(np.all(cmds[:, 1:] == 0))}")
    assert answer.status == GoalStatus.STATUS_ABORTED
    assert answer.result.error_code == rig.FollowPath.Result.INVALID_PATH
    assert expect in answer.result.error_msg
    moving = cmds[np.any(cmds[:, 1:] != 0.0, axis=1)]
    # Commands came (the check is not vacuous), and none of them moves the robot.
    assert len(cmds) >= 3 and len(moving) == 0, (moving[:5], rig.statuses_since(since)[:20])


def test_a_bad_plan_on_the_topic_is_refused_and_the_robot_held(rig):
    rig.settle()
    log_at = len(rig.ref.log_text())
    since = time.time_ns()
    rig.plan_pub.publish(plan_msg(rig.on_robot([[0.0, 0.0], [1.0, 0.0]]), frame=""))
    assert rig.probe.spin_until(lambda: "plan refused" in rig.ref.log_text()[log_at:], 10.0)
    # A count of commands, not a time: a loaded machine may deliver fewer in 0.5 s.
    assert rig.probe.spin_until(lambda: len(rig.commands(since)) > 10, 10.0)
    line = next(ln for ln in rig.ref.log_text()[log_at:].splitlines() if "plan refused" in ln)
    print(line)
    assert "the plan is in frame '', not 'odom'" in line
    cmds = rig.commands(since)
    assert np.all(cmds[:, 1:] == 0.0)


def _straight(rig, length=8.0):
    return plan_msg(rig.on_robot([[0.0, 0.0], [length, 0.0]]))


def _wait_moving(rig, speed=0.4, timeout=30.0):
    assert rig.probe.spin_until(lambda: abs(rig.truth.last.twist.twist.linear.x) > speed,
                                timeout, check=rig.run.nodes.check_alive), rig.run.logs()


@needs_action
def test_cancel_stops_the_robot_with_a_zero_command(rig):
    from action_msgs.msg import GoalStatus

    rig.settle()
    handle = rig.send(_straight(rig))
    _wait_moving(rig)
    sent = time.time_ns()
    cancel = handle.cancel_goal_async()
    assert rig.probe.spin_until(cancel.done, 10.0)
    answer = rig.result(handle)
    rig.probe.spin_for(0.5)
    cmds = rig.commands(sent)
    zero = cmds[np.all(cmds[:, 1:] == 0.0, axis=1)]
    moving_after = cmds[(cmds[:, 0] > zero[0, 0]) & np.any(cmds[:, 1:] != 0.0, axis=1)]
    print(f"cancel: status {answer.status}; {int(np.sum(cmds[:, 0] < zero[0, 0]))} commands "
          f"between the cancel request and the first zero ({(zero[0, 0] - sent) * 1e-6:.0f} ms "
          f"wall), none moving after: {len(moving_after) == 0}")
    assert answer.status == GoalStatus.STATUS_CANCELED
    assert len(moving_after) == 0
    rig.settle()


@pytest.mark.parametrize("via", ["follow_path", "plan"])
def test_a_new_path_mid_run_takes_over_without_a_jump(rig, via):
    """A second path from where the robot is, while it drives at speed: taken over from the
    robot's speed; the command within the rate limits, the tracking error small throughout."""
    from action_msgs.msg import GoalStatus

    if via == "follow_path":
        skip_without_nav2_msgs(rig.nav2_missing)
    rig.settle()
    first = rig.send(_straight(rig)) if via == "follow_path" else None
    if first is None:
        rig.plan_pub.publish(_straight(rig))
    _wait_moving(rig, 0.6)
    since = time.time_ns()
    # Its first leg is long: the probe's view of the robot may lag (it keeps up with the
    # lockstep at SPEED_UP) and the robot joins the path where it is.
    path = plan_msg(rig.on_robot([[0.0, 0.0], [3.0, 0.0], [3.0, 1.5]]))
    second = rig.send(path) if via == "follow_path" else None
    if second is None:
        rig.plan_pub.publish(path)
    if first is not None:
        assert rig.result(first).status == GoalStatus.STATUS_ABORTED
    if second is not None:
        answer = rig.result(second)
        assert answer.status == GoalStatus.STATUS_SUCCEEDED, answer.result.error_msg
    else:
        assert rig.wait_status("GOAL_REACHED", since)
    refs = rig.references(since)
    step = _check_commands(rig.commands(since), f"take-over via {via}")
    dv_ref = np.abs(np.diff(refs[:, 4]))
    e = rig.errors(since)
    k = int(np.argmax(dv_ref))
    print(rig.ref.log_tail(5))
    print(f"take-over at {refs[k, 0] * 1e-9:.3f} s: v_r {refs[k, 4]:.4f} -> {refs[k + 1, 4]:.4f}, "
          f"x {refs[k, 1]:.4f} -> {refs[k + 1, 1]:.4f}")
    print(f"take-over via {via}: reference speed step max {dv_ref.max() * 1e3:.2f} mm/s per "
          f"tick, tracking error max {e.max() * 1e3:.2f} mm")
    assert dv_ref.max() <= LIMITS["a_max"] * PERIOD * 1.5 + 1e-3     # no jump in v_r
    assert e.max() < 0.02
    assert step <= ACCEL_V * PERIOD * 1.01


@pytest.fixture(params=["held", "not_judged"])
def stuck(tmp_path, request):
    """The controller and the reference node on the wall clock, the robot scripted by the
    test: its odometry stays where it is, whatever the commands. ``held``: the controller
    judges it held (its default); ``not_judged``: with ``hold_detect_time`` 0 it never does."""
    require_nav2_msgs()
    from nav2_msgs.action import FollowPath
    from rclpy.action import ActionClient

    with ros_runs(tmp_path) as run:
        probe = run.probe
        robot = FakeRobot(probe, pose=(1.0, 2.0, 0.5))
        run.start("controller", params={} if request.param == "held" else
                  {"hold_detect_time": 0.0})
        ref = run.start("reference", params={"trajectory": "none", "progress_time": 1.5,
                                             "hold_patience": 1.5})
        client = ActionClient(probe.node, FollowPath, "follow_path")
        cmds = probe.subscribe("cmd_vel", Twist, 10000)
        assert probe.spin_until(client.server_is_ready, 30.0)
        # A goal before the node has heard the robot is refused as TF_ERROR (CI: the goal
        # went 4 ms before the first odometry): not what is tested here.
        wait_log(run, ref, r"first odometry received", 30.0)
        yield run, client, cmds, ref, FollowPath, request.param
        robot.stop()
        client.destroy()


def test_a_robot_that_does_not_move_is_held_past_its_patience_or_fails_to_make_progress(stuck):
    """Held (the controller sees its commands not followed): the progress check waits and
    the hold ends the goal after hold_patience, PATIENCE_EXCEEDED, as nav2 ends one whose
    controller cannot act; not judged held: FAILED_TO_MAKE_PROGRESS after progress_time.
    Either way the goal is aborted and the command zero after it."""
    from action_msgs.msg import GoalStatus

    run, client, cmds, ref, FollowPath, how = stuck
    path = plan_msg([[1.0, 2.0], [1.0 + 3 * math.cos(0.5), 2.0 + 3 * math.sin(0.5)]])
    sent = time.time_ns()
    future = client.send_goal_async(FollowPath.Goal(path=path))
    assert run.probe.spin_until(future.done, 20.0)
    result = future.result().get_result_async()
    assert run.probe.spin_until(result.done, 20.0), run.logs()
    done = time.time_ns()
    answer = result.result()
    run.probe.spin_for(0.5)
    after = np.array([(m.linear.x, m.angular.z) for t, m in cmds.items if t > done + 0.1e9])
    driven = [m.linear.x for t, m in cmds.items if sent < t < done and m.linear.x != 0.0]
    print(f"stuck robot ({how}): {answer.result.error_code} {answer.result.error_msg} after "
          f"{(done - sent) * 1e-9:.2f} s (progress_time and hold_patience 1.5 s); "
          f"{len(driven)} non-zero commands before, {len(after)} zero after")
    assert answer.status == GoalStatus.STATUS_ABORTED
    if how == "held":
        # hold_detect_time (0.3 s) and the patience after it
        assert answer.result.error_code == FollowPath.Result.PATIENCE_EXCEEDED
        assert 1.8 <= (done - sent) * 1e-9 <= 3.8
        assert "hold_patience" in answer.result.error_msg
    else:
        assert answer.result.error_code == FollowPath.Result.FAILED_TO_MAKE_PROGRESS
        assert 1.5 <= (done - sent) * 1e-9 <= 3.5
    assert len(driven) > 10                     # the controller did try
    assert len(after) > 10 and np.all(after == 0.0)
