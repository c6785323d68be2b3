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

from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.probe import Probe
from dwmr_stsmc.ros.procs import NodeGroup, NodeProcess
from dwmr_stsmc.rosenv import claim_domain_id, release_domain_id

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


def start_pose(trajectory: str = "C1") -> dict:
    """Simulator parameters that put the robot on a trajectory's start pose."""
    s = make_trajectory(trajectory).sample(0.0)
    return {"x0": float(s.x), "y0": float(s.y), "theta0": float(s.theta)}
