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
make one), no control instant missing from its bag, and figures equal to the offline
core's to the digits printed: the odometry and the instant DDS had to drop are sent again
by their two writers independently, and the instant may come first; the controller ticks
on it only once it has the odometry it names.

The stop is kept short, whatever the load: the flood is what fills the port and little
more, and the simulator goes on after at most :data:`FLOOD_S` even if the flood is not
done. A write into the port of a stopped process can wait for Fast DDS's check that the
port's listener is alive (``healthy_check_timeout_ms``, 1 s): floods of 2,000 requests
took up to 3.1 s under load here, two single requests 1.0 and 1.3 s of it, and a stop of
3.3 s made a lockstep timeout of its own (the controller did not answer for longer than
the wait). Each injection comes once the run has gone :data:`RECOVERED` instants past the
previous one, not at a fixed interval: the controller is then emptying no full port.
"""

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import psutil

from dwmr_stsmc.ros.probe import Probe
from support.nodes import wait_for
from support.paths import DWMR

RUN = ["experiment", "--trajectory", "C1", "--controller", "stsmc", "--duration", "60",
       "--no-plots", "--json"]
INJECTIONS = 8
FLOOD = 640           # service requests: what a shared-memory port holds (512), and more
FLOOD_S = 0.5         # the simulator goes on after this long at most, the flood done or not
HELD_S = 0.15         # the controller stays stopped this long after the simulator goes on
WAIT_S = 3.0          # the simulator's lockstep_timeout for this run
RECOVERED = 20        # instants the run goes on between two injections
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


def _starve(sim: int, ctrl: int, client, request) -> float:
    """One injection; how long the simulator was stopped (s)."""
    def flood():
        for _ in range(FLOOD):
            client.call_async(request)

    flooding = threading.Thread(target=flood, name="flood")
    os.kill(sim, signal.SIGSTOP)
    os.kill(ctrl, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        flooding.start()
        flooding.join(FLOOD_S)
    finally:
        os.kill(sim, signal.SIGCONT)
        held = time.monotonic() - stopped
        time.sleep(HELD_S)
        os.kill(ctrl, signal.SIGCONT)
    flooding.join()
    return held


def test_an_overflowing_port_loses_no_lockstep_instant(tmp_path):
    from rcl_interfaces.srv import GetParameters
    from rosgraph_msgs.msg import Clock

    from dwmr_stsmc.ros.wire import adapters, qos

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
            clock = probe.subscribe("/clock", Clock, qos.CLOCK)
            assert wait_for(lambda: "running" in sim_log.read_text(), 120.0), \
                "the run never started"
            held = []

            def sim_ns():
                return adapters.time_to_ns(clock.last.clock) if len(clock) else 0

            for _ in range(INJECTIONS):
                due = sim_ns() + RECOVERED * 15_000_000
                assert probe.spin_until(lambda due=due: sim_ns() >= due, 60.0), \
                    "the run stood still"
                held.append(_starve(sim.pid, ctrl.pid, client, request))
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
    print(f"{INJECTIONS} starved instants (stops {min(held):.2f}-{max(held):.2f} s): "
          f"lockstep_timeouts {row['lockstep_timeouts']:g}, "
          + ", ".join(f"{k} {row[k]:.4g} (core {row['core'][k]:.4g})" for k in FIGURES))
    assert row["lockstep_timeouts"] == 0
    assert row["missed_ticks"] == 0
    assert [f"{row[k]:.4g}" for k in FIGURES] == [f"{row['core'][k]:.4g}" for k in FIGURES]
