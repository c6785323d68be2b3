"""The simulator's time-keeping without ROS (dwmr_stsmc.ros.nodes.sim_loop): lockstep, free run,
following the node clock, hold, pause and stop."""

import math

import pytest

from dwmr_stsmc.core.geometry import Pose
from dwmr_stsmc.core.plant import Powerbot, PowerbotParams, Uncertainty
from dwmr_stsmc.ros.nodes.sim_loop import HOLD_REPUBLISH_S, SimLoop, SimTiming

MS = 1_000_000
STEP = 15 * MS


def _loop(odom_period=0.005, **timing):
    base = dict(publish_clock=True, lockstep=True, real_time_factor=0.0,
                lockstep_timeout_ns=500 * MS, clock_start_ns=1000 * MS)
    base.update(timing)
    plant = Powerbot(PowerbotParams(), Uncertainty(odom_period=odom_period),
                     pose=Pose(0.0, 0.0, 0.0))
    return SimLoop(plant, SimTiming(**base))


def _kinds(events):
    return [e.kind for e in events]


def _clock(events):
    return [e.t_ns for e in events if e.kind == "clock"]


def test_start_publishes_the_first_clock_instant_then_truth():
    assert _kinds(_loop().start()) == ["clock", "instant", "truth"]
    assert _kinds(_loop(lockstep=False).start()) == ["clock", "truth"]


def test_lockstep_waits_for_the_command_then_advances_one_period():
    loop = _loop(start_ns=1000 * MS)
    loop.start()
    first = loop.lockstep_poll(0)                 # (re)start: publishes the instant again
    assert _clock(first) == [1000 * MS]
    assert loop.lockstep_poll(10 * MS) == []      # no command yet, before the timeout
    events = loop.on_command(0.5, 0.0, None, 0, 11 * MS)
    assert _clock(events) == [1000 * MS + STEP]
    assert loop.commands == 1 and loop.lockstep_timeouts == 0
    # odometry due by the new instant, /clock, the instant, then its ground truth
    kinds = _kinds(events)
    assert kinds[-3:] == ["clock", "instant", "truth"] and set(kinds[:-3]) == {"odom"}
    assert all(e.t_ns <= 1000 * MS + STEP for e in events if e.kind == "odom")


def _instants(events, since=-1):
    """``(t_ns, odom_ns, newest odometry stamp published before it)`` of each instant."""
    newest, out = since, []
    for e in events:
        if e.kind == "odom":
            newest = e.t_ns
        elif e.kind == "instant":
            out.append((e.t_ns, e.odom_ns, newest))
    return out


@pytest.mark.parametrize("odom_period", [0.005, 0.1], ids=["5ms", "sip100"])
def test_each_instant_names_the_newest_odometry_published_by_then(odom_period):
    """The lockstep controller ticks on an instant once it has the odometry the instant
    names: the newest sample sent before it, at or before its time (with 100 ms odometry,
    most instants bring no sample of their own and name an older one)."""
    loop = _loop(odom_period=odom_period, start_ns=1000 * MS)
    events = loop.start() + loop.lockstep_poll(0)
    for k in range(40):                                   # 0.6 s of instants
        events += loop.on_command(0.3, 0.1, None, 0, (k + 1) * MS)
    instants = _instants(events)
    assert [t for t, _, _ in instants] == _clock(events)    # one per /clock, same time
    assert all(odom == newest for _, odom, newest in instants)
    assert all(0 <= t - odom < odom_period * 1e9 for t, odom, _ in instants)
    new_samples = len({odom for _, odom, _ in instants})
    print(f"odom_period {odom_period}: {len(instants)} instants name {new_samples} samples")
    if odom_period > 0.015:
        assert new_samples == 7 < len(instants)           # 0, 100, ..., 600 ms
    else:
        assert new_samples == len(instants) - 1           # the start's instant is repeated


def test_an_instant_names_no_odometry_while_the_robot_is_held():
    loop = _loop(start_ns=1000 * MS + 3 * STEP)
    events = loop.start() + loop.lockstep_poll(0)
    for k in range(5):
        events += loop.on_command(0.0, 0.0, None, 0, (k + 1) * MS)
    instants = _instants(events)
    held = [(t, odom) for t, odom, _ in instants if t < 1000 * MS + 3 * STEP]
    assert len(held) >= 3 and all(odom == -1 for _, odom in held)
    assert [odom for t, odom, _ in instants if t >= 1000 * MS + 3 * STEP][0] == \
        1000 * MS + 3 * STEP                              # the first sample, at the epoch


def test_lockstep_timeout_advances_without_a_command_and_says_so():
    loop = _loop(start_ns=1000 * MS)
    loop.lockstep_poll(0)
    events = loop.lockstep_poll(501 * MS)
    assert loop.lockstep_timeouts == 1 and _clock(events) == [1000 * MS + STEP]
    assert any(e.kind == "warn" and "advancing without" in e.text for e in events)


def test_late_stamped_command_is_counted_not_applied():
    loop = _loop(start_ns=1000 * MS)
    loop.lockstep_poll(0)
    assert loop.on_command(0.5, 0.0, 900 * MS, 0, 1 * MS) == []
    assert loop.late_commands == 1 and loop.lockstep_poll(2 * MS) == []


def test_non_finite_command_releases_the_wait_but_is_not_applied():
    loop = _loop(start_ns=1000 * MS)
    loop.lockstep_poll(0)
    events = loop.on_command(math.nan, 0.0, None, 0, 1 * MS)
    assert loop.nonfinite_commands == 1 and _clock(events) == [1000 * MS + STEP]
    assert loop.plant.cmd == (0.0, 0.0)


def test_robot_is_held_before_the_epoch():
    moved, held = _loop(start_ns=1100 * MS), _loop(start_ns=10_000 * MS)
    for loop in (moved, held):
        loop.lockstep_poll(0)
        for k in range(20):                   # 20 instants of 1 m/s commands: 0.3 s
            loop.on_command(1.0, 0.0, None, 0, (k + 1) * MS)
    assert moved.plant.pose.x > 0.0           # it moved once the epoch passed
    assert held.plant.pose == Pose(0.0, 0.0, 0.0)


def test_stop_time_is_reported_once_and_holds_the_clock():
    loop = _loop(start_ns=1000 * MS, stop_ns=1000 * MS + 2 * STEP)
    loop.lockstep_poll(0)
    events = []
    for k in range(5):
        events += loop.on_command(0.0, 0.0, None, 0, (k + 1) * MS)
    assert loop.sim_ns == 1000 * MS + 2 * STEP and loop.stop_reached
    assert _kinds(events).count("stopped") == 1
    later = loop.lockstep_poll(int(HOLD_REPUBLISH_S * 1e9) + 10 * MS)
    assert "stopped" not in _kinds(later) and _clock(later) == [loop.sim_ns]   # held


@pytest.mark.parametrize("answered", [True, False], ids=["answered", "timed-out"])
def test_the_stop_comes_after_the_answer_to_the_last_instant(answered):
    """The last instant is complete when the stop is reported: its command came (kept, not
    applied), or the lockstep timeout passed."""
    loop = _loop(start_ns=1000 * MS, stop_ns=1000 * MS + STEP)
    loop.lockstep_poll(0)
    events = loop.on_command(0.5, 0.0, None, 0, 1 * MS)        # to the stop instant
    assert _clock(events) == [1000 * MS + STEP] and "stopped" not in _kinds(events)
    assert loop.lockstep_poll(100 * MS) == [] and not loop.stop_reached
    if answered:
        events = loop.on_command(0.7, 0.0, None, 0, 101 * MS)
    else:
        events = loop.lockstep_poll(1 * MS + 501 * MS)
    assert _kinds(events).count("stopped") == 1 and loop.stop_reached
    assert loop.sim_ns == 1000 * MS + STEP and loop.lockstep_timeouts == 0
    assert loop.plant.cmd == (0.5, 0.0)                        # the answer is not applied


def test_pause_republishes_the_newest_odometry_for_late_subscribers():
    loop = _loop(start_ns=1000 * MS)
    loop.lockstep_poll(0)
    loop.on_command(0.0, 0.0, None, 0, 1 * MS)
    loop.set_paused(True)
    wall = int(HOLD_REPUBLISH_S * 1e9) + 10 * MS
    events = loop.lockstep_poll(wall)
    assert _kinds(events)[0] == "odom" and _clock(events) == [loop.sim_ns]
    assert _instants(events) == [(loop.sim_ns, events[0].t_ns, events[0].t_ns)]
    assert loop.lockstep_poll(wall + MS) == []      # not again before HOLD_REPUBLISH_S


def test_free_run_as_fast_as_possible_steps_once_per_call():
    loop = _loop(lockstep=False, clock_period_ns=5 * MS)
    loop.start()
    assert _clock(loop.free_run(0)) == [1005 * MS]
    assert _clock(loop.free_run(0)) == [1010 * MS]


def test_free_run_at_real_time_follows_the_wall_clock():
    loop = _loop(lockstep=False, clock_period_ns=5 * MS, real_time_factor=1.0)
    loop.free_run(0)
    events = loop.free_run(50 * MS)
    assert _clock(events) == [1000 * MS + k * 5 * MS for k in range(1, 11)]
    assert loop.real_time_factor(50 * MS) == pytest.approx(1.0)


def test_following_the_node_clock_runs_the_plant_to_it():
    loop = _loop(publish_clock=False, lockstep=False)
    assert loop.follow(0) == []                      # no time yet (sim time not started)
    loop.follow(2000 * MS)                           # the epoch
    loop.on_command(0.5, 0.0, None, 2000 * MS, 0)
    events = loop.follow(2400 * MS)                  # within the 0.5 s watchdog
    assert loop.plant.t == pytest.approx(0.4) and loop.plant.v > 0.3
    assert "clock" not in _kinds(events)


def test_watchdog_alert_comes_once():
    loop = _loop(publish_clock=False, lockstep=False)
    loop.follow(1000 * MS)
    loop.on_command(0.5, 0.0, None, 1000 * MS, 0)
    alerts = []
    for k in range(1, 200):
        alerts += [e for e in loop.follow(1000 * MS + k * 5 * MS) if e.kind == "alert"]
    assert len(alerts) == 1 and "watchdog" in alerts[0].text and loop.watchdog_active
