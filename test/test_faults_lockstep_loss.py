"""A lockstep run loses no instant when DDS has to drop what reaches a starved controller.

On a busy machine a lockstep run sometimes had a lockstep timeout: the controller never
received one instant's ``/clock`` and odometry, and its figures were up to 3 % off the
offline core's. The cause: a process that gets no CPU stops emptying its shared-memory
port (the queue every DDS sample to that process goes through); once the port is full,
further samples are discarded, and a best-effort subscription (rclpy's ``/clock``, the
controller's ``odom``) never gets them again, where a reliable one has them sent again.

The fault here is that starvation, made certain: in a real ``dwmr experiment`` run (a
subprocess: four node processes over DDS), the simulator and the controller are stopped
(SIGSTOP), the controller's port is filled by requests to one of its services, the
simulator goes on (the next instant goes out into the full port) and the controller only
after it, eight times in a run (the stop can also fall where the instant was already on its
way, or the controller mid-tick). Through rclpy's best-effort ``/clock`` every run had 1 or
2 timeouts and figures up to 14 % off the core's. The run must have no lockstep timeout
(the simulator's wait is raised to 3 s here, so that only a lost instant, not the stop, can
make one) and no control instant missing from its bag.

What this does not hold yet: the ``/clock`` and the odometry samples DDS had to drop are
sent again by their two writers independently, and when the clock comes first the tick runs
on the previous odometry (the figures printed here then differ from the core's in the third
or fourth digit).
"""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import psutil

from dwmr_stsmc.ros.probe import Probe
from support.nodes import wait_for
from support.paths import DWMR

RUN = ["experiment", "--trajectory", "C1", "--controller", "stsmc", "--duration", "60",
       "--no-plots", "--json"]
INJECTIONS = 8
FLOOD = 2000          # service requests: four times what a shared-memory port holds (512)
HELD_S = 0.15         # the controller stays stopped this long after the simulator goes on
WAIT_S = 3.0          # the simulator's lockstep_timeout for this run
FIGURES = ("e_rms", "theta_rms", "e_ss", "theta_ss")


def _child(parent: int, name: str) -> psutil.Process:
    (proc,) = [p for p in psutil.Process(parent).children(recursive=True) if p.name() == name]
    return proc


def _domain_of(parent: int) -> int:
    """The ROS domain id ``parent`` claimed for its run: of the lock files it holds (rosenv),
    the one claimed last (the first is the command's own)."""
    held = sorted((f.fd, int(Path(f.path).stem)) for f in psutil.Process(parent).open_files()
                  if Path(f.path).parent.name == "dwmr_stsmc_domains")
    return held[-1][1]


def _starve(probe: Probe, sim: int, ctrl: int, client, request) -> None:
    os.kill(sim, signal.SIGSTOP)
    os.kill(ctrl, signal.SIGSTOP)
    try:
        for _ in range(FLOOD):
            client.call_async(request)
    finally:
        os.kill(sim, signal.SIGCONT)
        time.sleep(HELD_S)
        os.kill(ctrl, signal.SIGCONT)


def test_an_overflowing_port_loses_no_lockstep_instant(tmp_path):
    from rcl_interfaces.srv import GetParameters

    proc = subprocess.Popen([DWMR, *RUN, "--out", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    sim_log = tmp_path / "C1_stsmc" / "logs" / "simulator.log"
    try:
        assert wait_for(lambda: sim_log.is_file() and "ready" in sim_log.read_text(), 120.0), \
            "the simulator never started"
        sim = _child(proc.pid, "simulator")
        ctrl = _child(proc.pid, "controller")
        domain = _domain_of(proc.pid)
        with Probe(domain, name="starver") as probe:
            # Before the run starts (it is paused until every node is ready).
            assert probe.set_parameters("simulator", {"lockstep_timeout": WAIT_S},
                                        timeout=60.0)[0].successful
            client = probe.client("/controller/get_parameters", GetParameters)
            assert probe.spin_until(client.service_is_ready, 60.0)
            request = GetParameters.Request(names=["k1"])
            assert wait_for(lambda: "running" in sim_log.read_text(), 120.0), \
                "the run never started"
            for _ in range(INJECTIONS):
                time.sleep(0.2)
                _starve(probe, sim.pid, ctrl.pid, client, request)
            # Open (its answers taken) until the run ends: an answer to a client gone holds
            # the controller's executor until the send times out, a stall of its own.
            probe.spin_until(lambda: proc.poll() is not None, 300.0)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    row = json.loads(out)
    print(f"{INJECTIONS} starved instants: lockstep_timeouts {row['lockstep_timeouts']:g}, "
          + ", ".join(f"{k} {row[k]:.4g} (core {row['core'][k]:.4g})" for k in FIGURES))
    assert row["lockstep_timeouts"] == 0
    assert row["missed_ticks"] == 0
