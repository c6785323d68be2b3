"""Safety in the situations a deployment meets (issue 12, items 1-5), over DDS.

A real controller process; the test process plays the robot (odometry), the reference's
publisher and, for sim time, the clock. Each case injects what a deployment meets --
a robot far from its reference, a restart, a clock that jumps back or stops, a second
odometry source -- and measures what the controller publishes. Figures are printed
(``pytest -s``) and go to ``docs/reliability.md``.
"""

import math
import time

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import Trigger

from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.nodes.controller import CLOCK_CHECK_S
from dwmr_stsmc.ros.wire import adapters
from support.defaults import ACCEL_V, ACCEL_W, CLOCK_TIMEOUT, DIST_STOP, ODOM_TIMEOUT, PERIOD
from support.nodes import LOGGED_AT, logged_ns, ros_runs, start_pose, wait_log
from support.robots import FakeRobot, publish_reference, start_tracking, yaw_of
from support.watch import Watch

TRANSPORT_SLACK_S = 0.03    # DDS, a tick and the probe's own wake-up on a loaded 2-core machine


def _reset(run):
    return run.probe.call("/controller/reset", Trigger, timeout=10.0)


def _zero_since(watch, t_ns):
    cmds = watch.commands(t_ns)
    return cmds.shape[0] > 0 and not np.any(cmds[:, 1:])


def _pose_at(trajectory: str, t: float):
    s = make_trajectory(trajectory).sample(t)
    return s.x, s.y, s.theta


# --- 1. a stop for being far away is latched ---------------------------------------------

def test_relative_reference_starts_with_the_odometry_not_on_reception(ros_run):
    """The start-up race: controller and reference first, the robot (simulator) 5 s later.
    The relative reference starts when the controller first has odometry, so it does not
    run ahead: tracking from the start pose, no far-away stop."""
    ctrl = ros_run.start("controller")
    ros_run.start("reference", params={"trajectory": "C1"})
    watch = Watch(ros_run.probe)
    wait_log(ros_run, ctrl, r"reference: \d+ poses .* relative", 10.0)
    ros_run.probe.spin_for(5.0)
    sim_started = time.time_ns()
    ros_run.start("simulator", params=start_pose("C1"))
    assert ros_run.spin_until(watch.moving, 30.0), ros_run.logs()
    ros_run.probe.spin_for(3.0)
    rows = [r for r in watch.state_rows(sim_started) if math.isfinite(r["e"])]
    e_max = max(r["e"] for r in rows)
    statuses = watch.statuses(sim_started)
    started = watch.last_diagnostics()["reference_start"]
    print(f"reference published 5 s before the robot: started at {started} s; e max over the "
          f"first 3 s of tracking {e_max * 1e3:.2f} mm; statuses {sorted(statuses)}")
    assert "TOO_FAR" not in statuses
    assert e_max < 0.02


def test_far_away_stop_stays_latched_as_the_reference_comes_back(ros_run):
    """The robot stands where the reference will be 5 s after its start (2 m away at the
    start): it comes within dist_stop and passes; the controller must not move."""
    ctrl = ros_run.start("controller")
    watch = Watch(ros_run.probe)
    robot = FakeRobot(ros_run.probe, pose=_pose_at("C1", 5.0))
    publish_reference(ros_run.probe)                          # relative stamps
    line = wait_log(ros_run, ctrl, r"too_far: robot [\d.]+ m from the reference", 10.0)
    t_latch = time.time_ns()

    def distance():
        """The reference robot's distance from the robot, from ``reference_sample``."""
        out = []
        for t, m in watch.refs.items:
            if t >= t_latch:
                p = m.pose.pose.position
                out.append((t, math.hypot(p.x - robot.pose[0], p.y - robot.pose[1])))
        return out

    assert ros_run.spin_until(lambda: any(d < 0.1 for _, d in distance()), 15.0)
    ros_run.probe.spin_for(1.0)
    dist = distance()
    inside = [t for t, d in dist if d < DIST_STOP]
    cmds = watch.commands(t_latch)
    diag = watch.last_diagnostics()
    print(f"latched: {line.group(0)}; the reference came within {min(d for _, d in dist):.3f} m "
          f"and stayed within dist_stop for {(inside[-1] - inside[0]) * 1e-9:.2f} s; "
          f"{cmds.shape[0]} commands since, max |v| {np.abs(cmds[:, 1]).max():.3g}; "
          f"diagnostics {diag['status']} latched={diag['latched']}")
    assert cmds.shape[0] > 0.5 * 1.0 / PERIOD      # it kept ticking: zeros, not silence
    assert not np.any(cmds[:, 1:]), "drove off by itself"
    assert diag["status"] == "TOO_FAR" and diag["latched"] == "True"
    assert diag["_level"] == 2


def test_reset_service_releases_the_latch_and_it_latches_again_when_still_far(ros_run):
    # The robot stands still whatever the commands: with the hold on, the reference would
    # wait for it after the release instead of driving off (not what is tested here).
    ctrl = ros_run.start("controller", params={"hold_detect_time": 0.0})
    watch = Watch(ros_run.probe)
    robot = FakeRobot(ros_run.probe, pose=_pose_at("C1", 5.0))
    publish_reference(ros_run.probe)
    wait_log(ros_run, ctrl, r"too_far: robot", 10.0)
    # Wait until the reference is close to the robot, then release.
    def close():
        m = watch.refs.last
        return m is not None and math.hypot(m.pose.pose.position.x - robot.pose[0],
                                            m.pose.pose.position.y - robot.pose[1]) < 0.3
    assert ros_run.spin_until(close, 15.0)
    released_at = time.time_ns()
    response = _reset(ros_run)
    assert ros_run.spin_until(lambda: watch.first_moving_after(released_at) is not None, 2.0)
    moving_s = (watch.first_moving_after(released_at) - released_at) * 1e-9
    # The robot does not move (standing still): the reference drives off and the stop latches
    # again.
    line = wait_log(ros_run, ctrl, r"too_far: robot [\d.]+ m", 10.0,
                    since=ctrl.log_text().index(response.message.split(":")[0]))
    again = time.time_ns()
    ros_run.probe.spin_for(0.5)
    print(f"~/reset: '{response.message}'; driving {moving_s * 1e3:.0f} ms after the call; "
          f"latched again: {line.group(0)}")
    assert response.success and "released the latched stop TOO_FAR" in response.message
    assert moving_s <= 0.5
    assert _zero_since(watch, again + int(0.1 * 1e9))


def test_restarted_controller_does_not_restart_the_trajectory_under_a_robot_far_along_it(
        tmp_path):
    """Controller killed mid-run and restarted: it re-reads the latched relative Path; the
    robot stands 5 s along it. The restarted controller latches the far-away stop and holds
    still while the reference passes by (before: it drove when the circle came back)."""
    with ros_runs(tmp_path) as run:
        ctrl = run.start("controller", name="controller")
        watch = Watch(run.probe)
        robot = FakeRobot(run.probe, delay=0.0, publish_path=False)
        publish_reference(run.probe)
        assert run.spin_until(watch.moving, 20.0), run.logs()
        run.probe.spin_for(5.0)
        ctrl.kill()
        ctrl.wait(5.0)
        last = robot.last_good.pose.pose
        frozen = (last.position.x, last.position.y, yaw_of(last.orientation))

        def stand_still(now_ns, good):
            return adapters.odometry_msg(now_ns, *frozen, 0.0, 0.0)

        robot.fault = stand_still
        restarted = time.time_ns()
        ctrl2 = run.start("controller", name="controller")
        line = wait_log(run, ctrl2, r"too_far: robot [\d.]+ m", 15.0)
        run.probe.spin_for(7.0)            # the reference passes the robot ~5 s after it starts
        refs = [(t, m.pose.pose.position) for t, m in watch.refs.items if t > restarted]
        closest = min(math.hypot(p.x - frozen[0], p.y - frozen[1]) for _, p in refs)
        # The new controller's ticks by their own stamps: a command of the killed one can
        # still reach this process after the restart on a busy machine.
        cmds = np.array([(r["v_cmd"], r["w_cmd"]) for r in watch.state_rows(restarted)])
        print(f"restart: {line.group(0)}; reference came within {closest:.3f} m of the robot; "
              f"{cmds.shape[0]} ticks, all zero: {not np.any(cmds)}")
        assert closest < DIST_STOP
        assert cmds.shape[0] > 0.5 * 7.0 / PERIOD  # it kept ticking: zeros, not silence
        assert not np.any(cmds)


# --- 2. a restarted controller ramps from the robot's state ---------------------------------

def test_restarted_controller_ramps_instead_of_lurching(tmp_path):
    """Absolute stamps; the robot at rest 0.6 m behind the reference when a new controller
    starts: the first command is within accel_v_max * period of rest, every step within the
    rate limits."""
    with ros_runs(tmp_path) as run:
        robot = FakeRobot(run.probe, delay=1.0)

        def behind_at_rest(now_ns, good):
            p = good.pose.pose
            th = yaw_of(p.orientation)
            return adapters.odometry_msg(now_ns, p.position.x - 0.58 * math.cos(th),
                                         p.position.y - 0.58 * math.sin(th), th, 0.0, 0.0)

        robot.fault = behind_at_rest
        watch = Watch(run.probe)
        run.probe.spin_for(3.0)              # the reference is well under way, 0.6 m ahead
        started = time.time_ns()
        run.start("controller")
        assert run.spin_until(lambda: watch.first_moving_after(started) is not None, 20.0)
        run.probe.spin_for(0.5)
        rows = [r for r in watch.state_rows(started) if math.isfinite(r["e"])]
        v = np.array([r["v_cmd"] for r in rows])
        w = np.array([r["w_cmd"] for r in rows])
        t = np.array([r["t_ns"] * 1e-9 for r in rows])
        dv = np.abs(np.diff(v)) / np.diff(t)
        dw = np.abs(np.diff(w)) / np.diff(t)
        raw = rows[0]["v_raw"]
        print(f"restart 0.6 m behind (e {rows[0]['e']:.3f} m): first command {v[0]:.3f} m/s "
              f"(raw {raw:.3f} m/s); max dv/dt {dv.max():.2f} m/s^2, dw/dt {dw.max():.2f} "
              f"rad/s^2; {np.argmax(v >= 0.95 * v.max())} ticks to 95 % of the peak {v.max():.3f}")
        assert raw > 0.8                                   # what it would have commanded
        assert abs(v[0]) <= ACCEL_V * PERIOD + 1e-9
        assert dv.max() <= ACCEL_V * 1.001 and dw.max() <= ACCEL_W * 1.001


# --- 3, 4. the clock ------------------------------------------------------------------------

class SimClock:
    """The test's own /clock (5 ms steps at real time) and a fake robot on the C1 reference
    in that time (2 cm behind, every fourth step), like a bag played with --clock."""

    def __init__(self, probe, *, start_s: float = 100.0) -> None:
        self.probe = probe
        self.t_ns = int(start_s * 1e9)
        self.clock_pub = probe.publisher("/clock", ClockMsg, 10)
        self.robot = FakeRobot(probe, start_ns=self.t_ns + 500_000_000, rate=None)
        self.running = True
        self.steps = 0
        self.sent_ns = None      # wall time of the last /clock published
        self.timer = probe.node.create_timer(0.005, self._step)

    def jump(self, seconds: float) -> None:
        self.t_ns += int(seconds * 1e9)

    def _step(self) -> None:
        if not self.running:
            return
        self.t_ns += 5_000_000
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(self.t_ns, 1_000_000_000)
        self.clock_pub.publish(msg)
        self.sent_ns = time.time_ns()
        self.steps += 1
        if self.steps % 4 == 0:
            self.robot.publish(self.t_ns)


@pytest.fixture
def sim_rig(tmp_path):
    with ros_runs(tmp_path) as run:
        ctrl, watch, clock = start_tracking(run, {"use_sim_time": True}, robot=SimClock)
        yield run, ctrl, watch, clock


def test_backward_clock_jump_tracks_again_within_two_ticks(sim_rig):
    run, ctrl, watch, clock = sim_rig
    # 4 s on, a jump of 3 s back lands about a second into the reference: a jump to before
    # its first stamp holds still until then ("not started"), which is not what is measured.
    # In the test's own sim time: on a busy machine its 5 ms steps come late, and 4 s of wall
    # time can be less than 3.5 s of it.
    start_ns = clock.t_ns
    assert run.spin_until(lambda: clock.t_ns >= start_ns + 4_000_000_000, 30.0)
    log_at = len(ctrl.log_text())
    clock.jump(-3.0)
    line = wait_log(run, ctrl, r"clock jumped back from [\d.]+ s to [\d.]+ s", 5.0, since=log_at)
    run.probe.spin_for(1.0)
    rows = watch.state_rows()
    k = next(i for i in range(1, len(rows)) if rows[i]["t_ns"] < rows[i - 1]["t_ns"])
    first_tracking = next(i for i, r in enumerate(rows[k:]) if r["v_cmd"] != 0.0) + 1
    diag = watch.last_diagnostics()
    jumps_logged = ctrl.log_text().count("clock jumped back")
    print(f"/clock jumped back 3 s: {line.group(0)}; tracking again at tick {first_tracking} "
          f"after it; clock_jumps {diag['clock_jumps']:.0f}, odometry refused as not newer "
          f"{diag['odom_rejected_not_newer']:.0f}; log lines naming the jump {jumps_logged}")
    assert first_tracking <= 2
    assert diag["clock_jumps"] == 1 and jumps_logged == 1
    assert diag["odom_rejected_not_newer"] <= 1


def test_stopped_clock_publishes_a_zero_and_says_so(sim_rig):
    run, ctrl, watch, clock = sim_rig
    run.probe.spin_for(1.0)
    clock.running = False
    stopped = time.time_ns()
    assert run.spin_until(lambda: watch.first_zero_after(stopped) is not None,
                          CLOCK_TIMEOUT + 2.0)
    run.probe.spin_for(1.2)
    diag = watch.last_diagnostics()
    line = wait_log(run, ctrl, LOGGED_AT + r"clock_lost: /clock stopped[^\n]*", 2.0)
    # From the last /clock sent to the node's own time of the stop (its log line, with the
    # zero command), not to when this process received the zero.
    delay = (logged_ns(line) - clock.sent_ns) * 1e-9
    clock.running = True
    resumed = time.time_ns()
    assert run.spin_until(lambda: watch.first_moving_after(resumed) is not None, 5.0)
    print(f"/clock stopped: zero command (logged) {delay * 1e3:.0f} ms after the last /clock "
          f"(clock_timeout {CLOCK_TIMEOUT} s); diagnostics {diag['status']}: "
          f"'{diag['_message']}'; log: {line.group(0)}; driving again "
          f"{(watch.first_moving_after(resumed) - resumed) * 1e-9 * 1e3:.0f} ms after it resumed")
    assert CLOCK_TIMEOUT <= delay <= CLOCK_TIMEOUT + 2 * CLOCK_CHECK_S + TRANSPORT_SLACK_S
    assert diag["status"] == "CLOCK_LOST" and "/clock" in diag["_message"]
    assert diag["_level"] == 2 and diag["clock"] == "lost"


def test_clock_is_back_at_the_first_tick_with_no_zero_command_between_ticks(sim_rig):
    """After a stopped clock, the first tick says the clock is back (not the next check,
    CLOCK_CHECK_S later): in lockstep, a zero of the watchdog between two ticks would release
    the simulator without the tick's command. Every command after it is a tick's own."""
    run, ctrl, watch, clock = sim_rig
    clock.running = False
    wait_log(run, ctrl, r"clock_lost: /clock stopped", CLOCK_TIMEOUT + 2.0)
    run.probe.spin_for(1.5)          # a heartbeat while lost (1 s): its zero command
    log_at = len(ctrl.log_text())
    resumed = time.time_ns()
    clock.running = True
    back = wait_log(run, ctrl, r"/clock is back \(([\d.]+) s\)", 5.0, since=log_at)
    run.probe.spin_for(1.5)
    rows = watch.state_rows(resumed)
    first_tick_s = rows[0]["t_ns"] * 1e-9
    ticks = len(rows)
    cmds = len(watch.commands(resumed))
    print(f"/clock resumed: '{back.group(0)}', first tick at {first_tick_s:.3f} s; "
          f"{cmds} commands and {ticks} ticks received after it")
    assert abs(float(back.group(1)) - first_tick_s) < 1e-3
    assert abs(cmds - ticks) <= 1    # a message of either kind may be in flight at the end


def test_no_clock_at_all_is_reported_by_name_not_as_no_reference(ros_run):
    ctrl = ros_run.start("controller", params={"use_sim_time": True})
    watch = Watch(ros_run.probe)
    publish_reference(ros_run.probe)
    FakeRobot(ros_run.probe, pose=_pose_at("C1", 0.0))
    assert ros_run.spin_until(lambda: watch.cmds.items, CLOCK_TIMEOUT + 5.0), ros_run.logs()
    ros_run.probe.spin_for(1.5)
    diag = watch.last_diagnostics()
    line = wait_log(ros_run, ctrl, r"no_clock: no /clock[^\n]*", 2.0)
    cmds = watch.commands()
    print(f"use_sim_time without /clock: {cmds.shape[0]} zero command(s); diagnostics "
          f"{diag['status']}: '{diag['_message']}', reference_poses "
          f"{diag['reference_poses']:.0f}; log: {line.group(0)}")
    assert not np.any(cmds[:, 1:])
    assert diag["status"] == "NO_CLOCK" and "/clock" in diag["_message"]
    assert diag["reference_poses"] > 0
    # Odometry came (stamped ahead of a clock still at zero) and none is held: the line a
    # tool waits for before it lets sim time run is not said (dwmr experiment had started
    # runs on a refused first sample, their first tick without odometry).
    assert diag["odom_received"] > 0 and diag["odom_rejected_future"] == diag["odom_received"]
    assert "first odometry received" not in ctrl.log_text()


# --- 5. a second odometry source ------------------------------------------------------------

@pytest.fixture
def tracking(tmp_path):
    with ros_runs(tmp_path) as run:
        yield run, *start_tracking(run)


def second_source(probe, robot, *, frame_id: str) -> FakeRobot:
    """Another publisher on odom, in ``frame_id``: the robot's pose moved 0.3 m / 0.3 rad."""
    def moved(now_ns, good):
        p = good.pose.pose
        return adapters.odometry_msg(now_ns, p.position.x + 0.3, p.position.y,
                                     yaw_of(p.orientation) + 0.3, good.twist.twist.linear.x,
                                     good.twist.twist.angular.z, frame_id=frame_id)

    return FakeRobot(probe, start_ns=robot.start_ns, behind=robot.behind, publish_path=False,
                     fault=moved)


def test_second_source_in_another_frame_is_refused_and_counted(tracking):
    run, ctrl, watch, robot = tracking
    before = watch.last_diagnostics()["odom_rejected_frame"]
    t0 = time.time_ns()
    second = second_source(run.probe, robot, frame_id="map")
    run.probe.spin_for(3.0)
    second.stop()
    run.probe.spin_for(0.3)
    diag = watch.last_diagnostics()
    refused = diag["odom_rejected_frame"] - before
    rows = watch.state_rows(t0)
    e = np.array([r["e"] for r in rows])
    print(f"second source in frame 'map', 0.3 m / 0.3 rad away: {second.sent} sent, "
          f"{refused:.0f} refused as another frame; e max {np.nanmax(e) * 1e3:.1f} mm while it "
          f"published; statuses {sorted(watch.statuses(t0))}; odom_publishers seen "
          f"{max(d['odom_publishers'] for d in watch.diagnostics(t0)):.0f}")
    assert refused == second.sent
    # The good source is this process's fake robot: when this process, now running two
    # of them, falls behind by more than odom_timeout, stopping (ODOMETRY_STALE) is the
    # controller's right answer (seen in a fresh-clone suite). Any other state is not, nor
    # a stale stop while the good source kept its rate.
    good = np.array([t for t, kind in robot.published if t >= t0 and kind == "good"])
    gap = float(np.diff(good).max()) * 1e-9
    print(f"longest gap of the good source meanwhile {gap * 1e3:.0f} ms")
    statuses = watch.statuses(t0)
    assert statuses == {"TRACKING"} or (statuses == {"TRACKING", "ODOMETRY_STALE"}
                                        and gap > ODOM_TIMEOUT - PERIOD)
    assert np.nanmax(e) < 0.05


def test_second_source_in_the_same_frame_latches_a_stop(tracking):
    run, ctrl, watch, robot = tracking
    t0 = time.time_ns()
    second = second_source(run.probe, robot, frame_id="odom")
    line = wait_log(run, ctrl, LOGGED_AT + r"odometry_jump: odometry jumped [^\n]*", 5.0)
    # Judged on the controller's own times: when it logged the jump (on the jumped sample's
    # arrival) and its ticks' stamps, not this process's view of them, and not from before
    # the second publisher was discovered.
    jumped_ns = logged_ns(line)
    assert run.spin_until(lambda: watch.first_zero_tick_after(jumped_ns) is not None, 2.0)
    run.probe.spin_for(1.5)                          # the heartbeat counts the publishers
    next_tick = min(r["t_ns"] for r in watch.state_rows() if r["t_ns"] > jumped_ns)
    stop_at = watch.first_zero_tick_after(jumped_ns)
    first_sent = second.published[0][0]
    second.stop()
    gone = time.time_ns()
    run.probe.spin_for(1.0)
    diag = watch.last_diagnostics()
    publishers = max(d["odom_publishers"] for d in watch.diagnostics(t0))
    still = _zero_since(watch, gone)
    response = _reset(run)
    released = time.time_ns()
    assert run.spin_until(lambda: watch.first_moving_after(released) is not None, 3.0)
    print(f"second source in the same frame: {line.group(0)}; logged "
          f"{(jumped_ns - first_sent) * 1e-6:.0f} ms after its first message was sent; zero "
          f"command at the controller's next tick: {stop_at == next_tick}, "
          f"{(stop_at - jumped_ns) * 1e-6:.1f} ms after the jump was logged; publishers on odom "
          f"{publishers:.0f}; still stopped after it left: {still}; status {diag['status']}; "
          f"~/reset: '{response.message}'")
    assert stop_at == next_tick                   # latched at the first tick after the jump
    assert publishers == 2 and still and diag["status"] == "ODOMETRY_JUMP"


def test_odometry_in_the_map_frame_alone_is_refused(ros_run):
    ros_run.start("controller")
    watch = Watch(ros_run.probe)
    robot = FakeRobot(ros_run.probe, pose=_pose_at("C1", 0.0), frame_id="map")
    publish_reference(ros_run.probe)
    # Until the controller reports 50 received (discovery takes seconds on a busy machine).
    assert ros_run.spin_until(lambda: watch.last_diagnostics().get("odom_received", 0) > 50,
                              20.0), ros_run.logs()
    diag = watch.last_diagnostics()
    cmds = watch.commands()
    print(f"odometry in 'map' only: {robot.sent} sent, {diag['odom_received']:.0f} received "
          f"(after discovery), {diag['odom_rejected_frame']:.0f} refused; status "
          f"{diag['status']}; {cmds.shape[0]} commands, all zero: {not np.any(cmds[:, 1:])}")
    assert diag["status"] == "NO_ODOMETRY"
    assert diag["odom_rejected_frame"] == diag["odom_received"] > 50
    assert cmds.shape[0] > 0 and not np.any(cmds[:, 1:])
