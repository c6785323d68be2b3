"""Faults of the reference, and a robot far from it, injected into a running controller node.

The test process is the robot (odometry at 50 Hz on the reference, 2 cm behind) and the
reference's publisher (a transient-local ``nav_msgs/Path``, each pose due at its stamp).
Where the reference cannot be followed the controller must not move the robot, say why in
one log line and on ``/diagnostics``, and take a good new reference over at its next tick.
"""

import math
import time

import numpy as np
import pytest
from nav_msgs.msg import Path

from dwmr_stsmc.ros.wire import adapters
from support.defaults import ACCEL_V, ACCEL_W, PERIOD
from support.nodes import LOGGED_AT, logged_ns, ros_runs, wait_log
from support.robots import FakeRobot, start_tracking
from support.watch import Watch, finite_and_limited

# A 300 s reference (15,000 poses, 1.2 MB): DDS delivers it in 15-25 ms on loopback here,
# idle; publication to the first tick on it, on a busy machine.
LARGE_PATH_END_TO_END_S = 2.0
TICK_SLACK_S = 0.01        # a tick's lateness on a shared 2-core machine
END_TO_END_S = 1.0         # publication here to the controller's zero tick, on a busy machine


def _wait_tracking(run, watch):
    assert run.spin_until(watch.moving, 20.0), run.logs()


def _follow_new(run, ctrl, robot, trajectory="C1", **kwargs):
    """Publish a new reference for the robot to follow, starting where the robot is; wait
    until the controller has it. (One starting elsewhere races the fake robot's jump to it:
    under load a tick saw the new reference with the old odometry, 1.6-2.3 m away, and
    latched TOO_FAR.)"""
    log_at = len(ctrl.log_text())
    kwargs.setdefault("here", True)
    sent_ns = robot.replace_reference(trajectory, **kwargs)
    wait_log(run, ctrl, rf"reference: \d+ poses from {robot.start_ns * 1e-9:.3f} s", 5.0,
             since=log_at)
    return sent_ns


def _held_still(run, watch, since_ns, until_ns=None, *, ticks=6):
    """Every tick the controller stamped after ``since_ns`` (up to ``until_ns``) commanded
    zero, and there were at least ``ticks`` of them: waited for, by the controller's own
    stamps, since a busy machine delivers them here late."""
    def rows():
        return [r for r in watch.state_rows() if r["t_ns"] > since_ns
                and (until_ns is None or r["t_ns"] <= until_ns)]

    assert run.spin_until(lambda: len(rows()) >= ticks, 10.0), run.logs()
    return all(r["v_cmd"] == 0.0 and r["w_cmd"] == 0.0 for r in rows())


def test_no_reference_no_motion(ros_run):
    ctrl = ros_run.start("controller")
    watch = Watch(ros_run.probe)
    FakeRobot(ros_run.probe, publish_path=False)
    t0 = time.time_ns()
    ros_run.probe.spin_for(0.8)
    # (the diagnostics subscription may still be discovering the controller under load)
    assert ros_run.spin_until(lambda: watch.last_diagnostics().get("odom_received", 0) > 0,
                              10.0), ros_run.logs()
    diag = watch.last_diagnostics()
    print(f"no reference: {watch.commands(t0).shape[0]} commands, all zero; status "
          f"{diag['status']}: {diag['_message']}")
    assert _held_still(ros_run, watch, t0)
    assert diag["status"] == "NO_REFERENCE" and diag["odom_received"] > 0
    assert "no reference yet: holding still" in ctrl.log_text()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with ros_runs(tmp_path_factory.mktemp("faults_reference")) as run:
        # The fake robot jumps to the start of each new reference it follows: a jump of
        # the odometry, which the controller would rightly latch (test_faults_safety.py).
        ctrl, watch, robot = start_tracking(run, {"odom_jump_xy": 0.0, "odom_jump_theta": 0.0})
        yield run, ctrl, watch, robot


def _bad_path(kind, robot):
    """A Path the controller must refuse, built from the robot's current one."""
    good = robot.path
    msg = Path()
    msg.header = good.header
    if kind == "empty":
        return msg
    msg.poses = list(good.poses[:200])
    if kind == "non-monotonic":
        msg.poses[100].header.stamp = msg.poses[50].header.stamp
    elif kind == "non-finite":
        msg.poses[100].pose.position.y = math.nan
    elif kind == "non-unit-quaternion":
        msg.poses[100].pose.orientation.w = 3.0
    return msg


REFUSED = {"empty": "the reference path is empty",
           "non-monotonic": "do not increase at pose 100",
           "non-finite": "pose 100 of the reference path is not finite",
           "non-unit-quaternion": "pose 100 of the reference path: quaternion of norm"}


@pytest.mark.parametrize("kind", list(REFUSED), ids=list(REFUSED))
def test_unusable_reference_mid_run_holds_still_and_says_why(rig, kind):
    run, ctrl, watch, robot = rig
    _follow_new(run, ctrl, robot)          # a good one first, followed by the robot
    _wait_tracking(run, watch)
    log_at = len(ctrl.log_text())
    sent_ns = time.time_ns()
    robot.path_pub.publish(_bad_path(kind, robot))
    line = wait_log(run, ctrl, LOGGED_AT + r"reference refused, holding still: [^\n]*", 5.0,
                    since=log_at)
    refused_ns = logged_ns(line)
    assert run.spin_until(lambda: None not in (watch.first_zero_after(sent_ns),
                                               watch.first_zero_tick_after(sent_ns)), 5.0)
    run.probe.spin_for(0.5)
    diag = watch.last_diagnostics()
    stop_s = (watch.first_zero_after(sent_ns) - sent_ns) * 1e-9
    # The controller is held to its own times: its first zero tick after it logged the
    # refusal. From the publication here, the path's transport to a node starved of CPU on a
    # busy machine comes on top (held loosely, as what a user would notice).
    tick_ns = watch.first_zero_tick_after(sent_ns)
    tick_s = (tick_ns - sent_ns) * 1e-9
    after_refusal_s = (tick_ns - refused_ns) * 1e-9
    print(f"{kind}: zero command at the tick {after_refusal_s * 1e3:.1f} ms after the refusal, "
          f"{tick_s * 1e3:.1f} ms after publication, received {stop_s * 1e3:.1f} ms after; "
          f"log: {line.group(0)}")
    assert REFUSED[kind] in line.group(0)
    assert _held_still(run, watch, tick_ns - 1)
    assert after_refusal_s <= PERIOD + TICK_SLACK_S
    assert tick_s <= END_TO_END_S
    assert diag["status"] == "NO_REFERENCE" and diag["reference_poses"] == 0


def _commands_of_ticks(watch, since_ns):
    """The controller's ticks after ``since_ns`` as it stamped them (``controller_state``):
    their instants (int64 ns: a float64 holds epoch ns only to 256 ns) and ``(v_cmd, w_cmd)``
    rows. Rates from these are the controller's, not this process's lag."""
    rows = [r for r in watch.state_rows() if r["t_ns"] > since_ns]
    return (np.array([r["t_ns"] for r in rows], dtype=np.int64),
            np.array([(r["v_cmd"], r["w_cmd"]) for r in rows], dtype=float).reshape(-1, 2))


def test_reference_that_ends_while_moving_brakes_within_the_rate_limits(rig):
    """A 0.6 s line that ends at 0.5 m/s, the robot 2 cm behind: the end is a normal one, so
    the command comes down to zero within accel_v_max, then holds still (it stepped from
    0.5 m/s to zero in one tick, 33 m/s^2)."""
    run, ctrl, watch, robot = rig
    _follow_new(run, ctrl, robot)
    _wait_tracking(run, watch)
    log_at = len(ctrl.log_text())
    robot.replace_reference("line", duration=0.6, ramp_in=False, here=True)  # lasts 0.6 s
    end_ns = robot.start_ns + int(0.6 * 1e9)
    # The fake robot stays 2 cm behind the last pose: within the goal tolerance.
    wait_log(run, ctrl, r"goal_reached: goal reached", 5.0, since=log_at)
    run.probe.spin_for(0.4)
    before_end = watch.commands(end_ns - int(0.3 * 1e9))
    before_end = before_end[before_end[:, 0] < end_ns]
    t_ns, cmd = _commands_of_ticks(watch, end_ns - int(0.1 * 1e9))
    dt = np.diff(t_ns) * 1e-9
    accel_v = np.abs(np.diff(cmd[:, 0])) / dt
    accel_w = np.abs(np.diff(cmd[:, 1])) / dt
    v_end = cmd[t_ns <= end_ns][-1, 0]
    zero_at = int(t_ns[np.all(cmd == 0.0, axis=1)][0])
    brake_s = abs(v_end) / ACCEL_V + PERIOD
    print(f"reference ended: {before_end.shape[0]} moving commands in its last 0.3 s; "
          f"{v_end:.3f} m/s at its end, zero {(zero_at - end_ns) * 1e-6:.1f} ms after it "
          f"(braking bound {brake_s * 1e3:.0f} ms); max |dv/dt| {accel_v.max():.2f} m/s^2, "
          f"|dw/dt| {accel_w.max():.2f} rad/s^2 (limits {ACCEL_V}, {ACCEL_W})")
    assert before_end.shape[0] > 5 and np.all(before_end[:, 1] != 0.0)
    assert accel_v.max() <= ACCEL_V * (1 + 1e-9) and accel_w.max() <= ACCEL_W * (1 + 1e-9)
    assert zero_at - end_ns <= (brake_s + TICK_SLACK_S) * 1e9
    assert _held_still(run, watch, zero_at - 1)
    assert watch.last_diagnostics()["status"] == "GOAL_REACHED"


def test_reference_not_started_yet_holds_still(rig):
    run, ctrl, watch, robot = rig
    sent_ns = robot.replace_reference("C1", delay=0.8, here=True)
    assert run.spin_until(lambda: "NOT_STARTED" in watch.statuses(sent_ns), 5.0), run.logs()
    assert _held_still(run, watch, sent_ns, robot.start_ns)
    _wait_tracking(run, watch)       # and it starts on time, by the controller's stamps
    started = next(r["t_ns"] for r in watch.state_rows() if r["t_ns"] > sent_ns
                   and (r["v_cmd"], r["w_cmd"]) != (0.0, 0.0))
    print(f"a reference due 0.8 s after publication: first moving tick "
          f"{(started - robot.start_ns) * 1e-6:.1f} ms after its start")
    assert 0 <= started - robot.start_ns <= (PERIOD + TICK_SLACK_S) * 1e9


def test_replaced_reference_is_taken_over_at_the_next_tick(rig):
    run, ctrl, watch, robot = rig
    _follow_new(run, ctrl, robot)
    _wait_tracking(run, watch)
    run.probe.spin_for(0.3)
    log_at = len(ctrl.log_text())
    sent_ns = robot.replace_reference("line", ramp_in=False, horizon=300.0, here=True)
    new_path = adapters.path_from_msg(robot.path)

    def on_new(msg):
        ref = new_path.sample(adapters.time_to_ns(msg.header.stamp))
        p = msg.pose.pose.position
        return math.hypot(p.x - ref.x, p.y - ref.y) < 1e-9

    # Tick times as the controller stamps them (reference_sample's header), so that the
    # figures do not depend on when this process got round to reading its messages.
    def ticks():
        return [(adapters.time_to_ns(m.header.stamp), m) for _, m in watch.refs.items]

    line = wait_log(run, ctrl, LOGGED_AT + r"reference: \d+ poses", 10.0, since=log_at)
    assert run.spin_until(lambda: any(on_new(m) for t, m in ticks() if t > sent_ns), 10.0), \
        run.logs()
    run.probe.spin_for(0.6)
    ticks = ticks()
    after = [(t, m) for t, m in ticks if t > sent_ns]
    first = next(i for i, (_, m) in enumerate(after) if on_new(m))
    # From the controller's own line saying it has the path: the 1.2 MB's transport to a
    # node on a busy machine is held loosely, as what a user would notice.
    takeover_s = (after[first][0] - logged_ns(line)) * 1e-9
    end_to_end_s = (after[first][0] - sent_ns) * 1e-9
    window = np.array([t for t, _ in ticks if sent_ns - 1e8 <= t <= sent_ns + 5e8])
    gap = float(np.diff(window).max()) * 1e-9
    statuses = watch.statuses(sent_ns)
    # The 1.2 MB path and the odometry leave this process through the same DDS participant:
    # on a loaded machine the path's fragments can hold the odometry back past
    # odom_timeout, and then stopping (ODOMETRY_STALE) is the controller's right answer.
    # What must not happen is any other state, or the loop itself being held (the gap).
    sent = np.array([t for t, kind in robot.published if sent_ns - 1e8 <= t <= sent_ns + 6e8])
    odom_gap = float(np.diff(sent).max()) * 1e-9
    print(f"new reference ({len(robot.path.poses)} poses, 300 s) taken over at the tick "
          f"{takeover_s * 1e3:.1f} ms after the controller had it, {end_to_end_s * 1e3:.1f} ms "
          f"after its publication ({first} tick(s) on the old one "
          f"in between); longest time between two ticks meanwhile {gap * 1e3:.1f} ms; "
          f"statuses {sorted(statuses)}; longest odometry gap sent {odom_gap * 1e3:.0f} ms")
    assert all(on_new(m) for _, m in after[first:])
    assert takeover_s <= PERIOD + TICK_SLACK_S and end_to_end_s <= LARGE_PATH_END_TO_END_S
    # The control loop is not held meanwhile: read in the executor, the path held the tick
    # behind it (gaps up to 36 ms); a busy machine makes a single tick up to 11 ms late
    # (25.8 ms between two ticks in a clean-clone CI).
    assert gap <= 2 * PERIOD
    assert "TRACKING" in statuses and statuses <= {"TRACKING", "ODOMETRY_STALE"}
    # and tracking resumes
    assert run.spin_until(lambda: watch.last_diagnostics()["status"] == "TRACKING", 5.0)
    assert finite_and_limited(watch.commands(sent_ns))


def test_replaced_reference_out_of_reach_stops_and_reports(rig):
    run, ctrl, watch, robot = rig
    _follow_new(run, ctrl, robot)
    _wait_tracking(run, watch)
    log_at = len(ctrl.log_text())
    sent_ns = robot.replace_reference("line", ramp_in=False, follow=False, here=True,
                                      shift=3.0)    # 3 m away, dist_stop is 1 m
    line = wait_log(run, ctrl, LOGGED_AT + r"too_far: robot farther than dist_stop", 5.0,
                    since=log_at)
    latched_ns = logged_ns(line)
    held = _held_still(run, watch, latched_ns)
    # The latch holds whatever the odometry does: the last report is TOO_FAR (waited for,
    # since reports reach this process late on a busy machine).
    assert run.spin_until(lambda: watch.last_diagnostics()["status"] == "TOO_FAR", 5.0)
    diag = watch.last_diagnostics()
    after = [((r["t_ns"] - latched_ns) * 1e-6, r["v_cmd"], r["w_cmd"])
             for r in watch.state_rows() if r["t_ns"] > sent_ns]
    print(f"reference 3 m away: latched {(latched_ns - sent_ns) * 1e-6:.1f} ms after "
          f"publication; ticks since (ms after the latch, v, w): {after[:4]}; status "
          f"{diag['status']} (level {diag['_level']}): {diag['_message']}")
    assert held, after[:20]
    assert diag["_level"] == 2


def test_robot_drifting_away_is_stopped_at_dist_stop(ros_run):
    ctrl = ros_run.start("controller", params={"dist_stop": 0.5})
    watch = Watch(ros_run.probe)
    # Drift only once this process hears the controller (discovery is slow under load):
    # the whole approach to dist_stop is then recorded, and its last moving tick with it.
    assert ros_run.spin_until(lambda: len(watch.cmds) and len(watch.states), 20.0), \
        ros_run.logs()
    FakeRobot(ros_run.probe, lateral_speed=0.5)   # 0.5 m/s to the reference's left
    wait_log(ros_run, ctrl, r"too_far: robot farther than dist_stop", 10.0)
    ros_run.probe.spin_for(0.3)
    rows = watch.state_rows()
    moving = [r for r in rows if r["v_cmd"] != 0.0 or r["w_cmd"] != 0.0]
    far = [r for r in rows if r["e"] > 0.5]
    diag = watch.last_diagnostics()
    print(f"drifting at 0.5 m/s: last moving tick at e = {moving[-1]['e']:.3f} m, stopped at "
          f"e = {far[0]['e']:.3f} m (dist_stop 0.5 m); {len(far)} ticks beyond, all zero; "
          f"status {diag['status']}: {diag['_message']}")
    assert moving and far
    assert all(r["v_cmd"] == 0.0 and r["w_cmd"] == 0.0 for r in far)
    assert max(r["e"] for r in moving) <= 0.5
    assert diag["status"] == "TOO_FAR" and diag["_level"] == 2


def test_a_trajectory_cut_while_moving_comes_to_rest_within_its_acceleration_limit(ros_run):
    """The reference node's duration cuts C1 at 3 s, at 0.5 m/s: by default the published
    reference then comes to rest within accel_limit (it ended at 0.5 m/s: a step the
    controller could only follow by a stop)."""
    from dwmr_stsmc.core.run_config import TRAJECTORY_PARAMETERS
    from dwmr_stsmc.ros.wire.qos import REFERENCE as LATCHED

    limit = TRAJECTORY_PARAMETERS["accel_limit"].default
    ros_run.start("reference", params={"trajectory": "C1", "duration": 3.0})
    inbox = ros_run.probe.subscribe("reference", Path, LATCHED)
    assert ros_run.spin_until(lambda: len(inbox) >= 1, 20.0), "no reference path arrived"
    path = adapters.path_from_msg(inbox.messages[0])
    ticks = np.arange(path.start_ns, path.end_ns + 20 * int(PERIOD * 1e9), int(PERIOD * 1e9))
    samples = [path.sample(int(t)) for t in ticks]
    v = np.array([s.v for s in samples])
    rate = np.abs(np.diff(v)) / PERIOD                  # what the controller's ticks read
    read_back = max(abs(s.dv) for s in samples)          # the path's own dv_r
    cut = v[ticks <= path.start_ns + 3_000_000_000][-1]
    print(f"C1 cut at 3 s: {cut:.3f} m/s at the cut, at rest {(path.end_ns - 3e9) * 1e-9:.3f} s "
          f"later ({path.size} poses); largest dv_r read back {read_back:.4f} m/s^2, tick to "
          f"tick {rate.max():.4f} m/s^2 (accel_limit {limit})")
    assert cut > 0.49 and v[-1] == 0.0
    assert read_back <= limit * (1 + 1e-3) and rate.max() <= limit * (1 + 1e-3)
