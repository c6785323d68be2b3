"""Shared helpers for tests that run real nodes as processes over DDS on loopback.

``ros_run`` (a fixture) gives a :class:`RosRun`: a domain id of the test's own, a
:class:`~dwmr_stsmc.ros.procs.NodeGroup` logging into the test's tmp_path, and a
:class:`~dwmr_stsmc.ros.probe.Probe` in the same domain. Everything is stopped at the end
(SIGINT, then SIGTERM, then SIGKILL); the node logs are printed at teardown, which
pytest shows for a failed test.

The recorder's tests start the recorder with :func:`start_recorder` and load it with
:func:`dwmr_stsmc.ros.load_publisher.start_load_publisher`, both
:class:`~dwmr_stsmc.ros.procs.NodeProcess` in an environment of the test's own.

    def test_x(ros_run):
        ctrl = ros_run.start("controller", params={"use_stamped": True})
        cmds = ros_run.probe.subscribe("cmd_vel", TwistStamped)
        assert ros_run.probe.spin_until(lambda: len(cmds) > 10, 10.0)
        ctrl.interrupt(); assert ctrl.wait(10.0) == 0
"""

from __future__ import annotations

import pytest

import time

from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.load_publisher import recording_under_load
from dwmr_stsmc.ros.probe import Probe
from dwmr_stsmc.ros.procs import NodeGroup, NodeProcess
from dwmr_stsmc.rosenv import claim_domain_id, isolated_env, release_domain_id

START_TIMEOUT = 60.0  # s for a node to log "ready" on a busy 2-core machine


class RosRun:
    """Nodes and a probe in one isolated domain (see the module docstring)."""

    def __init__(self, log_dir, *, use_sim_time: bool = False) -> None:
        self.domain = claim_domain_id()
        self.nodes = NodeGroup(log_dir, self.domain)
        self.probe = Probe(self.domain, name="test_probe", use_sim_time=use_sim_time)

    def start(self, executable: str, *, wait: bool = True, **kwargs) -> NodeProcess:
        node = self.nodes.start(executable, **kwargs)
        if wait:
            node.wait_ready(START_TIMEOUT)
        return node

    def spin_until(self, predicate, timeout: float = 20.0) -> bool:
        return self.probe.spin_until(predicate, timeout)

    def logs(self) -> str:
        return "\n".join(f"--- {n.name} (exit {n.returncode})\n{n.log_tail(40)}"
                         for n in self.nodes.nodes)

    def close(self) -> None:
        try:
            self.nodes.stop()
        finally:
            self.probe.close()
            release_domain_id(self.domain)


@pytest.fixture
def ros_run(tmp_path):
    run = RosRun(tmp_path)
    yield run
    print(run.logs())  # pytest shows it when the test failed
    run.close()


def start_recorder(bag, env: dict, *, log_dir, **params) -> NodeProcess:
    """The recorder node recording into ``bag`` with ``params`` (``topics`` ...), its log
    in ``log_dir``."""
    return NodeProcess("recorder", params={"output": str(bag), **params}, env=env,
                       log_dir=log_dir).start()


def record_and_signal(tmp, sig: int, *, rate: float, duration: float, after_s: float) -> dict:
    """Record the load publisher (``rate`` per topic for ``duration`` s) into ``tmp/bag`` and
    send the recorder ``sig`` ``after_s`` s into the publishing. Returns the ``bag``, when
    the signal went (``signal_ns``, wall clock), the recorder's exit ``code``, the
    publisher's ``done`` event and how many odometry messages it sent before the signal."""
    env = isolated_env()
    try:
        with recording_under_load(tmp / "bag", env, log_dir=tmp, rate=rate,
                                  duration=duration) as (rec, pub):
            time.sleep(after_s)
            signal_ns = time.time_ns()
            rec.send(sig)
            code = rec.wait(20.0)
            pub.wait_for_log(r'"event": "done"', timeout=30.0)
            pub.wait(20.0)
    finally:
        release_domain_id(int(env["ROS_DOMAIN_ID"]))
    done = pub.json_events()[-1]
    return {"bag": tmp / "bag", "signal_ns": signal_ns, "code": code, "done": done,
            "published_before": sum(1 for s in done["stamps"] if s < signal_ns)}


def start_pose(trajectory: str = "C1") -> dict:
    """Simulator parameters that put the robot on a trajectory's start pose."""
    s = make_trajectory(trajectory).sample(0.0)
    return {"x0": float(s.x), "y0": float(s.y), "theta0": float(s.theta)}
