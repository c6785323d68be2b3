"""The controller node's decisions, tick by tick, without ROS
(dwmr_stsmc.ros.nodes.control_loop)."""

import math

import numpy as np
import pytest

from dwmr_stsmc.bag.state import STATE_FIELDS, state_delay_ns, state_time_ns
from dwmr_stsmc.core.closed_loop import CONTROL_PERIOD
from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.run_config import RunConfig
from dwmr_stsmc.core.timed_path import TimedPath, sample_times, sample_trajectory
from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.nodes.control_loop import (
    SLOW_FRACTION,
    SPEED_LIMIT_HEADROOM,
    ControlLoop,
)
from dwmr_stsmc.ros.nodes.control_status import ClockWatch, Status
from dwmr_stsmc.ros.params import controller_config
from dwmr_stsmc.ros.wire.adapters import OdomSample

T_NS = round(CONTROL_PERIOD * 1e9)
FRAMES = ("odom", "base_link")   # the controller's default frame_id, base_frame_id
START = 10_000_000_000


def _path(name="C1", start=START, horizon=30.0, **kw):
    traj = make_trajectory(name, **kw)
    times = sample_times(traj, horizon=horizon)
    x, y, yaw = sample_trajectory(traj, times)
    return traj, TimedPath(times + start, x, y, yaw)


def _loop(**params):
    loop = ControlLoop(controller_config(params))
    traj, path = _path()
    loop.set_reference(path)
    return loop, traj


def _odom_on(traj, t_ns, behind=0.0):
    """Odometry on the reference robot at ``t_ns``, ``behind`` metres back along its heading."""
    ref = traj.sample((t_ns - START) * 1e-9)
    return OdomSample(t_ns, ref.x - behind * math.cos(ref.theta),
                      ref.y - behind * math.sin(ref.theta), ref.theta, ref.v, ref.w, *FRAMES)


def test_tracks_with_fresh_odometry_on_the_reference():
    loop, traj = _loop()
    t = START + 200 * T_NS
    loop.on_odometry(_odom_on(traj, t, behind=0.01))
    tick = loop.tick(t)
    assert tick.status is Status.TRACKING
    assert tick.v > 0.0  # behind the reference: drive on
    assert tick.err.x_e == pytest.approx(0.01, rel=1e-3)


@pytest.mark.parametrize("case, status", [
    ("no-reference", Status.NO_REFERENCE),
    ("before-start", Status.NOT_STARTED),
    ("after-end", Status.GOAL_REACHED),
    ("no-odometry", Status.NO_ODOMETRY),
    ("stale-odometry", Status.ODOMETRY_STALE),
    ("far-away", Status.TOO_FAR),
], ids=["no-reference", "before-start", "after-end", "no-odometry", "stale-odometry",
        "far-away"])
def test_zero_command_when_tracking_is_impossible(case, status):
    loop, traj = _loop()
    t = START + 100 * T_NS
    end = loop.path.end_ns
    if case == "no-reference":
        loop.set_reference(None)
    if case == "before-start":
        t = START - T_NS
    if case == "after-end":
        t = end + T_NS
    if case != "no-odometry":
        age = 300_000_000 if case == "stale-odometry" else 0
        behind = 2.0 if case == "far-away" else 0.0
        loop.on_odometry(_odom_on(traj, min(t, end) - age, behind=behind))
    tick = loop.tick(t)
    assert tick.status is status
    assert (tick.v, tick.w) == (0.0, 0.0)


def _ended_loop(**params):
    """A loop on a 2 s line, past its end; odometry given by the caller."""
    loop = ControlLoop(controller_config({"dist_stop": 0.0, **params}))
    traj = make_trajectory("line", ramp_in=False, duration=2.0)
    times = sample_times(traj, horizon=2.0)
    x, y, yaw = sample_trajectory(traj, times)
    loop.set_reference(TimedPath(times + START, x, y, yaw))
    return loop, traj, loop.path.end_ns


def test_the_goal_is_reached_within_the_tolerance_and_held():
    loop, traj, end = _ended_loop()
    t = end + T_NS
    loop.on_odometry(OdomSample(t, 1.0 - 0.03, 0.01, 0.05, 0.0, 0.0, *FRAMES))
    tick = loop.tick(t)
    assert tick.status is Status.GOAL_REACHED and (tick.v, tick.w) == (0.0, 0.0)
    assert loop.goal_error == pytest.approx((math.hypot(0.03, 0.01), 0.05))
    # Held: pushed 10 cm away afterwards (outside the tolerance), it still holds still.
    loop.on_odometry(OdomSample(t + 5 * T_NS, 0.87, 0.0, 0.0, 0.0, 0.0, *FRAMES))
    tick = loop.tick(t + 6 * T_NS)
    assert tick.status is Status.GOAL_REACHED and (tick.v, tick.w) == (0.0, 0.0)


def test_outside_the_tolerance_it_closes_on_the_goal_then_holds_still():
    loop, traj, end = _ended_loop(goal_settle_time=0.5, goal_xy_tolerance=0.02)
    t = end + T_NS
    loop.on_odometry(OdomSample(t, 0.9, 0.0, 0.0, 0.0, 0.0, *FRAMES))   # 10 cm short
    tick = loop.tick(t)
    assert tick.status is Status.SETTLING and tick.v > 0.0        # drives on to the goal
    t = end + int(0.6e9)
    loop.on_odometry(OdomSample(t, 0.9, 0.0, 0.0, 0.0, 0.0, *FRAMES))
    tick = loop.tick(t)
    assert tick.status is Status.ENDED and (tick.v, tick.w) == (0.0, 0.0)


def test_no_goal_check_ends_at_the_end():
    loop, traj, end = _ended_loop(goal_xy_tolerance=0.0)
    t = end + T_NS
    loop.on_odometry(OdomSample(t, 0.9, 0.0, 0.0, 0.0, 0.0, *FRAMES))
    assert loop.tick(t).status is Status.ENDED


def test_a_path_with_a_cusp_needs_the_k2_sign_rule():
    """Theorem 2: k2 must follow the sign of v_r, so a path driven both ways is refused with
    the sign rule off (either sign of k2 is wrong on one of its legs)."""
    from dwmr_stsmc.core.timeparam import time_parameterise

    traj = time_parameterise([[0, 0], [2, 0], [1, 0]])
    times = sample_times(traj, horizon=traj.duration)
    x, y, yaw = sample_trajectory(traj, times)
    path = TimedPath(times + START, x, y, yaw)
    assert path.directions == {1, -1}
    for rule, status in ((False, Status.K2_SIGN), (True, Status.TRACKING)):
        loop = ControlLoop(controller_config({"k2_sign_rule": rule, "k2": 5.0}))
        loop.set_reference(path)
        t = START + 100 * T_NS
        loop.on_odometry(_odom_on(traj, t))
        assert loop.tick(t).status is status


def test_odometry_just_within_the_timeout_is_used():
    loop, traj = _loop(odom_timeout=0.2)
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t - 199_000_000))
    assert loop.tick(t).status is Status.TRACKING


def test_non_finite_odometry_stops_instead_of_commanding():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(OdomSample(t, math.nan, 0.0, 0.0, 0.0, 0.0, *FRAMES))
    tick = loop.tick(t)
    assert tick.status is Status.NON_FINITE
    assert (tick.v, tick.w) == (0.0, 0.0)


def test_k2_against_the_direction_stops_when_the_sign_rule_is_off():
    loop = ControlLoop(controller_config({"k2_sign_rule": False, "k2": 5.0}))
    traj, path = _path("backward_circle")
    loop.set_reference(path)
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t))
    assert loop.tick(t).status is Status.K2_SIGN


def test_older_or_repeated_odometry_is_dropped_and_counted():
    loop, traj = _loop()
    t = START + 100 * T_NS
    assert loop.on_odometry(_odom_on(traj, t))
    assert not loop.on_odometry(_odom_on(traj, t))
    assert not loop.on_odometry(_odom_on(traj, t - T_NS))
    assert loop.rejected_odometry == 2
    assert loop.odom.t_ns == t


@pytest.mark.parametrize("kind", ["stsmc", "fosmc_bl", "kanayama"])
def test_commands_stay_within_the_limits(kind):
    loop, traj = _loop(controller=kind, v_max=0.3, w_max=0.2, dist_stop=0.0)
    rng = np.random.default_rng(3)
    for k in range(300):
        t = START + (50 + k) * T_NS
        odom = _odom_on(traj, t)
        loop.on_odometry(odom._replace(x=odom.x + rng.normal(0, 0.5), y=odom.y + rng.normal(0, 0.5),
                                       theta=odom.theta + rng.normal(0, 1.0)))
        tick = loop.tick(t)
        assert abs(tick.v) <= 0.3 and abs(tick.w) <= 0.2, (k, tick)
        assert math.isfinite(tick.v) and math.isfinite(tick.w)


def test_changing_the_kind_resets_the_controller_state():
    loop, traj = _loop()
    for k in range(100):
        t = START + (100 + k) * T_NS
        loop.on_odometry(_odom_on(traj, t, behind=0.05))
        loop.tick(t)
    assert loop.controller.int_v != 0.0
    rebuilt = loop.configure(loop.config.with_values({"controller": "fosmc_bl"}))
    assert rebuilt and loop.controller.kind == "fosmc_bl"
    assert (loop.controller.int_v, loop.controller.int_w) == (0.0, 0.0)


def test_a_gain_change_keeps_the_integral_state():
    loop, traj = _loop()
    for k in range(50):
        t = START + (100 + k) * T_NS
        loop.on_odometry(_odom_on(traj, t, behind=0.05))
        loop.tick(t)
    before = loop.controller.int_v
    assert not loop.configure(loop.config.with_values({"a_v": 0.9}))
    assert loop.controller.int_v == before
    assert loop.controller.gains.a_v == 0.9


def test_a_stop_resets_and_the_restart_steps_from_zero():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t, behind=0.05))
    loop.tick(t)
    loop.tick(t + 20 * T_NS)  # odometry now 0.3 s old
    assert loop.controller.int_v == 0.0
    t2 = t + 21 * T_NS
    loop.on_odometry(_odom_on(traj, t2, behind=0.05))
    tick = loop.tick(t2)
    assert tick.status is Status.TRACKING
    assert tick.out.int_v == 0.0  # dt = 0 on the first step after a stop


def test_loop_fed_like_the_offline_closed_loop_gives_its_commands():
    """The node-side sequence (plant odometry -> ControlLoop) is run_closed_loop's."""
    exp = RunConfig.of("C2", "stsmc", "sip100", duration=5.0)
    traj, ctrl, plant = exp.build()
    offline = exp.run()
    loop = ControlLoop(controller_config({}))
    times = sample_times(traj, horizon=6.0)
    x, y, yaw = sample_trajectory(traj, times)
    loop.set_reference(TimedPath(times + START, x, y, yaw))
    v_cmd = []
    for k in range(offline.data.shape[0]):
        t_ns = START + k * T_NS
        for o in plant.take_odometry():
            loop.on_odometry(OdomSample(START + round(o.t * 1e9), o.x, o.y, o.theta, o.v, o.w,
                                        *FRAMES))
        tick = loop.tick(t_ns)
        plant.command(k * CONTROL_PERIOD, tick.v, tick.w)
        plant.advance((k + 1) * CONTROL_PERIOD)
        v_cmd.append(tick.v)
    diff = np.max(np.abs(np.array(v_cmd) - offline.column("v_c")))
    print(f"max |v_node - v_core| over 5 s: {diff:.1e} m/s")
    assert diff < 1e-6


@pytest.mark.parametrize("start", [START, 0], ids=["absolute", "relative"])
def test_preparing_a_tick_changes_none_of_its_decisions(start):
    """``prepare`` (the node's early wake, a little before the tick is due) leaves every
    tick as it would have been: through waiting for odometry, tracking, a stale gap, a
    latched stop and its release, and the end of the reference."""
    traj, path = _path(start=start, horizon=4.0)
    # (The odometry runs on the absolute schedule whatever the commands: ahead of a relative
    # reference, it would be held and run away from it; the hold is not what is tested.)
    loops = [ControlLoop(controller_config({"hold_detect_time": 0.0})) for _ in range(2)]
    for loop in loops:
        loop.set_reference(path)
    ticks = ([], [])
    for k in range(400):
        t = START + k * T_NS
        for loop, seen in zip(loops, ticks, strict=True):
            if loop is loops[1]:
                loop.prepare(t - 300_000)
            if 20 <= k < 150 or k >= 180:
                behind = 2.0 if 230 <= k < 240 else 0.01
                loop.on_odometry(_odom_on(traj, t, behind=behind))
            if k == 260:
                loop.release()
            tick = loop.tick(t)
            seen.append((tick, loop.state_values(tick)))
    statuses = {tick.status for tick, _ in ticks[0]}
    print(sorted(s.name for s in statuses))
    assert {Status.NO_ODOMETRY, Status.TRACKING, Status.ODOMETRY_STALE,
            Status.ODOMETRY_JUMP} <= statuses and statuses & {Status.GOAL_REACHED, Status.ENDED}
    assert repr(ticks[0]) == repr(ticks[1])     # repr: exact floats, and NaN equals NaN


# --- latched stops (issue 12) ---------------------------------------------------------

def _far_then_back(loop, traj, *, far=2.0, start_k=100, ticks=40):
    """Ticks with the robot ``far`` m behind the reference, then on it: the statuses."""
    seen = []
    for k in range(ticks):
        t = START + (start_k + k) * T_NS
        loop.on_odometry(_odom_on(traj, t, behind=far if k < ticks // 2 else 0.0))
        seen.append(loop.tick(t))
    return seen


def test_too_far_stop_is_latched_when_the_robot_comes_back():
    loop, traj = _loop(dist_stop=1.0)
    ticks = _far_then_back(loop, traj)
    assert {t.status for t in ticks} == {Status.TOO_FAR}
    assert all((t.v, t.w) == (0.0, 0.0) for t in ticks)
    assert loop.latch.status is Status.TOO_FAR and "2.000 m" in loop.latch.detail


def test_reset_releases_the_latch_and_tracking_resumes():
    loop, traj = _loop(dist_stop=1.0)
    _far_then_back(loop, traj)
    released = loop.release()
    assert released.status is Status.TOO_FAR and loop.latch is None
    t = START + 141 * T_NS
    loop.on_odometry(_odom_on(traj, t, behind=0.01))
    assert loop.tick(t).status is Status.TRACKING


def test_release_while_still_far_latches_again_at_the_next_tick():
    loop, traj = _loop(dist_stop=1.0)
    _far_then_back(loop, traj, ticks=10)      # far throughout the first half only
    loop.on_odometry(_odom_on(traj, START + 111 * T_NS, behind=3.0))
    loop.release()
    assert loop.tick(START + 111 * T_NS).status is Status.TOO_FAR
    assert loop.latch is not None


def test_a_new_reference_releases_the_latch():
    loop, traj = _loop(dist_stop=1.0)
    _far_then_back(loop, traj)
    released = loop.set_reference(_path()[1])
    assert released.status is Status.TOO_FAR and loop.latch is None


# --- when a relative reference starts ---------------------------------------------------

def test_relative_reference_starts_at_the_first_tick_with_fresh_odometry():
    loop = ControlLoop(controller_config({}))
    traj, path = _path(start=0)                 # stamps from zero: relative
    assert path.relative
    loop.set_reference(path)
    for k in range(50):                         # 0.75 s without odometry: it does not run
        assert loop.tick(START + k * T_NS).status is Status.NO_ODOMETRY
    t0 = START + 50 * T_NS
    ref = traj.sample(0.0)
    loop.on_odometry(OdomSample(t0, ref.x, ref.y, ref.theta, 0.0, 0.0, *FRAMES))
    tick = loop.tick(t0)
    assert tick.status is Status.TRACKING and loop.anchor_ns == t0
    assert (tick.ref.x, tick.ref.y, tick.ref.theta) == pytest.approx((ref.x, ref.y, ref.theta))


# --- odometry from elsewhere --------------------------------------------------------------

def test_odometry_in_another_frame_is_refused_and_counted():
    loop, traj = _loop()
    t = START + 100 * T_NS
    for frames in (("map", "base_link"), ("odom", "base_footprint")):
        assert not loop.on_odometry(_odom_on(traj, t)._replace(frame_id=frames[0],
                                                               child_frame_id=frames[1]))
    assert loop.rejected_by_reason["frame"] == 2 and loop.odom is None
    assert loop.on_odometry(_odom_on(traj, t)._replace(frame_id="/odom"))   # ROS 1 style


def test_a_pose_jump_is_refused_and_latches_a_stop():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t))
    assert loop.tick(t).status is Status.TRACKING
    other = _odom_on(traj, t + 20_000_000)
    jumped = other._replace(x=other.x + 0.3 * math.cos(other.theta + 1.0),
                            y=other.y + 0.3 * math.sin(other.theta + 1.0),
                            theta=other.theta + 0.3)
    assert not loop.on_odometry(jumped)
    assert loop.rejected_by_reason["jump"] == 1
    assert loop.latch.status is Status.ODOMETRY_JUMP
    t2 = t + 2 * T_NS
    loop.on_odometry(_odom_on(traj, t2))          # the good source goes on
    assert loop.tick(t2).status is Status.ODOMETRY_JUMP


def test_odometry_after_a_gap_is_not_compared_for_a_jump():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t))
    later = _odom_on(traj, t + 300_000_000)     # 0.3 s later: > odom_timeout
    assert loop.on_odometry(later._replace(x=later.x + 0.5)) and loop.latch is None


def test_publication_numbers_going_back_are_counted():
    loop, traj = _loop()
    for k, seq in enumerate([10, 11, 3, 12, 4]):
        loop.on_odometry(_odom_on(traj, START + k * T_NS), sequence=seq)
    assert loop.sequence_resets == 2


# --- the clock ----------------------------------------------------------------------------

def test_backward_clock_jump_resets_and_tracks_again_at_once():
    loop, traj = _loop()
    t = START + 400 * T_NS
    loop.on_odometry(_odom_on(traj, t), t)
    assert loop.tick(t).status is Status.TRACKING
    back = t - 3_000_000_000                     # a bag played in a loop
    assert loop.on_odometry(_odom_on(traj, back), back)   # not "not newer" than the old one
    assert loop.clock_jumps == 1 and loop.last_clock_jump == (t, back)
    tick = loop.tick(back)
    assert tick.status is Status.TRACKING and tick.out.int_v == 0.0   # state reset


def test_small_step_back_of_the_clock_is_not_a_jump_and_integrates_nothing():
    """The system clock corrected by 10 ms (seen on this machine) is not a bag loop: no
    reset, the relative reference keeps its start, the integral terms do not move back."""
    loop = ControlLoop(controller_config({}))
    traj, path = _path(start=0)
    loop.set_reference(path)
    t = START + 400 * T_NS
    loop.on_odometry(_odom_on(traj, START)._replace(t_ns=t), t)     # at the path's start
    assert loop.tick(t).status is Status.TRACKING
    anchor = loop.anchor_ns
    for k in range(1, 6):
        tk = t + k * T_NS
        loop.on_odometry(_odom_on(traj, tk - anchor + START, behind=0.01)._replace(t_ns=tk), tk)
        last = loop.tick(tk)
    back = t + 5 * T_NS - 10_000_000                 # 10 ms back
    tick = loop.tick(back)
    assert loop.clock_jumps == 0 and loop.anchor_ns == anchor
    assert tick.status is Status.TRACKING
    assert (tick.out.int_v, tick.out.int_w) == (last.out.int_v, last.out.int_w)


def test_backward_clock_jump_restarts_a_relative_reference():
    loop = ControlLoop(controller_config({}))
    traj, path = _path(start=0)
    loop.set_reference(path)
    t = START + 400 * T_NS
    loop.on_odometry(_odom_on(traj, t)._replace(t_ns=t), t)
    loop.tick(t)
    assert loop.anchor_ns == t
    back = t - 3_000_000_000
    loop.tick(back)
    assert loop.anchor_ns is None      # restarts with the next fresh odometry


def test_clock_watch_tells_never_lost_and_ok():
    watch = ClockWatch(0.5, start_wall_ns=0)
    assert watch.state(0, 400_000_000) == "ok"            # give /clock its timeout
    assert watch.state(0, 600_000_000) == "never"
    assert watch.state(5_000_000_000, 700_000_000) == "ok"
    assert watch.state(5_000_000_000, 1_100_000_000) == "ok"
    assert watch.state(5_000_000_000, 1_300_000_000) == "lost"
    assert watch.state(5_015_000_000, 1_310_000_000) == "ok"


def test_hold_reports_the_reason_and_resets_the_controller():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t, behind=0.05))
    loop.tick(t)
    loop.tick(t + T_NS)
    tick = loop.hold(t + T_NS, Status.CLOCK_LOST)
    assert (tick.v, tick.w, loop.status) == (0.0, 0.0, Status.CLOCK_LOST)
    assert loop.controller.int_v == 0.0


# --- rate limits ----------------------------------------------------------------------------

def test_restart_ramps_from_the_robots_velocity_within_the_rate_limit():
    """0.6 m behind and at rest: the first command is at most accel_v_max * period."""
    loop, traj = _loop()
    g = loop.controller.gains
    t = START + 400 * T_NS
    v_prev = 0.0
    for k in range(20):
        tk = t + k * T_NS
        loop.on_odometry(_odom_on(traj, tk, behind=0.6)._replace(v=0.0, w=0.0))
        tick = loop.tick(tk)
        assert tick.status is Status.TRACKING
        assert abs(tick.v - v_prev) <= g.accel_v_max * CONTROL_PERIOD + 1e-12, (k, tick.v)
        v_prev = tick.v
    assert tick.out.v_raw > 0.9 and tick.v == pytest.approx(tick.out.v_raw)  # ramp done


def test_odometry_received_during_a_tick_is_not_a_clock_jump():
    """The node reads a tick's time, then takes the odometry queued meanwhile (its reception
    times a few ms later, on a busy machine), then ticks at the time it read: no jump."""
    loop, traj = _loop()
    t = START + 400 * T_NS
    loop.on_odometry(_odom_on(traj, t - T_NS), t - T_NS)
    loop.tick(t - T_NS)
    for k in range(1, 4):                       # received 1-3 ms after the tick's instant
        loop.on_odometry(_odom_on(traj, t + k * 1_000_000), t + k * 1_000_000)
    assert loop.tick(t).status is Status.TRACKING
    assert loop.clock_jumps == 0


def test_a_jump_seen_by_the_odometry_first_is_counted_once():
    loop, traj = _loop()
    t = START + 400 * T_NS
    loop.on_odometry(_odom_on(traj, t), t)
    loop.tick(t)
    back = t - 3_000_000_000
    loop.on_odometry(_odom_on(traj, back), back)
    assert loop.tick(back + 1_000_000).status is Status.TRACKING
    assert loop.clock_jumps == 1


# --- a finished reference and a clock jump ----------------------------------------------------

def _finish_line(start, *, seconds=3.0):
    """A loop on a line (``start`` 0: relative), the robot on it to its goal and the command
    braked to zero there: the loop, the last tick's time, and the goal."""
    loop = ControlLoop(controller_config({"dist_stop": 0.0}))
    traj = make_trajectory("line", duration=seconds)
    times = sample_times(traj, horizon=seconds)
    x, y, yaw = sample_trajectory(traj, times)
    loop.set_reference(TimedPath(times + start, x, y, yaw))
    t, at_rest = START, 0
    while at_rest < 10:          # at the goal, the command braked to zero
        origin = START if start else (loop.anchor_ns or t)
        ref = traj.sample(max(t - origin, 0) * 1e-9)
        loop.on_odometry(OdomSample(t, ref.x, ref.y, ref.theta, ref.v, ref.w, *FRAMES), t)
        tick = loop.tick(t)
        done = tick.status is Status.GOAL_REACHED and (tick.v, tick.w) == (0.0, 0.0)
        at_rest = at_rest + 1 if done else 0
        t += T_NS
    return loop, t - T_NS, traj.sample(seconds)


@pytest.mark.parametrize("start", [0, START], ids=["relative", "absolute"])
def test_a_finished_reference_stays_finished_across_a_clock_jump(start):
    """The goal reached, the clock jumps back 3 s (a use_sim_time toggle, a bag looped): the
    robot sits on the goal; the path must not start again under it (a relative path's start
    was reset: it drove the 1.5 m again, or latched TOO_FAR with dist_stop)."""
    loop, t, goal = _finish_line(start)
    statuses = []
    for k in range(1, 41):
        tk = t - 3_000_000_000 + k * T_NS
        loop.on_odometry(OdomSample(tk, goal.x, goal.y, goal.theta, 0.0, 0.0, *FRAMES), tk)
        tick = loop.tick(tk)
        statuses.append(tick.status)
        assert (tick.v, tick.w) == (0.0, 0.0), (k, tick)
    print(f"{'relative' if start == 0 else 'absolute'} path at its goal, clock 3 s back: "
          f"{loop.clock_jumps} jump, 40 ticks {sorted({s.name for s in statuses})}")
    assert loop.clock_jumps == 1 and set(statuses) == {Status.GOAL_REACHED}


def test_a_reference_published_again_after_a_jump_starts_again():
    """What dwmr play --loop does: the clock back, then the latched reference again."""
    loop, t, goal = _finish_line(0)
    back = t - 3_000_000_000
    loop.on_odometry(OdomSample(back, goal.x, goal.y, goal.theta, 0.0, 0.0, *FRAMES), back)
    assert loop.tick(back).status is Status.GOAL_REACHED
    loop.set_reference(loop.path)
    tk = back + T_NS
    loop.on_odometry(OdomSample(tk, goal.x, goal.y, goal.theta, 0.0, 0.0, *FRAMES), tk)
    tick = loop.tick(tk)
    assert tick.status is Status.TRACKING and loop.anchor_ns == tk


# --- the end of a reference that ends while moving ---------------------------------------------

def test_a_reference_ending_while_moving_brakes_within_the_rate_limits():
    """A 2 s line cut at 0.5 m/s, the robot on it: at the goal the command comes down to zero
    within accel_v_max (it stepped from 0.5 m/s to 0 in one tick, 33 m/s^2)."""
    loop = ControlLoop(controller_config({}))
    traj = make_trajectory("line", ramp_in=False, duration=2.0)
    times = sample_times(traj, horizon=2.0)
    x, y, yaw = sample_trajectory(traj, times)
    loop.set_reference(TimedPath(times + START, x, y, yaw))
    g = loop.controller.gains
    v = []
    statuses = []
    for k in range(1, 200):
        t = START + k * T_NS
        ref = traj.sample(k * CONTROL_PERIOD)       # the robot on it, at rest after its end
        loop.on_odometry(OdomSample(t, ref.x, ref.y, ref.theta, ref.v, ref.w, *FRAMES), t)
        tick = loop.tick(t)
        v.append(tick.v)
        statuses.append(tick.status)
    v = np.array(v)
    accel = np.abs(np.diff(v)) / CONTROL_PERIOD
    end_k = next(i for i, s in enumerate(statuses) if s is not Status.TRACKING)
    zero_k = next(i for i in range(end_k, len(v)) if v[i] == 0.0)
    print(f"line cut at {v[end_k - 1]:.3f} m/s: {statuses[end_k].name}, zero "
          f"{zero_k - end_k + 1} tick(s) later; max |dv/dt| {accel.max():.2f} m/s^2 "
          f"(accel_v_max {g.accel_v_max})")
    assert v[end_k - 1] > 0.4 and Status.GOAL_REACHED in statuses
    assert accel.max() <= g.accel_v_max + 1e-9
    assert zero_k - end_k + 1 <= math.ceil(v[end_k - 1] / (g.accel_v_max * CONTROL_PERIOD))
    assert not np.any(v[zero_k:])


def test_a_safety_stop_while_moving_is_still_immediate():
    loop, traj = _loop()
    t = START + 200 * T_NS
    loop.on_odometry(_odom_on(traj, t, behind=0.01))
    assert loop.tick(t).v > 0.3
    tick = loop.tick(t + 20 * T_NS)              # the odometry 0.3 s old
    assert tick.status is Status.ODOMETRY_STALE and (tick.v, tick.w) == (0.0, 0.0)


# --- speed limits: the reference followed at a progress time s ------------------------

def _on_plant(loop, seconds, *, each=None, gate=None, trajectory="C1", profile="nominal",
              relative=False):
    """``loop`` on ``trajectory`` against the ``profile`` plant for ``seconds``: its ticks.
    ``gate(t)``: the factor the commands reach the plant with at ``t`` s (a collision
    monitor between them), 1 when None."""
    exp = RunConfig.of(trajectory, loop.config.controller, profile, duration=seconds)
    traj, _, plant = exp.build()
    times = sample_times(traj, horizon=seconds + 1.0)
    x, y, yaw = sample_trajectory(traj, times)
    loop.set_reference(TimedPath(times + (0 if relative else START), x, y, yaw))
    ticks = []
    for k in range(int(round(seconds / CONTROL_PERIOD)) + 1):
        if each is not None:
            each(loop, k)
        for o in plant.take_odometry():
            loop.on_odometry(OdomSample(START + round(o.t * 1e9), o.x, o.y, o.theta, o.v, o.w,
                                        *FRAMES))
        tick = loop.tick(START + k * T_NS)
        ticks.append((tick, loop.state_values(tick)))
        g = 1.0 if gate is None else gate(k * CONTROL_PERIOD)
        plant.command(k * CONTROL_PERIOD, g * tick.v, g * tick.w)
        plant.advance((k + 1) * CONTROL_PERIOD)
    return ticks


def test_a_limit_above_the_reference_speed_leaves_every_tick_as_without_one():
    free = _on_plant(ControlLoop(controller_config({})), 6.0)
    high = _on_plant(ControlLoop(controller_config({"speed_limit": 0.6})), 6.0)
    assert repr(free) == repr(high)              # bit for bit (repr: exact floats)


@pytest.mark.parametrize("how", ["parameter", "message"])
def test_under_a_speed_limit_the_robot_keeps_within_it_and_tracks_the_slowed_reference(how):
    free = _on_plant(ControlLoop(controller_config({})), 20.0)
    if how == "parameter":
        loop = ControlLoop(controller_config({"speed_limit": 0.3}))
        ticks = _on_plant(loop, 20.0)
    else:   # 50 % of v_max 0.6, from 5 s on, at speed
        loop = ControlLoop(controller_config({"v_max": 0.6}))
        ticks = _on_plant(loop, 20.0, each=lambda lp, k: k == 333 and lp.set_speed_limit(
            50.0, percentage=True))
    assert loop.speed_limit == pytest.approx(0.3)
    v = np.array([t.v for t, _ in ticks])
    ref_v = np.array([t.ref.v for t, _ in ticks])
    e = np.array([t.err.distance for t, _ in ticks])
    e_free = np.array([t.err.distance for t, _ in free])
    after = slice(int(7.0 / CONTROL_PERIOD), None)   # the braking to the limit is over
    print(f"{how}: max |v| {np.max(np.abs(v[after])):.4f} m/s (limit 0.3), max |v_r| "
          f"{np.max(np.abs(ref_v[after])):.4f}, e_rms {np.sqrt(np.mean(e ** 2)):.2e} m "
          f"(unlimited {np.sqrt(np.mean(e_free ** 2)):.2e}), delay "
          f"{loop.scaling.delay_ns * 1e-9:.3f} s, ds/dt {loop.scaling.rate:.3f}")
    slowed = 0.3 * (1 - SPEED_LIMIT_HEADROOM)       # the reference, below the command's cap
    assert np.max(np.abs(v[after])) <= 0.3 * (1 + 1e-12)
    assert np.max(np.abs(ref_v[after])) <= slowed * (1 + 1e-9)
    assert loop.scaling.rate == pytest.approx(slowed / 0.5)
    assert np.sqrt(np.mean(e ** 2)) <= 2 * np.sqrt(np.mean(e_free ** 2))
    assert loop.scaling.delay_ns > 5e9               # 13+ s at 0.6: the reference waited
    # controller_state: s on the clock, exactly the stamp less the delay; ds/dt the rate.
    row = dict(zip(STATE_FIELDS, ticks[-1][1], strict=True))
    t_ns, _ = state_time_ns(row)
    assert state_delay_ns(np.array([t_ns]), {k: np.array([row[k]]) for k in row})[0] \
        == loop.scaling.delay_ns
    assert row["ds_dt"] == loop.scaling.rate


def test_a_bad_speed_limit_message_is_refused_counted_and_the_last_good_one_stays():
    loop = ControlLoop(controller_config({}))
    assert loop.set_speed_limit(0.4)
    for bad in (-0.1, math.nan, math.inf, -math.inf):
        assert not loop.set_speed_limit(bad)
    assert loop.speed_limits_refused == 4
    assert loop.speed_limit == 0.4
    assert loop.set_speed_limit(0.0) and loop.speed_limit == 0.0     # 0: no limit
    # Both a parameter and a message: the smaller holds.
    loop.configure(controller_config({"speed_limit": 0.25}))
    assert loop.set_speed_limit(20.0, percentage=True)               # 0.42 m/s of 2.1
    assert loop.speed_limit == 0.25


# --- a held robot: the reference waits ------------------------------------------------

STOP = (8.0, 13.0)      # s: the commands do not reach the plant (a collision monitor's stop)


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def test_a_stopped_robot_is_held_the_reference_waits_and_resumes_where_it_waited():
    loop = ControlLoop(controller_config({"dist_stop": 1.0}))
    ticks = _on_plant(loop, 20.0, gate=lambda t: 0.0 if STOP[0] <= t < STOP[1] else 1.0)
    t = np.array([(tick.t_ns - START) * 1e-9 for tick, _ in ticks])
    status = [tick.status for tick, _ in ticks]
    held = t[[s is Status.HELD for s in status]]
    rows = [dict(zip(STATE_FIELDS, row, strict=True)) for _, row in ticks]
    e = np.array([r["e"] for r in rows])
    rate = np.array([r["ds_dt"] for r in rows])
    int_v = np.array([r["int_v"] for r in rows])
    v = np.array([tick.v for tick, _ in ticks])
    w = np.array([tick.w for tick, _ in ticks])
    released = held[-1] + CONTROL_PERIOD
    steady = _rms(e[(t >= 3.0) & (t < STOP[0])])
    after = _rms(e[(t >= released + 3.0)])
    delay = loop.scaling.delay_ns * 1e-9
    print(f"held {held[0] - STOP[0]:.3f} s after the stop until {released - STOP[1]:.3f} s "
          f"after its end; e max {np.nanmax(e):.3f} m; e_rms {steady:.2e} m before, "
          f"{after:.2e} m from 3 s after the release; delay {delay:.3f} s; largest steps "
          f"{np.abs(np.diff(v)).max() / CONTROL_PERIOD:.2f} m/s^2, "
          f"{np.abs(np.diff(w)).max() / CONTROL_PERIOD:.2f} rad/s^2")
    assert set(status) == {Status.TRACKING, Status.HELD} and loop.latch is None
    assert len(held) == round((released - held[0]) / CONTROL_PERIOD)   # one spell
    assert 0.3 <= held[0] - STOP[0] <= 0.6 and 0.0 < released - STOP[1] <= 0.1
    waiting = (t > held[0] + 0.5) & (t < STOP[1])
    assert np.all(rate[waiting] == 0.0)                       # the reference waits ...
    assert np.all(int_v[waiting] == int_v[waiting][0])        # ... the integrals freeze ...
    assert np.all(v[waiting] > 0.1)                           # ... the command still asks
    assert np.nanmax(e) < 0.25                                # no TOO_FAR (dist_stop 1 m)
    assert np.abs(np.diff(v)).max() <= 8.0 * CONTROL_PERIOD * (1 + 1e-9)
    assert np.abs(np.diff(w)).max() <= 25.0 * CONTROL_PERIOD * (1 + 1e-9)
    assert rate[-1] == 1.0 and after <= 2.0 * steady
    assert STOP[1] - STOP[0] - 0.6 <= delay <= STOP[1] - STOP[0] + 0.6


def test_without_the_hold_the_stopped_robot_latches_too_far():
    loop = ControlLoop(controller_config({"dist_stop": 1.0, "hold_detect_time": 0.0}))
    ticks = _on_plant(loop, 14.0, gate=lambda t: 0.0 if STOP[0] <= t < STOP[1] else 1.0)
    assert Status.HELD not in {tick.status for tick, _ in ticks}
    assert loop.latch is not None and loop.latch.status is Status.TOO_FAR


@pytest.mark.parametrize("ratio, held", [(0.1, True), (0.5, False)])
def test_a_slowdown_below_a_fifth_is_a_hold_and_above_it_is_not(ratio, held):
    loop = ControlLoop(controller_config({"dist_stop": 1.0}))
    ticks = _on_plant(loop, 12.0, gate=lambda t: ratio if t >= STOP[0] else 1.0)
    statuses = {tick.status for tick, _ in ticks[-100:]}
    print(f"slowdown to {ratio:.0%}: statuses at the end {sorted(s.name for s in statuses)}, "
          f"delay {loop.scaling.delay_ns * 1e-9:.2f} s")
    assert (Status.HELD in statuses) is held and loop.latch is None


def test_a_monitors_stop_holds_at_once_even_with_detection_off_and_the_robot_follows_on():
    """A collision monitor's STOP holds at the tick that hears it, with hold_detect_time 0
    too; DO_NOTHING releases once the robot follows again, and the reference waited ahead
    of the robot (no command backwards)."""
    loop = ControlLoop(controller_config({"dist_stop": 1.0, "hold_detect_time": 0.0}))
    k_stop, k_go = round(STOP[0] / CONTROL_PERIOD), round(STOP[1] / CONTROL_PERIOD)

    def monitor(lp, k):
        if k in (k_stop, k_go):
            assert lp.set_monitor_state(1 if k == k_stop else 0)

    ticks = _on_plant(loop, 20.0, each=monitor,
                      gate=lambda t: 0.0 if STOP[0] <= t < STOP[1] else 1.0)
    t = np.array([(tick.t_ns - START) * 1e-9 for tick, _ in ticks])
    held = t[[tick.status is Status.HELD for tick, _ in ticks]]
    v = np.array([tick.v for tick, _ in ticks])
    e = np.array([tick.err.distance for tick, _ in ticks])
    print(f"monitor STOP at {STOP[0]:g} s: held from {held[0]:.3f} s to {held[-1]:.3f} s; "
          f"least command while held {v[(t >= held[0]) & (t <= held[-1])].min():.3f} m/s; "
          f"e max {e.max():.3f} m, {e[-1]:.2e} m at the end")
    # From the tick that hears STOP to the last before DO_NOTHING (detection off: no wait
    # for the robot to follow), in one spell.
    assert held[0] == t[k_stop] and held[-1] == t[k_go - 1]
    assert len(held) == k_go - k_stop
    assert v[(t >= held[0]) & (t <= held[-1])].min() >= 0.0
    assert loop.latch is None and e[-1] < 0.01


def test_a_monitor_state_nav2_does_not_define_is_refused_and_counted():
    loop = ControlLoop(controller_config({}))
    assert loop.set_monitor_state(1) and loop.monitor_action == 1
    assert not loop.set_monitor_state(5) and not loop.set_monitor_state(255)
    assert loop.monitor_action == 1 and loop.monitor_states_refused == 2


def test_a_relative_reference_whose_robot_does_not_move_waits_at_its_start():
    loop = ControlLoop(controller_config({"dist_stop": 1.0}))
    ticks = _on_plant(loop, 10.0, gate=lambda t: 0.0, relative=True)
    e = np.array([tick.err.distance for tick, _ in ticks if tick.err is not None])
    print(f"nothing drives the robot: status {loop.status.name}, e max {e.max():.3f} m, "
          f"delay {loop.scaling.delay_ns * 1e-9:.2f} s of 10 s, command "
          f"{ticks[-1][0].v:.3f} m/s")
    assert loop.status is Status.HELD and loop.latch is None
    assert e.max() < 0.1 and loop.scaling.delay_ns > 8.5e9
    assert ticks[-1][0].v > 0.05          # it still asks the robot to go


@pytest.mark.parametrize("trajectory", ["C1", "C2"])
@pytest.mark.parametrize("controller", ["stsmc", "fosmc_bl", "kanayama"])
@pytest.mark.parametrize("profile", ["nominal", "harsh"])
def test_table_1s_runs_are_never_held(profile, controller, trajectory):
    """The robot follows its commands in every run of Table 1 (torque limits, 100 ms odometry
    included): no hold and no slowdown, and no spell of not following, or of following below
    SLOW_FRACTION, two thirds as long as hold_detect_time."""
    loop = ControlLoop(controller_config({"controller": controller}))
    spells, slow = [], []     # s into a spell of not following / below SLOW_FRACTION

    def note(lp, k):
        now = START + k * T_NS
        spells.append(0.0 if lp._unfollowed_ns is None else (now - lp._unfollowed_ns) * 1e-9)
        slow.append(0.0 if lp._slow_since is None else (now - lp._slow_since) * 1e-9)
        assert lp.slowed_share is None

    _on_plant(loop, 10.0, trajectory=trajectory, profile=profile, each=note)
    print(f"{profile} {trajectory} {controller}: longest spell of not following "
          f"{max(spells):.3f} s, below {SLOW_FRACTION} of the command {max(slow):.3f} s "
          f"(held or slowed at {loop.config.hold_detect_time} s)")
    assert loop.counts[Status.HELD] == 0 and loop.slowed_share is None
    assert max(spells) <= 0.2 < loop.config.hold_detect_time
    assert max(slow) <= 0.2


@pytest.mark.parametrize("share", [0.3, 0.45])
def test_a_slowdown_slows_the_reference_to_the_share_the_robot_follows_at(share):
    """A collision monitor's SLOWDOWN (the commands reach the plant at ``share``; its state
    carries no share): the reference slows to it, so the command stays near the reference's
    and the robot tracks the slowed reference; released, the rate ramps back to 1 and the
    command never jumps beyond the rate limits."""
    free = _on_plant(ControlLoop(controller_config({"dist_stop": 1.0})), 30.0)
    loop = ControlLoop(controller_config({"dist_stop": 1.0}))
    slow = (8.0, 18.0)
    ticks = _on_plant(loop, 30.0, gate=lambda t: share if slow[0] <= t < slow[1] else 1.0)
    t = np.array([(tick.t_ns - START) * 1e-9 for tick, _ in ticks])
    rows = [dict(zip(STATE_FIELDS, row, strict=True)) for _, row in ticks]
    e = np.array([r["e"] for r in rows])
    e_free = np.array([dict(zip(STATE_FIELDS, row, strict=True))["e"] for _, row in free])
    rate = np.array([r["ds_dt"] for r in rows])
    v = np.array([tick.v for tick, _ in ticks])
    # The slowed loop's own steady state: its second half (at 30 % the robot answers the
    # feedback at 30 %, and the error it took on while the reference slowed fades
    # three times slower).
    steady = (t >= slow[0] + 5.0) & (t < slow[1])
    before = (t >= 3.0) & (t < slow[0])
    after = t >= slow[1] + 3.0
    dv = np.abs(np.diff(v)).max() / CONTROL_PERIOD
    print(f"slowdown to {share:.0%}: ds/dt {rate[steady].mean():.3f} while slowed, "
          f"{rate[-1]:g} at the end; command at most {v[steady].max():.3f} m/s while slowed "
          f"(reference {0.5 * share:.3f} m/s at the robot); e_rms {_rms(e[steady]):.2e} m "
          f"in the slowdown's second half, {_rms(e[before]):.2e} before, "
          f"{_rms(e[after]):.2e} from 3 s after "
          f"(undisturbed {_rms(e_free[steady]):.2e}); e max {np.nanmax(e):.3f} m; largest "
          f"step {dv:.2f} m/s^2; delay {loop.scaling.delay_ns * 1e-9:.2f} s")
    assert Status.HELD not in {tick.status for tick, _ in ticks} and loop.latch is None
    assert abs(rate[steady].mean() - share) < 0.05
    assert v[steady].max() < 0.5 * 1.2       # not the 0.5/share the feedback would ask
    assert _rms(e[steady]) <= 2.0 * _rms(e_free[steady])
    assert rate[-1] == 1.0 and _rms(e[after]) <= 2.0 * _rms(e_free[after])
    assert dv <= PARAMETERS["accel_v_max"].default * (1 + 1e-9)
