"""Hostile FollowPath goals: a pose far away (a plan whose timed poses would not fit in
memory) sent while the robot drives, and a burst of goals sent back to back.

The simulator, the controller and the reference node run as processes on the wall clock; the
test process is the FollowPath client (rclpy's ``ActionClient``, as any client outside the
project; default QoS but for the burst's, see :class:`Rig`) and reads ``cmd_vel`` and
``ground_truth``. A client must get an answer to every goal, at once for a goal that cannot
be followed, and the robot must not drive on a goal reported as ended.

The reference node's address space is capped at what it maps when ready plus
:data:`MEMORY_HEADROOM`: a node that tried to allocate a plan's worth of poses fails the test
with a ``MemoryError`` instead of taking the machine's memory.
"""

from __future__ import annotations

import math
import re
import resource
import time

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dwmr_stsmc.ros.probe import Probe
from support.defaults import PERIOD
from support.nav2 import plan_msg, require_nav2_msgs
from support.nodes import RosRun, wait_log
from support.robots import yaw_of

MEMORY_HEADROOM = 1 << 30    # bytes of address space the reference node may add
ANSWER_BOUND_S = 2.0         # a goal refused for its size is answered within this
GROWTH_BOUND_KB = 50_000     # ... and the node's peak RSS grows by less than this
STOP_SLACK_S = 0.1           # the zero command after the answer: a tick, and DDS
BURST_QUEUE = 100            # the burst client's response queues (see Rig)


def _status_kb(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise AssertionError(f"no {field} in /proc/{pid}/status")


def _reset_peak(pid: int) -> None:
    """Restart the kernel's count of the peak RSS (VmHWM) of ``pid`` from its RSS now."""
    with open(f"/proc/{pid}/clear_refs", "w") as f:
        f.write("5")


class Rig:
    def __init__(self, tmp_path) -> None:
        from nav2_msgs.action import FollowPath
        from rclpy.action import ActionClient

        self.FollowPath = FollowPath
        self.run = RosRun(tmp_path)
        probe = self.probe = self.run.probe
        self.cmds = probe.subscribe("cmd_vel", Twist, 100000)
        self.truth = probe.subscribe("ground_truth", Odometry, 100000)
        self.run.start("simulator")
        self.run.start("controller")
        self.ref = self.run.start("reference", params={"trajectory": "none"})
        self.client = ActionClient(probe.node, FollowPath, "follow_path")
        wait_log(self.run, self.ref, r"first odometry received", 30.0)
        assert probe.spin_until(lambda: self.client.server_is_ready() and len(self.truth) > 10,
                                30.0), self.run.logs()
        pid = self.ref.pid
        limit = _status_kb(pid, "VmSize") * 1024 + MEMORY_HEADROOM
        resource.prlimit(pid, resource.RLIMIT_AS, (limit, resource.RLIM_INFINITY))
        # The burst's client: a node of its own that does nothing else, its response queues
        # deep enough for the burst (rclpy's default of 10 would lose answers on its side
        # whenever the server answers faster than it takes them: not the server's to fix).
        self.burst_probe = Probe(self.run.domain, name="burst_client")
        deep = QoSProfile(depth=BURST_QUEUE, reliability=ReliabilityPolicy.RELIABLE)
        self.burst_client = ActionClient(self.burst_probe.node, FollowPath, "follow_path",
                                         goal_service_qos_profile=deep,
                                         result_service_qos_profile=deep)
        assert self.burst_probe.spin_until(self.burst_client.server_is_ready, 30.0)

    def speed(self) -> float:
        return abs(self.truth.last.twist.twist.linear.x)

    def ahead(self, distances) -> np.ndarray:
        """Points ``distances`` m straight ahead of the robot (its pose now), in odom."""
        p = self.truth.last.pose.pose
        x, y, th = p.position.x, p.position.y, yaw_of(p.orientation)
        d = np.asarray(distances, dtype=float)
        return np.column_stack((x + d * math.cos(th), y + d * math.sin(th)))

    def settle(self, timeout: float = 30.0) -> None:
        assert self.probe.spin_until(lambda: self.speed() < 1e-3, timeout,
                                     check=self.run.nodes.check_alive), self.run.logs()

    def wait(self, future, timeout: float) -> bool:
        return self.probe.spin_until(future.done, timeout, check=self.run.nodes.check_alive)

    def send(self, path):
        future = self.client.send_goal_async(self.FollowPath.Goal(path=path))
        assert self.wait(future, 20.0), self.run.logs()
        assert future.result().accepted
        return future.result()

    def close(self) -> None:
        self.client.destroy()
        self.burst_client.destroy()
        self.burst_probe.close()
        self.run.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    require_nav2_msgs()
    rig = Rig(tmp_path_factory.mktemp("faults_follow_path"))
    try:
        yield rig
    finally:
        print(rig.run.logs())
        rig.close()


@pytest.mark.parametrize("far", [5e3, 1e6, 1e7, 1e13], ids=lambda v: f"{v:g}m")
def test_a_pose_far_away_mid_run_is_invalid_path_at_once_and_the_robot_stops(rig, far):
    """While a goal drives the robot, a goal ``[robot, robot + far ahead]``: its timed poses
    (one every 20 ms at up to 0.5 m/s: 5e5 for 5 km, 1e12 for 1e13 m) are far more than a
    Path may carry. It is refused with INVALID_PATH at once, the running goal ends, and the
    robot is stopped: no command moves it after the answer."""
    from action_msgs.msg import GoalStatus

    rig.settle()
    first = rig.send(plan_msg(rig.ahead([0.0, 8.0])))
    assert rig.probe.spin_until(lambda: rig.speed() > 0.3, 30.0,
                                check=rig.run.nodes.check_alive), rig.run.logs()
    pid = rig.ref.pid
    _reset_peak(pid)
    rss_kb = _status_kb(pid, "VmRSS")
    sent = time.monotonic()
    sent_ns = time.time_ns()
    goal = rig.client.send_goal_async(rig.FollowPath.Goal(path=plan_msg(rig.ahead([0.0, far]))))
    assert rig.wait(goal, 20.0), rig.run.logs()
    accepted = time.monotonic() - sent
    answer = goal.result().get_result_async()
    answered = rig.wait(answer, 20.0)
    answered_s = time.monotonic() - sent
    answered_ns = time.time_ns()
    preempted = first.get_result_async()
    assert rig.wait(preempted, 10.0), rig.run.logs()
    rig.probe.spin_for(1.0)
    growth_kb = _status_kb(pid, "VmHWM") - rss_kb
    result = answer.result().result if answered else None
    cmds = np.array([(t, m.linear.x, m.angular.z) for t, m in rig.cmds.items if t > sent_ns])
    late = cmds[cmds[:, 0] > answered_ns + STOP_SLACK_S * 1e9]
    moving = late[np.any(late[:, 1:] != 0.0, axis=1)]
    print(f"{far:g} m: goal response {accepted * 1e3:.1f} ms, result {answered_s * 1e3:.1f} ms "
          f"after sending: "
          + (f"status {answer.result().status}, {result.error_code}: {result.error_msg}"
             if answered else "none")
          + f"; the running goal: status {preempted.result().status}; peak RSS of the "
          f"reference node +{growth_kb / 1024:.1f} MiB ({rss_kb / 1024:.0f} MiB before); "
          f"{len(late)} commands from {STOP_SLACK_S * 1e3:.0f} ms after the answer, "
          f"{len(moving)} moving; robot at {rig.speed():.3f} m/s 1 s after")
    assert answered and answer.result().status == GoalStatus.STATUS_ABORTED
    assert result.error_code == rig.FollowPath.Result.INVALID_PATH
    # Refused for its size: too many poses, too long a time, or coordinates too far out
    # (whichever check meets it first).
    assert re.search(r"poses|more than \d+ s|from the origin", result.error_msg), result.error_msg
    assert answered_s <= ANSWER_BOUND_S
    assert preempted.result().status == GoalStatus.STATUS_ABORTED
    assert growth_kb < GROWTH_BOUND_KB
    assert len(late) > 0.5 / PERIOD and len(moving) == 0, moving[:5]


@pytest.mark.parametrize("n", [20, 50])
def test_a_burst_of_goals_gets_an_answer_for_every_goal(rig, n):
    """``n`` goals sent back to back with the same path, then their results asked for back
    to back: every goal gets its response (accepted) and its result: each preempted by the
    next (ABORTED) but the last, which the robot drives to its end (SUCCEEDED)."""
    from action_msgs.msg import GoalStatus

    rig.settle()
    client, spin = rig.burst_client, rig.burst_probe.spin_until
    goal = rig.FollowPath.Goal(path=plan_msg(rig.ahead([0.0, 1.0])))
    sent = time.monotonic()
    goals = [client.send_goal_async(goal) for _ in range(n)]
    spin(lambda: all(g.done() for g in goals), 20.0, check=rig.run.nodes.check_alive)
    responses_s = time.monotonic() - sent
    handles = [g.result() for g in goals if g.done() and g.result().accepted]
    results = [h.get_result_async() for h in handles]
    spin(lambda: all(r.done() for r in results), 60.0, check=rig.run.nodes.check_alive)
    results_s = time.monotonic() - sent
    done = [r.result().status for r in results if r.done()]
    print(f"burst of {n} goals: {sum(g.done() for g in goals)} goal responses in "
          f"{responses_s:.2f} s, {len(handles)} accepted; {len(done)} results in "
          f"{results_s:.2f} s: {done.count(GoalStatus.STATUS_ABORTED)} aborted (preempted), "
          f"{done.count(GoalStatus.STATUS_SUCCEEDED)} succeeded")
    assert all(g.done() for g in goals) and len(handles) == n
    assert len(done) == n
    assert done[:-1] == [GoalStatus.STATUS_ABORTED] * (n - 1)
    assert done[-1] == GoalStatus.STATUS_SUCCEEDED
