"""Processes that stop: the controller on SIGINT, SIGTERM and SIGKILL; the simulator restarting.

SIGINT and SIGTERM: the controller's last word is a zero command. SIGKILL leaves no last
word: the simulator's watchdog (the Powerbot firmware's, 0.5 s without a command) must
bring the robot to rest. A simulator (the robot's driver) that dies and comes back: the
controller stops on stale odometry and resumes on the new one, without a restart.
"""

import re
import signal
import time

import numpy as np
import pytest
from nav_msgs.msg import Odometry

from dwmr_stsmc.core.plant import PowerbotParams
from dwmr_stsmc.ros.wire import adapters
from support.defaults import ODOM_PERIOD, ODOM_TIMEOUT, PERIOD, WATCHDOG_S
from support.nodes import LOGGED_AT, logged_ns, ros_runs, start_pose, wait_log
from support.robots import start_tracking, yaw_of
from support.watch import Watch, median_max

REPEATS = 3
SIGNAL_BOUND_S = 0.1   # runtime's spin loop notices a signal within 50 ms, then one publish
# Watchdogs of the drivers this package sits on or beside (the bound is compared to them).
WATCHDOGS_S = {"ros2aria": 1.0, "RosAria": 0.6, "diff_drive_controller": 0.5}
_P = PowerbotParams()
A_MAX = 2.0 * _P.torque_max / (_P.wheel_radius * _P.mass)   # m/s^2 at the torque limit
LOG_TIME = r"\[(\d+)\.(\d+)\]"
DISCOVERY_BOUND_S = 10.0  # a restarted participant is discovered in 1-3 s here (Fast DDS)


@pytest.fixture(scope="module")
def signalled(tmp_path_factory):
    """For each signal, REPEATS controllers driving, signalled: (delay to the zero command,
    whether it was the last command, exit code, log)."""
    out = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        runs = []
        for k in range(REPEATS):
            with ros_runs(tmp_path_factory.mktemp(f"{sig.name}{k}")) as run:
                ctrl, watch, _ = start_tracking(run)
                run.probe.spin_for(0.2)
                sent_ns = time.time_ns()
                ctrl.send(sig)
                run.probe.spin_until(lambda ctrl=ctrl: not ctrl.running, 10.0)
                code = ctrl.wait(5.0)
                run.probe.spin_for(0.3)
                zero_ns = watch.first_zero_after(sent_ns)
                last = adapters.twist_from_msg(watch.cmds.last)[:2]
                said = re.search(LOGGED_AT + rf"stopped \({sig.name}\): zero command published",
                                 ctrl.log_text())
                runs.append({"delay": (logged_ns(said) - sent_ns) * 1e-9 if said else np.inf,
                             "received": (zero_ns - sent_ns) * 1e-9 if zero_ns else np.inf,
                             "last_is_zero": last == (0.0, 0.0), "code": code,
                             "log": ctrl.log_text()})
        out[sig.name] = runs
    return out


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_publishes_a_zero_command_before_exit(signalled, sig):
    runs = signalled[sig]
    med, worst = median_max([r["delay"] for r in runs])
    received = max(r["received"] for r in runs)
    print(f"{sig} while driving, {len(runs)} runs: zero command published (the controller's "
          f"log) median {med * 1e3:.1f} ms, max {worst * 1e3:.1f} ms after the signal, "
          f"received here at most {received * 1e3:.1f} ms after; exit codes "
          f"{[r['code'] for r in runs]}")
    assert all(r["last_is_zero"] for r in runs)
    # The controller's own time of its zero command, against the strictest driver watchdog
    # with room to spare. Where this process received it is printed, not held: it carries
    # this process's lag on a busy machine (0.77 s once in CI, the controller's log
    # saying it had published within the bound).
    assert worst <= SIGNAL_BOUND_S < min(WATCHDOGS_S.values())
    assert all(r["code"] == 0 and f"stopped ({sig}): zero command published" in r["log"]
               for r in runs)


def _log_ns(match) -> int:
    return int(match.group(1)) * 1_000_000_000 + int(match.group(2).ljust(9, "0")[:9])


@pytest.fixture
def closed_loop(tmp_path, request):
    """Simulator (node clock = wall), reference C1 and controller as processes, tracking;
    ``request.param``: the controller's parameters."""
    with ros_runs(tmp_path) as run:
        sim = run.start("simulator", params=start_pose("C1"))
        ctrl = run.start("controller", params=getattr(request, "param", None) or {})
        watch = Watch(run.probe)
        truth = run.probe.subscribe("ground_truth", Odometry, 100000)
        # The reference starts its clock when published: publish it only once the controller
        # hears the robot, or a slow discovery on a loaded machine leaves the robot behind a
        # moving reference (and dist_stop stops it) before the test begins.
        wait_log(run, ctrl, r"first odometry received", 30.0)
        run.start("reference", params={"trajectory": "C1", "start_delay": 1.0,
                                       "horizon": 120.0})
        wait_log(run, ctrl, r"tracking: tracking the reference", 30.0)
        assert run.spin_until(lambda: watch.moving() and len(truth) > 0, 30.0), run.logs()
        run.probe.spin_for(0.3)
        assert watch.moving() and watch.last_diagnostics().get("status") == "TRACKING", \
            run.logs()
        yield run, sim, ctrl, watch, truth


def test_sigkill_of_the_controller_leaves_the_watchdog_to_stop_the_robot(closed_loop):
    run, sim, ctrl, watch, truth = closed_loop
    run.probe.spin_for(2.5)           # past the ramp-in: 0.5 m/s, pi/10 rad/s
    log_at = len(sim.log_text())
    ctrl.kill()
    assert ctrl.wait(5.0) == -signal.SIGKILL
    match = wait_log(run, sim, LOG_TIME + r"[^\n]*robot commanded to rest \(watchdog\)", 3.0,
                     since=log_at)
    run.probe.spin_for(1.2)
    # The controller's own stamp of its last tick (not when this process received it).
    last_cmd_ns = max(r["t_ns"] for r in watch.state_rows())
    engaged_s = (_log_ns(match) - last_cmd_ns) * 1e-9
    t = np.array([adapters.time_to_ns(m.header.stamp) for m in truth.messages])
    v = np.array([m.twist.twist.linear.x for m in truth.messages])
    w = np.array([m.twist.twist.angular.z for m in truth.messages])
    xy = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for m in truth.messages])
    before = v[(t > last_cmd_ns - 0.3e9) & (t <= last_cmd_ns)].mean()
    after = t > last_cmd_ns
    falling = after & (t >= _log_ns(match))
    half = t[after & (np.abs(v) < 0.5 * before)]
    to_half_s = (half[0] - last_cmd_ns) * 1e-9
    slow = t[after & (np.abs(v) < 0.2 * before)]
    to_20pct_s = (slow[0] - last_cmd_ns) * 1e-9 if slow.size else np.inf
    travelled = float(np.sum(np.hypot(*np.diff(xy[after], axis=0).T)))
    at_one_s = float(np.abs(v[after & (t > last_cmd_ns + 1.0e9)]).max())
    print(f"controller SIGKILLed at {before:.2f} m/s: watchdog commanded rest (logged) "
          f"{engaged_s * 1e3:.1f} ms after the last tick (timeout {WATCHDOG_S} s; ros2aria "
          f"{WATCHDOGS_S['ros2aria']} s, RosAria {WATCHDOGS_S['RosAria']} s, diff_drive_controller "
          f"{WATCHDOGS_S['diff_drive_controller']} s); speed halved after {to_half_s:.3f} s, "
          f"below 20 % after {to_20pct_s:.3f} s, "
          f"{at_one_s:.3f} m/s 1 s after; {travelled:.2f} m driven after the last command")
    # Judged on the nodes' own stamps, not on when this process received the last command
    # (it lags, or is starved, under load): from the controller's last tick to the
    # simulator's own log time of its watchdog. Never before the timeout; after it, the
    # simulator's own lateness (44 ms with both cores taken) adds: within RosAria's 0.6 s.
    # (The plant's speed is not the judge of when: the tracking's ripple can exceed any
    # small margin below the speed before the kill.)
    assert WATCHDOG_S < engaged_s <= WATCHDOGS_S["RosAria"], engaged_s
    # From the watchdog on, the robot only slows down (the velocity loop of (7) drives it
    # to the zero command; its slow pole at 1.4 rad/s leaves a tail).
    assert np.all(np.diff(np.abs(v[falling])) <= 1e-9)
    assert np.all(np.diff(np.abs(w[falling])) <= 1e-9)
    # Braking from v0 to v0 / 2 at the torque limit takes 0.5 v0 / a_max; the velocity loop
    # gets there within a quarter more (the turn shares the torque) and a 50 ms margin, in
    # plant time from the braking's start. (Below 20 % the loop's slow pole decides:
    # printed, not held to a bound.)
    assert to_half_s - engaged_s <= 1.25 * 0.5 * before / A_MAX + 0.05


# The new simulator's odometry reaches the controller once DDS discovery is done (0.5-3 s
# on this shared machine), the reference moving on meanwhile: a dist_stop of 5 m lets the
# controller resume from where the robot is, which is the behaviour under test.
@pytest.mark.parametrize("closed_loop", [{"dist_stop": 5.0}], indirect=True, ids=["dist_stop-5m"])
def test_controller_recovers_from_a_simulator_restart_without_a_restart(closed_loop):
    run, sim, ctrl, watch, truth = closed_loop
    run.probe.spin_for(0.5)
    pid = ctrl.pid
    sim.kill()
    assert sim.wait(5.0) == -signal.SIGKILL
    killed_ns = time.time_ns()
    assert run.spin_until(lambda: watch.first_zero_after(killed_ns) is not None, 3.0)
    # What was sent may still be queued here (this process takes one message a wait, and in
    # CI it was 0.8 s behind): take it all, then time the stop by the controller's own tick
    # stamp against the simulator's last stamp, not by when this process read them.
    run.probe.spin_for(0.5)
    # The simulator publishes odometry (nominal profile: every 5 ms) with the ground truth.
    last_odom_ns = max(adapters.time_to_ns(m.header.stamp) for m in truth.messages)
    stop_ns = watch.first_zero_tick_after(last_odom_ns)
    stop_s = (stop_ns - last_odom_ns) * 1e-9
    # The age of the odometry the controller held at that tick: killed between the two,
    # the simulator's last ground truth can be one odometry sample newer than its last
    # odometry (a stop 199.5 ms after the last ground truth, at an age of 204.5 ms).
    stop_age = next(r["odom_age"] for r in watch.state_rows() if r["t_ns"] == stop_ns)
    ref = watch.refs.last                      # where the reference is now: the robot restarts
    p = ref.pose.pose                          # there (as a driver restarts at its odometry)
    log_at = len(ctrl.log_text())
    sim2 = run.start("simulator", name="simulator2", params={
        "x0": p.position.x, "y0": p.position.y,
        "theta0": yaw_of(p.orientation)})
    ready_ns = time.time_ns()
    n_truth = len(truth)
    assert run.spin_until(lambda: len(truth) > n_truth, 10.0)
    heard_s = (truth.items[n_truth][0] - ready_ns) * 1e-9
    wait_log(run, ctrl, r"tracking: tracking the reference", 10.0, since=log_at)
    assert run.spin_until(lambda: watch.first_moving_after(ready_ns) is not None, 5.0)
    resume_s = (watch.first_moving_after(ready_ns) - ready_ns) * 1e-9
    run.probe.spin_for(1.0)
    e = watch.state_rows(watch.first_moving_after(ready_ns))[0]["e"]
    print(f"simulator SIGKILLed: controller at zero {stop_s * 1e3:.1f} ms after its last "
          f"ground truth, its odometry {stop_age * 1e3:.1f} ms old (timeout {ODOM_TIMEOUT} "
          f"s); a new simulator ready: "
          f"driving again {resume_s * 1e3:.0f} ms later (e = {e:.2f} m; this process heard "
          f"its first ground truth {heard_s * 1e3:.0f} ms after ready), same controller process")
    assert ctrl.pid == pid and ctrl.running and sim2.running
    assert ODOM_TIMEOUT < stop_age <= ODOM_TIMEOUT + PERIOD + 0.01
    assert ODOM_TIMEOUT - ODOM_PERIOD < stop_s <= ODOM_TIMEOUT + PERIOD + 0.01
    assert resume_s <= DISCOVERY_BOUND_S
    assert watch.last_diagnostics()["status"] == "TRACKING"
    assert watch.moving()


STARTER = """
import sys, time
from pathlib import Path
from dwmr_stsmc.ros.process.procs import NodeGroup, Zygote
from dwmr_stsmc.ros.process.rosenv import claim_domain_id
zygote = Zygote() if sys.argv[2] == "zygote" else None
group = NodeGroup(Path(sys.argv[1]), claim_domain_id(), zygote=zygote)
node = group.start("simulator")
node.wait_ready(60.0)
print(node.pid, *([zygote._proc.pid] if zygote else []), flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize("start", ["process", "zygote"])
def test_nodes_stop_when_the_process_that_started_them_is_killed(tmp_path, start):
    """A tool SIGKILLed mid-run (no chance to stop its nodes) does not leave them running in
    their own sessions: the kernel sends each SIGTERM (runtime.stop_with_parent), and the
    node exits as on any SIGTERM. Forked from a zygote (dwmr experiment), the zygote reads
    end-of-file and ends, and the kernel sends its node SIGTERM."""
    import os
    import subprocess
    import sys

    starter = subprocess.Popen([sys.executable, "-c", STARTER, str(tmp_path), start],
                               stdout=subprocess.PIPE, text=True)
    pids = []
    try:
        pids = [int(p) for p in starter.stdout.readline().split()]
        starter.kill()
        starter.wait(10.0)
        killed = time.monotonic()
        while time.monotonic() - killed < 10.0 and any(map(_alive, pids)):
            time.sleep(0.05)
        gone_s = time.monotonic() - killed
        log = (tmp_path / "simulator.log").read_text()
        print(f"starter SIGKILLed: its simulator (pid {pids[0]}; {start}) gone "
              f"{gone_s * 1e3:.0f} ms later; its log ends: {log.strip().splitlines()[-1]}")
        assert gone_s < 10.0, f"{pids} outlived their starter"
        assert "stopped (SIGTERM)" in log
    finally:
        starter.kill()
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
