"""The controller node's decisions, tick by tick, without ROS (dwmr_stsmc.ros.control_loop)."""

import math

import numpy as np
import pytest

from dwmr_stsmc.core.closed_loop import Experiment
from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.adapters import OdomSample
from dwmr_stsmc.ros.control_loop import ControlLoop, Status
from dwmr_stsmc.ros.params import controller_config
from dwmr_stsmc.ros.timed_path import TimedPath, sample_times, sample_trajectory

T_NS = 15_000_000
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
                      ref.y - behind * math.sin(ref.theta), ref.theta, ref.v, ref.w)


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
    ("after-end", Status.ENDED),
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


def test_odometry_just_within_the_timeout_is_used():
    loop, traj = _loop(odom_timeout=0.2)
    t = START + 100 * T_NS
    loop.on_odometry(_odom_on(traj, t - 199_000_000))
    assert loop.tick(t).status is Status.TRACKING


def test_non_finite_odometry_stops_instead_of_commanding():
    loop, traj = _loop()
    t = START + 100 * T_NS
    loop.on_odometry(OdomSample(t, math.nan, 0.0, 0.0, 0.0, 0.0))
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
    assert loop.controller.p["a_v"] == 0.9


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
    exp = Experiment("C2", "stsmc", "sip100", duration=5.0)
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
            loop.on_odometry(OdomSample(START + round(o.t * 1e9), o.x, o.y, o.theta, o.v, o.w))
        tick = loop.tick(t_ns)
        plant.command(k * 0.015, tick.v, tick.w)
        plant.advance((k + 1) * 0.015)
        v_cmd.append(tick.v)
    diff = np.max(np.abs(np.array(v_cmd) - offline.column("v_c")))
    print(f"max |v_node - v_core| over 5 s: {diff:.1e} m/s")
    assert diff < 1e-6
