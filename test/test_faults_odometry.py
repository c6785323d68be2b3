"""Faults of the odometry, injected into a running controller node over DDS.

The test process is the robot (``support.robots.FakeRobot``: odometry at 50 Hz, 2 cm
behind the C1 reference, so the controller drives with non-zero commands). Figures are
printed; run with ``pytest -s`` to see them.
"""

import math

import pytest

from support.defaults import ODOM_TIMEOUT, PERIOD
from support.nodes import ros_runs
from support.robots import start_tracking
from support.watch import finite_and_limited, median_max

REPEATS = 8          # odometry stops measured
BURST_S = 0.8        # bad odometry only, longer than the timeout and than LATE_S
LATE_S = 0.5         # "very late": stamped this long before it is sent


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with ros_runs(tmp_path_factory.mktemp("faults_odometry")) as run:
        _, watch, robot = start_tracking(run, timeout=30.0)
        yield run, watch, robot


def _track(run, watch, robot, seconds=0.3):
    """Good odometry until the controller drives again, then ``seconds`` more."""
    robot.fault = None
    assert run.spin_until(watch.moving, 5.0), "the controller does not track good odometry"
    run.probe.spin_for(seconds)


def _silence(now_ns, good):
    return None


def test_zero_command_within_one_tick_of_the_odometry_timeout(rig):
    run, watch, robot = rig
    delays, ages, received, before_stop = [], [], [], []
    for _ in range(REPEATS):
        _track(run, watch, robot)
        robot.fault = _silence
        last_good_ns = max(t for t, kind in robot.published if kind == "good")
        assert run.spin_until(
            lambda last_good_ns=last_good_ns: watch.first_zero_after(last_good_ns) is not None,
            3.0)
        received.append((watch.first_zero_after(last_good_ns) - last_good_ns) * 1e-9)

        def stale(last_good_ns=last_good_ns):
            return [(s["t_ns"], s["odom_age"]) for s in watch.state_rows()
                    if s["t_ns"] > last_good_ns and s["v_cmd"] == 0.0]
        assert run.spin_until(stale, 2.0)
        tick_ns, age = stale()[0]
        # Timed by the controller's own stopping tick: what this process receives also
        # carries its own lag under load (CI: 263 ms received for a tick at 208 ms).
        delays.append((tick_ns - last_good_ns) * 1e-9)
        ages.append(age)
        # The tick before it, by stamp: still within the timeout, or a tick that should
        # have stopped did not (how late the ticks come is the machine's, not the test's).
        prev_ns = max(s["t_ns"] for s in watch.state_rows() if s["t_ns"] < tick_ns)
        before_stop.append((prev_ns - last_good_ns) * 1e-9)
    med, worst = median_max(delays)
    age_med, age_worst = median_max(ages)
    print(f"odometry stop -> first zero command over {REPEATS} runs (timeout {ODOM_TIMEOUT} s, "
          f"period {PERIOD} s): the stopping tick after median {med * 1e3:.1f} ms, max "
          f"{worst * 1e3:.1f} ms (received here after median "
          f"{median_max(received)[0] * 1e3:.1f} ms, max {median_max(received)[1] * 1e3:.1f} ms); "
          f"odometry age at the stopping tick median {age_med * 1e3:.1f} ms, max "
          f"{age_worst * 1e3:.1f} ms; the tick before it at most "
          f"{max(before_stop) * 1e3:.1f} ms after the last odometry")
    assert min(delays) > ODOM_TIMEOUT, "stopped before the timeout"
    assert max(before_stop) <= ODOM_TIMEOUT, "a tick past the timeout did not stop"
    assert ages == pytest.approx(delays, abs=1e-6)     # it stopped on the last good sample


# --- bad odometry: each a function (now_ns, good message) -> the message sent instead ------

def nan_position(now_ns, good):
    good.pose.pose.position.x = math.nan
    return good


def inf_velocity(now_ns, good):
    good.twist.twist.linear.x = math.inf
    return good


def non_unit_quaternion(now_ns, good):
    q = good.pose.pose.orientation
    q.x, q.y, q.z, q.w = 0.0, 0.0, 0.5, 0.5       # norm 0.71
    return good


def _restamp(msg, t_ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    return msg


def stamp_backwards(robot):
    state = {"t": None}

    def stamp_backwards(now_ns, good):
        last = robot.last_good.header.stamp
        state["t"] = (state["t"] or last.sec * 1_000_000_000 + last.nanosec) - 10_000_000
        return _restamp(good, state["t"])
    return stamp_backwards


def duplicate(robot):
    def duplicate(now_ns, good):
        return robot.last_good
    return duplicate


def very_late(now_ns, good):
    return _restamp(good, now_ns - int(LATE_S * 1e9))


def from_the_future(now_ns, good):
    return _restamp(good, now_ns + 5_000_000_000)


# The reasons each is counted under on /diagnostics (odom_rejected_<reason>), the first
# always: a stale stamp repeated counts as "late" once it is older than odom_timeout.
REASONS = {"nan-position": ("invalid",), "inf-velocity": ("invalid",),
           "non-unit-quaternion": ("invalid",), "stamp-backwards": ("not_newer", "late"),
           "duplicate": ("not_newer", "late"), "very-late": ("late",),
           "from-the-future": ("future",)}
FAULTS = {"nan-position": lambda robot: nan_position,
          "inf-velocity": lambda robot: inf_velocity,
          "non-unit-quaternion": lambda robot: non_unit_quaternion,
          "stamp-backwards": stamp_backwards,
          "duplicate": duplicate,
          "very-late": lambda robot: very_late,
          "from-the-future": lambda robot: from_the_future}


@pytest.fixture(scope="module")
def bursts(rig):
    """Each fault alone for BURST_S after good data, then good data again; per fault:
    rejected-count increase, messages sent, commands, statuses, resume delay."""
    run, watch, robot = rig
    out = {}
    for name, make in FAULTS.items():
        _track(run, watch, robot)
        before = watch.last_diagnostics()
        robot.fault = make(robot)
        start_ns = robot.published[-1][0]
        n0 = len(robot.published)
        run.probe.spin_for(BURST_S)
        robot.fault = None
        sent = sum(1 for _, kind in robot.published[n0:] if kind != "good")
        burst_end_ns = max(t for t, kind in robot.published if kind != "good")
        resumed = run.spin_until(
            lambda burst_end_ns=burst_end_ns: watch.first_moving_after(burst_end_ns) is not None,
            3.0)
        run.probe.spin_for(0.2)
        good_ns = min(t for t, kind in robot.published if kind == "good" and t > burst_end_ns)
        # The controller's own ticks after the first good message was sent: how many it
        # took to drive again, whenever this process happened to receive them.
        ticks = [r for r in watch.state_rows() if r["t_ns"] > good_ns]
        moving = next((k for k, r in enumerate(ticks) if r["v_cmd"] != 0.0), None)
        resume_ticks = moving + 1 if resumed and moving is not None else math.inf
        resume_s = (ticks[moving]["t_ns"] - good_ns) * 1e-9 if resume_ticks < math.inf \
            else math.inf
        after = watch.last_diagnostics()
        out[name] = {"rejected": after["odom_rejected"] - before["odom_rejected"],
                     "by_reason": {k[len("odom_rejected_"):]: after[k] - before[k]
                                   for k in after if k.startswith("odom_rejected_")
                                   and after[k] != before[k]},
                     "sent": sent, "cmds": watch.commands(start_ns),
                     "statuses": watch.statuses(start_ns), "resume_s": resume_s,
                     "resume_ticks": resume_ticks,
                     "zero_during": watch.first_zero_after(start_ns) is not None
                     and watch.first_zero_after(start_ns) < burst_end_ns,
                     "last_status": watch.last_diagnostics()["status"]}
    return out


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_bad_odometry_is_ignored_and_counted_on_diagnostics(bursts, fault):
    b = bursts[fault]
    print(f"{fault}: {b['sent']} sent, odom_rejected +{b['rejected']:.0f} on /diagnostics "
          f"({', '.join(f'{k} +{v:.0f}' for k, v in b['by_reason'].items())})")
    assert b["sent"] > 0 and b["rejected"] == b["sent"]
    reasons = REASONS[fault]
    assert reasons[0] in b["by_reason"] and set(b["by_reason"]) <= set(reasons)


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_bad_odometry_leaves_the_command_finite_and_within_limits(bursts, fault):
    assert finite_and_limited(bursts[fault]["cmds"])


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_bad_odometry_alone_stops_the_robot_as_no_odometry_would(bursts, fault):
    b = bursts[fault]
    assert b["zero_during"] and "ODOMETRY_STALE" in b["statuses"], b["statuses"]


@pytest.mark.parametrize("fault", list(FAULTS), ids=list(FAULTS))
def test_tracking_resumes_when_good_odometry_returns(bursts, fault):
    """Driving again at the first tick after the first good message arrives: at most the
    second tick stamped after it was sent (the first may come before it arrives)."""
    b = bursts[fault]
    print(f"{fault}: driving again at tick {b['resume_ticks']} after the first good message, "
          f"stamped {b['resume_s'] * 1e3:.1f} ms after it was sent")
    assert b["resume_ticks"] <= 2 and b["last_status"] == "TRACKING"
