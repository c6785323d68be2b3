"""The Powerbot simulator node as a process: odometry period, watchdog, lockstep, /clock."""

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from dwmr_stsmc.ros.wire import adapters
from support.defaults import PERIOD

CLOCK_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


def _stamps(inbox):
    return np.array([adapters.time_to_ns(m.header.stamp) for m in inbox.messages]) * 1e-9


@pytest.mark.parametrize("profile, period", [("nominal", 0.005), ("sip100", 0.1)],
                         ids=["nominal-5ms", "sip100-100ms"])
def test_odometry_comes_at_the_profiles_period(ros_run, profile, period):
    odom = ros_run.probe.subscribe("odom", Odometry, 1000)
    ros_run.start("simulator", params={"profile": profile})
    ros_run.probe.spin_for(1.5)
    gaps = np.diff(_stamps(odom)[2:])
    print(f"{profile}: {len(odom)} odometry messages, median gap {np.median(gaps) * 1e3:.1f} ms")
    assert np.median(gaps) == pytest.approx(period, rel=0.05)


def test_watchdog_brings_the_robot_to_rest(ros_run):
    truth = ros_run.probe.subscribe("ground_truth", Odometry, 10000)
    cmd = ros_run.probe.publisher("cmd_vel", Twist)
    sim = ros_run.start("simulator")
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:  # 0.5 m/s for 1.5 s, at the controller's rate
        cmd.publish(adapters.twist_msg(0.5, 0.0))
        ros_run.probe.spin_for(PERIOD)
    silent_ns = time.time_ns()
    ros_run.probe.spin_for(1.5)
    stamps = _stamps(truth) * 1e9
    speed = np.array([m.twist.twist.linear.x for m in truth.messages])
    before = speed[(stamps > silent_ns - 0.2e9) & (stamps < silent_ns)]
    held = speed[(stamps > silent_ns) & (stamps < silent_ns + 0.45e9)]
    rest = speed[stamps > silent_ns + 1.2e9]
    print(f"speed before {before.mean():.3f}, while the watchdog waits {held.min():.3f}, "
          f"1.2 s after the last command {np.abs(rest).max():.4f} m/s")
    assert before.mean() == pytest.approx(0.5, abs=0.05)
    assert held.min() > 0.4  # it keeps the last command until the 0.5 s timeout
    # then the velocity loop brings it to rest (its PD's slow tail: a few cm/s after 0.7 s)
    assert np.abs(rest).max() < 0.1 * before.mean()
    assert np.all(np.diff(rest) <= 1e-12)
    sim.wait_for_log(r"robot commanded to rest \(watchdog\)", 5.0)


def test_non_finite_command_counts_as_none(ros_run):
    truth = ros_run.probe.subscribe("ground_truth", Odometry, 10000)
    diags = ros_run.probe.subscribe("/diagnostics", DiagnosticArray)
    cmd = ros_run.probe.publisher("cmd_vel", Twist)
    sim = ros_run.start("simulator", params={"diagnostics_period": 0.2})
    for _ in range(40):
        cmd.publish(adapters.twist_msg(0.5, 0.0))
        ros_run.probe.spin_for(PERIOD)
    for _ in range(100):  # 1.5 s of NaN commands: the watchdog must still fire
        cmd.publish(adapters.twist_msg(math.nan, 0.0))
        ros_run.probe.spin_for(PERIOD)
    ros_run.probe.spin_for(0.5)  # diagnostics come every 0.2 s: let the last count arrive
    speed = truth.last.twist.twist.linear.x
    values = adapters.diagnostics_values(diags.last, "simulator")
    print(f"after 1.5 s of NaN commands: v = {speed:.4f} m/s, "
          f"{values['nonfinite_commands']:.0f} counted")
    assert abs(speed) < 0.05  # decelerating since the watchdog fired 1 s ago
    assert values["nonfinite_commands"] >= 90
    assert values["watchdog_active"] == "True"
    sim.wait_for_log("non-finite command", 5.0)


def test_lockstep_clock_waits_for_each_command(ros_run):
    clock = ros_run.probe.subscribe("/clock", Clock, CLOCK_QOS)
    ros_run.start("simulator", params={"publish_clock": True, "lockstep": True,
                                       "real_time_factor": 0.0, "lockstep_timeout": 0.25})
    ros_run.probe.spin_for(1.0)
    silent = {adapters.time_to_ns(m.clock) for m in clock.messages}
    cmd = ros_run.probe.publisher("cmd_vel", Twist)
    answered = [0]
    last = [max(silent)]

    def answer(msg):  # the fake controller: one command per new instant
        t = adapters.time_to_ns(msg.clock)
        if t > last[0]:
            last[0] = t
            answered[0] += 1
            cmd.publish(adapters.twist_msg(0.0, 0.0))

    ros_run.probe.node.create_subscription(Clock, "/clock", answer, CLOCK_QOS)
    ros_run.probe.spin_for(1.0)
    print(f"without commands: {len(silent)} instants in 1 s; answering: {answered[0]} in 1 s")
    assert len(silent) <= 6        # one step per 0.25 s timeout (and the start)
    assert answered[0] >= 100      # as fast as the answers come
    steps = np.diff(sorted({adapters.time_to_ns(m.clock) for m in clock.messages}))
    assert set(steps.tolist()) == {15_000_000}


def test_each_instant_has_its_ground_truth(ros_run):
    clock = ros_run.probe.subscribe("/clock", Clock, CLOCK_QOS)
    truth = ros_run.probe.subscribe("ground_truth", Odometry, 10000)
    ros_run.start("simulator", params={"publish_clock": True, "lockstep": True,
                                       "lockstep_timeout": 0.05})
    ros_run.probe.spin_for(1.0)
    instants = {adapters.time_to_ns(m.clock) for m in clock.messages}

    def poses():
        return {adapters.time_to_ns(m.header.stamp) for m in truth.messages}

    # The truth of an instant goes out right after its /clock: the newest may still be on
    # its way.
    assert ros_run.probe.spin_until(lambda: instants <= poses(), 5.0), instants - poses()
    assert len(instants) > 5


def test_robot_is_held_before_start_time(ros_run):
    truth = ros_run.probe.subscribe("ground_truth", Odometry, 10000)
    cmd = ros_run.probe.publisher("cmd_vel", Twist)
    ros_run.start("simulator", params={"publish_clock": True, "real_time_factor": 1.0,
                                       "clock_start": 1.0, "start_time": 1.8})
    for _ in range(80):
        cmd.publish(adapters.twist_msg(0.5, 0.0))
        ros_run.probe.spin_for(PERIOD)
    stamps = _stamps(truth)
    x = np.array([m.pose.pose.position.x for m in truth.messages])
    print(f"x at {stamps[stamps < 1.8][-1]:.3f} s: {x[stamps < 1.8][-1]}; at {stamps[-1]:.3f} s: "
          f"{x[-1]:.4f}")
    assert np.all(x[stamps < 1.8] == 0.0)
    assert x[-1] > 0.0
