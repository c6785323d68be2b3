"""Nodes as processes in a domain of the test's own, and waiting on what they log.

:class:`RosRun` is a domain id of the test's own, a
:class:`~dwmr_stsmc.ros.process.procs.NodeGroup` logging into a directory of the test's and a
:class:`~dwmr_stsmc.ros.probe.Probe` in the same domain; :func:`ros_runs` makes one for a
``with`` block and closes it after (the nodes stopped: SIGINT, then SIGTERM, then SIGKILL;
their logs printed, which pytest shows for a failed test). The ``ros_run`` fixture
(``test/conftest.py``) is one of them for a test.

Every node a test starts goes through :mod:`dwmr_stsmc.ros.process.procs` (``NodeGroup.start`` here,
``NodeProcess`` for the recorder and the load publisher, which get an environment of their
own from :func:`own_env`).

    def test_x(ros_run):
        ctrl = ros_run.start("controller", params={"use_stamped": True})
        cmds = ros_run.probe.subscribe("cmd_vel", TwistStamped)
        assert ros_run.probe.spin_until(lambda: len(cmds) > 10, 10.0)
        ctrl.interrupt(); assert ctrl.wait(10.0) == 0
"""

from __future__ import annotations

import re
import time
from contextlib import contextmanager

from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.probe import Probe
from dwmr_stsmc.ros.process.procs import NodeGroup, NodeProcess
from dwmr_stsmc.ros.process.rosenv import claim_domain_id, isolated_env, release_domain_id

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


@contextmanager
def ros_runs(log_dir, **kwargs):
    """A :class:`RosRun` for a ``with`` block: its logs printed and it closed at the end."""
    run = RosRun(log_dir, **kwargs)
    try:
        yield run
    finally:
        print(run.logs())  # pytest shows it when the test failed
        run.close()


@contextmanager
def own_env():
    """An environment of its own for processes started outside a :class:`RosRun` (the
    recorder, the load publisher): localhost discovery and a domain id, released after."""
    env = isolated_env()
    try:
        yield env
    finally:
        release_domain_id(int(env["ROS_DOMAIN_ID"]))


def start_recorder(bag, env: dict, *, log_dir, **params) -> NodeProcess:
    """The recorder node recording into ``bag`` with ``params`` (``topics`` ...), its log
    in ``log_dir``."""
    return NodeProcess("recorder", params={"output": str(bag), **params}, env=env,
                       log_dir=log_dir).start()


def wait_log(run: RosRun, node: NodeProcess, pattern: str, timeout: float = 5.0, *,
             since: int = 0) -> re.Match:
    """Wait for a log line of ``node`` while the probe spins (a fake robot keeps
    publishing, which ``NodeProcess.wait_for_log`` alone would pause)."""
    regex = re.compile(pattern)
    found = []

    def seen():
        match = regex.search(node.log_text(), since)
        if match:
            found.append(match)
        return bool(found)

    if not run.probe.spin_until(seen, timeout):
        raise AssertionError(f"{node.name} did not log {pattern!r} within {timeout} s:\n"
                             f"{node.log_tail()}")
    return found[0]


def wait_for(predicate, timeout: float) -> bool:
    """Poll ``predicate`` every 20 ms for up to ``timeout`` s, spinning nothing: for what
    lies outside DDS (a process's state, a file). True once it holds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


# The time rcutils stamps a node's log line with (``[INFO] [1797715552.077924472] [name]:``):
# put before a pattern, :func:`logged_ns` reads it from the match.
LOGGED_AT = r"\[(?P<logged_s>\d+)\.(?P<logged_frac>\d+)\] \[[^\]]+\]: "


def logged_ns(match: re.Match) -> int:
    """The node's own time (ns) of the log line matched by a pattern that starts with
    :data:`LOGGED_AT`: when it logged, not when this process read it."""
    frac = match.group("logged_frac").ljust(9, "0")[:9]
    return int(match.group("logged_s")) * 1_000_000_000 + int(frac)


def start_pose(trajectory: str = "C1") -> dict:
    """Simulator parameters that put the robot on a trajectory's start pose."""
    s = make_trajectory(trajectory).sample(0.0)
    return {"x0": float(s.x), "y0": float(s.y), "theta0": float(s.theta)}
