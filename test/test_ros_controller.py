"""The controller node as a process over DDS: parameters, QoS, safety stops, signals.

The test process plays the robot and the reference through a probe node (odometry at
50 Hz on the reference's pose, a transient-local Path), so each behaviour is isolated
from the simulator.
"""

import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.ros.wire import adapters
from support.defaults import CLOCK_TIMEOUT, PERIOD
from support.nodes import LOGGED_AT, logged_ns, wait_log
from support.robots import FakeRobot
from support.watch import state_fields

ROBOT_DELAY = 0.5     # s: the reference starts this long after the fake robot


def _moving(cmds):
    return any(abs(adapters.twist_from_msg(m)[0]) > 0.05 for m in cmds.messages[-5:])


def _start_tracking(ros_run, params=None, **robot):
    ctrl = ros_run.start("controller", params=params or {})
    cmd_type = TwistStamped if (params or {}).get("use_stamped") else Twist
    cmds = ros_run.probe.subscribe("cmd_vel", cmd_type, 1000)
    robot = FakeRobot(ros_run.probe, **{"delay": ROBOT_DELAY, **robot})
    assert ros_run.spin_until(lambda: _moving(cmds), 30.0), "controller never drove"
    return ctrl, cmds, robot


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_publishes_a_zero_command_before_exit(ros_run, sig):
    ctrl, cmds, _ = _start_tracking(ros_run)
    ctrl.send(sig)
    assert ctrl.wait(15.0) == 0, ctrl.log_tail()
    ros_run.probe.spin_for(0.3)
    v, w, _ = adapters.twist_from_msg(cmds.last)
    print(f"{sig.name}: last command ({v}, {w}) after {len(cmds)} commands")
    assert (v, w) == (0.0, 0.0)
    assert "zero command published" in ctrl.log_text()


def test_stale_odometry_gives_zero_within_the_timeout(ros_run):
    ctrl, cmds, robot = _start_tracking(ros_run, params={"odom_timeout": 0.2})
    robot.stop()
    stopped_at = time.monotonic()
    assert ros_run.spin_until(lambda: adapters.twist_from_msg(cmds.last)[:2] == (0.0, 0.0), 5.0)
    delay = time.monotonic() - stopped_at
    print(f"zero command {delay * 1e3:.0f} ms after the odometry stopped (timeout 200 ms, "
          "last sample up to 20 ms before)")
    assert delay < 0.2 + PERIOD + 0.1  # timeout + one tick + scheduling slack
    ctrl.wait_for_log("odometry_stale", 5.0)


@pytest.mark.parametrize("reliability", [ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT],
                         ids=["reliable", "best-effort"])
def test_odometry_publishers_of_either_reliability_are_heard(ros_run, reliability):
    _start_tracking(ros_run, reliability=reliability)


def test_twist_stamped_by_parameter(ros_run):
    _, cmds, _ = _start_tracking(ros_run, params={"use_stamped": True})
    msg = cmds.last
    assert isinstance(msg, TwistStamped) and msg.header.frame_id == "base_link"
    assert abs(adapters.time_to_ns(msg.header.stamp) - time.time_ns()) < 1e9


def test_each_tick_publishes_reference_state_and_diagnostics(ros_run):
    probe = ros_run.probe
    refs = probe.subscribe("reference_sample", Odometry)
    states = probe.subscribe("controller_state", Float64MultiArray)
    diags = probe.subscribe("/diagnostics", DiagnosticArray)
    _, _, robot = _start_tracking(ros_run)
    probe.spin_for(1.0)
    state = adapters.controller_state_from_msg(states.last)
    assert list(state) == list(adapters.STATE_FIELDS)
    assert state["e"] == pytest.approx(robot.behind, abs=0.01)  # the fake robot is 2 cm behind
    assert refs.last.child_frame_id == "reference" and refs.last.twist.twist.linear.x > 0

    def tracking():
        # The fake robot's odometry leaves this process: when a busy machine holds it past
        # odom_timeout, ODOMETRY_STALE is the controller's right answer, so the report
        # looked at is one made while it was tracking.
        found = [v for v in (adapters.diagnostics_values(m, "controller") for _, m in diags.items)
                 if v is not None and v["status"] == "TRACKING"]
        return found[-1] if found else None

    assert probe.spin_until(lambda: tracking() is not None, 10.0)
    values = tracking()
    assert values["_level"] == 0
    assert values["measured_period_s"] == pytest.approx(PERIOD, abs=0.005)
    # One a period (15 ms: 66.7 a second), counted by the ticks' own stamps over 1 s of the
    # controller's time: when this process received them does not enter.
    t0 = state_fields(states.last)["t_ns"]
    assert probe.spin_until(lambda: state_fields(states.last)["t_ns"] > t0 + 1_100_000_000, 10.0)
    stamps = [state_fields(m)["t_ns"] for _, m in states.items]
    n = sum(t0 < t <= t0 + 1_000_000_000 for t in stamps)
    print(f"{n} controller_state messages in 1 s of the controller's time")
    assert round(0.825 / PERIOD) <= n <= round(1.125 / PERIOD)


def test_parameters_carry_descriptions_and_ranges(ros_run):
    ros_run.start("controller")
    desc = ros_run.probe.describe_parameters("controller", ["k1", "period", "controller"])
    assert "Remark 3" in desc["k1"].description
    assert desc["k1"].floating_point_range[0].from_value > 0.0
    assert desc["period"].floating_point_range[0].to_value == 1.0
    assert "stsmc" in desc["controller"].additional_constraints


@pytest.mark.parametrize("changes, reason", [
    ({"k1": -1.0}, "out of range"),
    ({"period": 0.0}, "out of range"),
    ({"k2": 0.0}, "k2 must be non-zero"),
    ({"controller": "pid"}, "controller must be one of"),
], ids=["k1-negative", "period-zero", "k2-zero", "unknown-kind"])
def test_bad_parameter_is_refused_and_the_old_value_kept(ros_run, changes, reason):
    ros_run.start("controller")
    (name, value), = changes.items()
    before = ros_run.probe.get_parameters("controller", [name])[name]
    (result,) = ros_run.probe.set_parameters("controller", changes)
    print(f"{name} = {value!r}: {result.reason}")
    assert not result.successful and reason in result.reason
    assert ros_run.probe.get_parameters("controller", [name])[name] == before


def test_k2_against_the_reference_direction_is_refused(ros_run):
    ros_run.start("controller", params={"k2_sign_rule": False})
    states = ros_run.probe.subscribe("controller_state", Float64MultiArray)
    FakeRobot(ros_run.probe, "backward_circle", delay=ROBOT_DELAY)  # k2 must be < 0
    assert ros_run.spin_until(lambda: len(states) > 0, 20.0)
    ros_run.probe.spin_for(0.3)
    (bad,) = ros_run.probe.set_parameters("controller", {"k2": 5.0})
    (good,) = ros_run.probe.set_parameters("controller", {"k2": -5.0})
    print(f"k2 = 5 for a backward reference: {bad.reason}")
    assert not bad.successful and "wrong sign" in bad.reason
    assert good.successful


def test_limit_change_applies_at_the_next_tick(ros_run):
    _, cmds, _ = _start_tracking(ros_run, behind=0.3)
    (result,) = ros_run.probe.set_parameters("controller", {"v_max": 0.2})
    assert result.successful
    n = len(cmds)
    ros_run.probe.spin_for(0.5)
    later = [adapters.twist_from_msg(m)[0] for m in cmds.messages[n + 2:]]
    assert later and max(abs(v) for v in later) <= 0.2


def test_changing_the_controller_kind_resets_its_state(ros_run):
    ctrl, _, _ = _start_tracking(ros_run, behind=0.05)
    states = ros_run.probe.subscribe("controller_state", Float64MultiArray)
    ros_run.probe.spin_for(1.0)
    assert adapters.controller_state_from_msg(states.last)["int_v"] != 0.0
    (result,) = ros_run.probe.set_parameters("controller", {"controller": "fosmc_bl"})
    assert result.successful
    # The node's own time of the change (its log line) against its ticks' stamps: which
    # states came after it does not depend on when this process took them.
    applied_ns = logged_ns(wait_log(ros_run, ctrl, LOGGED_AT + r"applied controller fosmc_bl "
                                                r"\(state reset\)", 10.0))
    ros_run.probe.spin_for(0.3)
    rows = [state_fields(m) for m in states.messages]
    before = [r for r in rows if r["t_ns"] < applied_ns]
    after = [r for r in rows if r["t_ns"] > applied_ns]
    charged = [r for r in before if r["int_v"] != 0.0]
    print(f"{len(before)} states before the change ({len(charged)} with int_v != 0), "
          f"{len(after)} after it, int_v, int_w after: "
          f"{sorted({(r['int_v'], r['int_w']) for r in after})}")
    assert charged          # (a tick due just before the change may run after it: at zero)
    assert len(after) >= 10 and all(r["int_v"] == 0.0 and r["int_w"] == 0.0 for r in after)


def test_bad_parameter_type_at_start_is_a_one_line_error(ros_run):
    ctrl = ros_run.start("controller", params={"k1": "high"}, wait=False)
    assert ctrl.wait(30.0) == 2
    assert "cannot start" in ctrl.log_text() and "Traceback" not in ctrl.log_text()


# --- lockstep: the instant and its odometry ----------------------------------------------

LOCKSTEP_T0_NS = 1_500_000_000   # a multiple of the period: the node's timer is due there
ODOM_LATE_S = 0.05               # the odometry of an instant comes this long after it


class LockstepProbe:
    """The simulator's side of the lockstep, played by the probe: per instant ``t`` the
    instant ``[t, t]`` on ``lockstep``, ``/clock`` t and the odometry stamped ``t`` of a
    robot on C1 (the reference due from the first instant), in a chosen order; then it
    waits for the tick's ``controller_state``."""

    def __init__(self, ros_run) -> None:
        from rosgraph_msgs.msg import Clock as ClockMsg
        from std_msgs.msg import Int64MultiArray

        from dwmr_stsmc.ros.wire import qos

        self.run, self.probe = ros_run, ros_run.probe
        self.ctrl = ros_run.start("controller", params={
            "use_sim_time": True, "lockstep": True, "use_stamped": True,
            "diagnostics_period": 0.0})
        self.states = self.probe.subscribe("controller_state", Float64MultiArray, 10000)
        self.diags = self.probe.subscribe("/diagnostics", DiagnosticArray, 10000)
        self._instant_msg = Int64MultiArray
        self.instant_pub = self.probe.publisher("lockstep", Int64MultiArray, qos.LOCKSTEP)
        self._clock_msg = ClockMsg
        self.clock_pub = self.probe.publisher("/clock", ClockMsg, qos.CLOCK)
        self.robot = FakeRobot(self.probe, rate=None, start_ns=LOCKSTEP_T0_NS)
        wait_log(ros_run, self.ctrl, r"reference: \d+ poses", 20.0)
        # The controller's time source (its instants; /clock before this package had them)
        # and its odometry reach it.
        assert ros_run.spin_until(lambda: self.probe.count_subscribers("odom") >= 1 and (
            self.probe.count_subscribers("lockstep") + self.probe.count_subscribers("/clock"))
            >= 1, 20.0), ros_run.logs()
        self.probe.spin_for(0.5)   # (the publishers' side of the match too)
        self.k = 0

    def rows(self) -> dict:
        """The ticks' controller_state by time."""
        return {row["t_ns"]: row for row in map(state_fields, self.states.messages)}

    def instant(self, *, instant_first: bool, odometry: bool = True,
                timeout: float = 5.0) -> int:
        t = LOCKSTEP_T0_NS + self.k * round(PERIOD * 1e9)
        self.k += 1
        clock = self._clock_msg()
        clock.clock = adapters.ns_to_time(t)
        if not instant_first and odometry:
            self.robot.publish(t)
        self.instant_pub.publish(self._instant_msg(data=[t, t]))
        self.clock_pub.publish(clock)
        if instant_first and odometry:
            self.probe.spin_for(ODOM_LATE_S)
            self.robot.publish(t)
        assert self.run.spin_until(lambda: t in self.rows(), timeout), \
            f"no tick at {t * 1e-9:.3f} s\n{self.run.logs()}"
        return t


def test_lockstep_ticks_on_the_odometry_of_its_instant_whatever_comes_first(ros_run):
    """DDS can deliver the lockstep instant before the odometry the simulator sent ahead of
    it (two writers, each repairing its own losses): the tick for ``t`` still runs on the
    odometry stamped ``t`` (odom_age 0), not on the previous instant's (15 ms)."""
    play = LockstepProbe(ros_run)
    normal = [play.instant(instant_first=False) for _ in range(15)]
    reordered = [play.instant(instant_first=True) for _ in range(25)]
    rows = play.rows()
    ages = {t: rows[t]["odom_age"] for t in normal[1:] + reordered}
    print(f"odom_age of {len(ages)} ticks, {len(reordered)} with the instant "
          f"{ODOM_LATE_S * 1e3:.0f} ms before its odometry: {sorted(set(ages.values()))}")
    assert set(ages.values()) == {0.0}
    play.probe.spin_for(0.3)     # the last tick's /diagnostics, published after its state
    values = adapters.diagnostics_values(play.diags.last, "controller")
    assert values["lockstep_instants_held"] >= len(reordered)
    assert values["lockstep_odometry_timeouts"] == 0 and values["status"] == "TRACKING"


def test_lockstep_instant_without_its_odometry_goes_on_after_the_wait(ros_run):
    """An instant whose odometry never comes sets the time after LOCKSTEP_ODOM_WAIT_S of
    wall time (warned and counted); the clock watchdog does not fire meanwhile."""
    from dwmr_stsmc.ros.nodes.controller import LOCKSTEP_ODOM_WAIT_S

    play = LockstepProbe(ros_run)
    for _ in range(5):
        play.instant(instant_first=False)
    log_at = len(play.ctrl.log_text())
    sent = time.monotonic()
    t = play.instant(instant_first=True, odometry=False,
                     timeout=LOCKSTEP_ODOM_WAIT_S + CLOCK_TIMEOUT + 5.0)
    waited = time.monotonic() - sent
    play.instant(instant_first=True)                         # and on it goes
    line = wait_log(ros_run, play.ctrl, r"no odometry stamped [^\n]*ticking without it", 5.0,
                    since=log_at)
    row = play.rows()[t]
    values = adapters.diagnostics_values(play.diags.last, "controller")
    print(f"tick at {t * 1e-9:.3f} s after {waited:.2f} s, odom_age {row['odom_age']:g} s; "
          f"'{line.group(0)}'")
    assert LOCKSTEP_ODOM_WAIT_S <= waited < LOCKSTEP_ODOM_WAIT_S + 2.0
    assert row["odom_age"] == pytest.approx(PERIOD)         # the previous instant's
    assert values["lockstep_odometry_timeouts"] == 1
    # no clock watchdog while the instant waited (its zero would reset the controller)
    assert "clock_lost" not in play.ctrl.log_text()[log_at:line.start()]
