"""Both cores kept busy by another process while the closed loop runs on wall-clock time.

Simulator (following the wall clock, odometry every 5 ms), reference C1 and controller run
as processes; a hog process (two busy workers at the default priority, which stops by
itself after ``HOG_S``) keeps both cores of this machine busy. Meanwhile the simulator is
frozen (SIGSTOP) for ``STALL_S`` ``STALLS`` times, a stalled driver: the controller must stop
on stale odometry each time. Figures from the controller's own tick times
(``controller_state``) and the simulator's stamps, not from when this process reads them.

The issue asks for 60 s; the suite runs ``RUN_S`` = 20 s (``DWMR_FAULTS_CPU_S=60`` runs the
full length, ``DWMR_FAULTS_CPU_PRIORITY=50`` gives the controller SCHED_FIFO; the figures
of those runs are in docs/reliability.md).
"""

import os
import signal
import time

import numpy as np
import psutil
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.ros.wire import adapters
from dwmr_stsmc.testing.cpu_hog import start_hog, stop_hog
from support.defaults import ODOM_TIMEOUT, PERIOD, V_MAX, W_MAX
from support.nodes import RosRun, start_pose, wait_log
from support.watch import state_fields

RUN_S = float(os.environ.get("DWMR_FAULTS_CPU_S", "20"))
PRIORITY = int(os.environ.get("DWMR_FAULTS_CPU_PRIORITY", "0"))   # the controller's SCHED_FIFO
HOG_S = RUN_S + 3.0
STALLS = max(1, int(RUN_S // 6))
STALL_S = 0.4
WORKERS = 2

@pytest.fixture(scope="module")
def loaded_run(tmp_path_factory):
    run = RosRun(tmp_path_factory.mktemp("faults_cpu"))
    hog = None
    try:
        sim = run.start("simulator", params=start_pose("C1"))
        run.start("reference", params={"trajectory": "C1", "start_delay": 1.0,
                                       "horizon": RUN_S + 30.0})
        ctrl = run.start("controller", params={"realtime_priority": PRIORITY})
        # Raw subscriptions: this process is starved too, and must not fall so far behind
        # that the publishers' queues (100 deep) drop what it has not taken yet.
        states = run.probe.subscribe("controller_state", Float64MultiArray, 100_000, raw=True)
        diags = run.probe.subscribe("/diagnostics", DiagnosticArray, 100_000, raw=True)
        wait_log(run, ctrl, r"tracking: tracking the reference", 30.0)
        assert run.probe.spin_until(lambda: len(states) and len(diags), 30.0), run.logs()
        hog = start_hog(WORKERS, HOG_S)
        hog_ps = psutil.Process(hog.pid)
        run.probe.spin_for(1.0)
        cpu0 = sum(sum(p.cpu_times()[:2]) for p in [hog_ps, *hog_ps.children()])
        psutil.cpu_percent(None)          # system-wide busy time from here on
        t0_ns = time.time_ns()
        wall0 = time.monotonic()
        stalls = []
        for _ in range(STALLS):
            run.probe.spin_for(RUN_S / STALLS - STALL_S - 0.6)
            stall_ns = time.time_ns()
            sim.send(signal.SIGSTOP)
            run.probe.spin_for(STALL_S)
            sim.send(signal.SIGCONT)
            stalls.append(stall_ns)
            run.probe.spin_for(0.6)
        wall = time.monotonic() - wall0
        procs = [hog_ps, *hog_ps.children()]
        cpu1 = sum(sum(p.cpu_times()[:2]) for p in procs if p.is_running())
        busy = psutil.cpu_percent(None) / 100.0
        end_ns = time.time_ns()
        assert hog.poll() is None, "the hog ended before the run"
        run.probe.spin_for(0.5)
        rows = [state_fields(deserialize_message(raw, Float64MultiArray))
                for _, raw in states.items]
        rows = [r for r in rows if t0_ns <= r["t_ns"] <= end_ns]
        statuses = []                     # (stamp ns, status) of the controller's reports
        for _, raw in diags.items:
            msg = deserialize_message(raw, DiagnosticArray)
            values = adapters.diagnostics_values(msg, "controller")
            if values:
                statuses.append((adapters.time_to_ns(msg.header.stamp), values["status"]))
                diag = values
        yield {"states": rows, "stalls": stalls, "diag": diag, "statuses": statuses,
               "hog_cores": (cpu1 - cpu0) / wall, "busy": busy}
    finally:
        if hog is not None:
            stop_hog(hog)
        print(run.logs())
        run.close()


def test_the_loop_keeps_its_ticks_under_full_cpu_load(loaded_run):
    """Every tick comes, by the controller's own stamps, with both cores taken. How close
    to its period each comes depends on what else the machine runs: a figure printed here
    and held by ``dwmr bench ros --hog 2`` (p99 <= half a period), not a bound of the suite."""
    t = np.array([s["t_ns"] * 1e-9 for s in loaded_run["states"]])
    dev = np.abs(np.diff(t) - PERIOD)
    p50, p99 = np.percentile(dev, (50, 99))
    d = loaded_run["diag"]
    print(f"{RUN_S:.0f} s with both cores busy (CPU {loaded_run['busy']:.0%} busy, the hog "
          f"using {loaded_run['hog_cores']:.2f} of {psutil.cpu_count()} cores): "
          f"{t.size} ticks, |period - 15 ms| p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms, "
          f"max {dev.max() * 1e3:.2f} ms; the controller's own /diagnostics (ticks while "
          f"tracking): p99 {d.get('period_dev_p99_ms', float('nan')):.2f} ms, tick-to-publish "
          f"p99 {d.get('tick_to_publish_p99_ms', float('nan')):.2f} ms")
    assert loaded_run["busy"] >= 0.95, "the machine was not kept busy"
    assert t.size >= 0.95 * RUN_S / PERIOD


def test_no_tick_under_load_moves_the_robot_on_stale_odometry(loaded_run):
    states = loaded_run["states"]
    stale = [s for s in states if not s["odom_age"] <= ODOM_TIMEOUT]
    moving_on_stale = [s for s in stale if s["v_cmd"] != 0.0 or s["w_cmd"] != 0.0]
    v = np.array([s["v_cmd"] for s in states])
    w = np.array([s["w_cmd"] for s in states])
    print(f"{len(stale)} ticks on odometry older than {ODOM_TIMEOUT} s (or none), "
          f"{len(moving_on_stale)} of them with a non-zero command")
    assert stale and not moving_on_stale
    assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= V_MAX)
    assert np.all(np.isfinite(w)) and np.all(np.abs(w) <= W_MAX)


def test_every_stalled_driver_is_stopped_in_time_under_load(loaded_run):
    """The odometry each tick used was stamped t - odom_age: the first zero command after a
    stall began, and the newest odometry any tick before it used (the stall reaches the
    driver a little after it is sent), give the stop's delay."""
    delays, before_stop = [], []
    states = loaded_run["states"]
    t = np.array([s["t_ns"] for s in states], dtype=float)
    used = np.array([s["t_ns"] - s["odom_age"] * 1e9 for s in states])
    zero = np.array([s["v_cmd"] == 0.0 and s["w_cmd"] == 0.0 for s in states])
    stopped_already = []
    for stall_ns in loaded_run["stalls"]:
        if zero[t < stall_ns][-1]:        # not driving when the driver stalled: say why
            stopped_already.append(next(st for ts, st in reversed(loaded_run["statuses"])
                                        if ts < stall_ns))
            continue
        first_zero = t[(t > stall_ns) & zero]
        if not first_zero.size:
            delays.append(np.inf)
            continue
        last_odom = used[(t < first_zero[0]) & np.isfinite(used)].max()
        delays.append((first_zero[0] - last_odom) * 1e-9)
        # The tick before the stop, still within the timeout: the stop came at the first tick
        # past it, however late the starved ticks came.
        before_stop.append((t[t < first_zero[0]].max() - last_odom) * 1e-9)
    print(f"{len(loaded_run['stalls'])} driver stalls of {STALL_S} s under load: zero command "
          f"{', '.join(f'{d * 1e3:.1f}' for d in delays)} ms after the last odometry "
          f"(timeout {ODOM_TIMEOUT} s), the tick before it "
          f"{', '.join(f'{d * 1e3:.1f}' for d in before_stop)} ms; already stopped at "
          f"{len(stopped_already)} ({', '.join(stopped_already)})")
    assert delays and len(before_stop) == len(delays), "a stall never stopped"
    assert all(d > ODOM_TIMEOUT for d in delays), "stopped before the timeout"
    assert all(d <= ODOM_TIMEOUT for d in before_stop), "a tick past the timeout did not stop"


LOCKSTEP_S = 10.0       # s of sim time: the lockstep run under the hog


@pytest.mark.usefixtures("isolated_process")
def test_lockstep_under_full_cpu_load_equals_the_offline_core(tmp_path):
    """Issue 10: lockstep does not depend on how busy the machine is -- with both cores
    taken by the hog, a recorded run gives the offline core's figures (no timeout, every
    instant), as it does on an idle machine."""
    from dwmr_stsmc.analysis.ros_run import RunSpec, run_experiment
    from dwmr_stsmc.core.run_config import RunConfig

    spec = RunSpec(RunConfig.of("C1", "stsmc", duration=LOCKSTEP_S))
    hog = start_hog(WORKERS, 120.0)
    try:
        ros = run_experiment(spec, tmp_path)
        assert hog.poll() is None, "the hog ended before the run"
    finally:
        stop_hog(hog)
    core = spec.offline().run().metrics
    worst = max(abs(ros[k] - core[k]) / core[k] for k in ("e_rms", "theta_rms", "e_max"))
    print(f"lockstep under the hog: rtf {ros['rtf']:.1f}, e_rms ROS {ros['e_rms']:.9g} core "
          f"{core['e_rms']:.9g}; worst relative difference {worst:.1e}")
    assert ros["lockstep_timeouts"] == 0 and ros["samples"] == core["samples"]
    assert worst < 1e-6
