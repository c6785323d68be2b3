"""Helpers of the fault-injection suite (``test_faults_*.py``): a scripted robot, readers.

The nodes run as real processes over DDS on loopback (``rosproc.RosRun``: one domain of the
test's own, localhost discovery); the test process plays the robot through its probe node:
:class:`ScriptedRobot` publishes odometry on the reference robot's pose at ``rate`` and the
reference as a transient-local ``nav_msgs/Path``, and a fault replaces the odometry it
publishes while it is set. Figures come from what the probe receives (``cmd_vel``,
``controller_state``, ``/diagnostics``), each with its reception time (wall clock).
"""

from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry, Path
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray

from dwmr_stsmc.bag.state import state_time_ns
from dwmr_stsmc.core.geometry import quaternion_to_yaw
from dwmr_stsmc.core.timed_path import sample_times, sample_trajectory
from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros import adapters, qos
from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.ros.params import CONTROLLER_NODE_PARAMETERS

LATCHED = qos.REFERENCE
PERIOD = CONTROLLER_NODE_PARAMETERS["period"].default              # 0.015 s
ODOM_TIMEOUT = CONTROLLER_NODE_PARAMETERS["odom_timeout"].default  # 0.2 s
V_MAX, W_MAX = PARAMETERS["v_max"].default, PARAMETERS["w_max"].default  # the Powerbot's
# Watchdogs of the drivers this package sits on or beside (the bounds are compared to them).
WATCHDOGS_S = {"ros2aria": 1.0, "RosAria": 0.6, "diff_drive_controller": 0.5}


def yaw_of(q) -> float:
    """The heading of a quaternion message (what the nodes published: not checked)."""
    return quaternion_to_yaw(q.x, q.y, q.z, q.w)


def state_fields(msg) -> dict:
    """A ``controller_state`` message's fields by name, and ``t_ns``: its tick's time in
    integer ns (:func:`dwmr_stsmc.bag.state.state_time_ns`)."""
    row = adapters.controller_state_from_msg(msg)
    row["t_ns"] = state_time_ns(row)[0]
    return row


def path_message(trajectory: str = "C1", *, start_ns: int, horizon: float = 60.0, **kwargs):
    """The reference node's encoding of a core trajectory: poses due from ``start_ns``."""
    traj = make_trajectory(trajectory, **kwargs)
    times = sample_times(traj, horizon=horizon)
    x, y, yaw = sample_trajectory(traj, times)
    return traj, adapters.path_msg(times + start_ns, x, y, yaw)


class ScriptedRobot:
    """Odometry on the reference (``behind`` m back along its heading) from the probe.

    ``fault`` (``None`` for good data) is called at each odometry instant as
    ``fault(now_ns, good_msg) -> Odometry | None``: the message to publish instead of the
    good one, or ``None`` to publish nothing. ``published`` lists ``(wall_ns, kind)``,
    ``kind`` being ``"good"`` or the fault's ``__name__``.
    """

    def __init__(self, probe, trajectory: str = "C1", *, delay: float = 0.3,
                 behind: float = 0.02, rate: float = 50.0, horizon: float = 60.0,
                 lateral_speed: float = 0.0, publish_path: bool = True) -> None:
        self.probe = probe
        self.path_pub = probe.publisher("reference", Path, LATCHED)
        self.start_ns = time.time_ns() + int(delay * 1e9)
        self.traj, self.path = path_message(trajectory, start_ns=self.start_ns, horizon=horizon)
        if publish_path:
            self.path_pub.publish(self.path)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.odom_pub = probe.publisher("odom", Odometry, reliable)
        self.behind = behind
        self.lateral_speed = lateral_speed   # m/s drift to the reference's left (dist_stop)
        self.fault = None
        self.published: list[tuple[int, str]] = []
        self.last_good: Odometry | None = None
        self.timer = probe.node.create_timer(1.0 / rate, self._publish)

    def replace_reference(self, trajectory: str = "C1", *, delay: float = 0.0,
                          follow: bool = True, here: bool = False, shift: float = 0.0,
                          horizon: float = 60.0, lead: float = 0.4, **kwargs) -> int:
        """Publish a new reference, due from ``delay`` s after its publication; with
        ``follow`` the odometry follows it from then on; with ``here`` it starts where the
        robot is at that moment (``shift`` m to its left). Returns the publication's wall
        time. The message is built and serialized ``lead`` s ahead, while the probe spins,
        so that neither the building nor the serializing holds the scripted robot or
        delays the publication."""
        planned_ns = time.time_ns() + int(lead * 1e9)
        if here:
            odom = self.good_message(planned_ns).pose.pose
            theta = yaw_of(odom.orientation)
            kwargs.update(x0=odom.position.x - shift * math.sin(theta),
                          y0=odom.position.y + shift * math.cos(theta), theta0=theta)
        start_ns = planned_ns + int(delay * 1e9)
        traj, path = path_message(trajectory, start_ns=start_ns, horizon=horizon, **kwargs)
        data = serialize_message(path)
        if not self.probe.spin_until(lambda: time.time_ns() >= planned_ns, lead + 5.0):
            raise AssertionError("the probe could not keep time")
        published_ns = time.time_ns()
        self.path_pub.publish(data)
        self.path = path
        if follow:
            self.traj, self.start_ns = traj, start_ns
        return published_ns

    def good_message(self, now_ns: int) -> Odometry:
        t = max(now_ns - self.start_ns, 0) * 1e-9
        ref = self.traj.sample(t)
        b = self.behind
        side = self.lateral_speed * t
        c, s = math.cos(ref.theta), math.sin(ref.theta)
        return adapters.odometry_msg(now_ns, ref.x - b * c - side * s, ref.y - b * s + side * c,
                                     ref.theta, ref.v, ref.w)

    def _publish(self) -> None:
        now = time.time_ns()
        good = self.good_message(now)
        fault = self.fault
        msg = good if fault is None else fault(now, good)
        if msg is None:
            return
        self.odom_pub.publish(msg)
        self.published.append((now, "good" if fault is None else fault.__name__))
        if fault is None:
            self.last_good = good

    def stop(self) -> None:
        self.probe.node.destroy_timer(self.timer)


class Watch:
    """What the controller publishes, as the probe receives it."""

    def __init__(self, probe, cmd_type=Twist) -> None:
        self.probe = probe
        self.cmds = probe.subscribe("cmd_vel", cmd_type, 10000)
        self.states = probe.subscribe("controller_state", Float64MultiArray, 10000)
        self.refs = probe.subscribe("reference_sample", Odometry, 10000)
        self.diags = probe.subscribe("/diagnostics", DiagnosticArray, 10000)

    # --- commands -------------------------------------------------------------------
    def commands(self, since_ns: int = 0) -> np.ndarray:
        """``(received_ns, v, w)`` rows of the commands received after ``since_ns``."""
        rows = [(t, *adapters.twist_from_msg(m)[:2]) for t, m in self.cmds.items if t >= since_ns]
        return np.array(rows, dtype=float).reshape(-1, 3)

    def ready(self) -> bool:
        """Every subscription has heard from the controller (discovery of each pair of
        endpoints is separate, and slow on a loaded machine)."""
        return all(len(inbox) for inbox in (self.cmds, self.states, self.refs, self.diags))

    def moving(self, last: int = 3) -> bool:
        """Driving (the last ``last`` commands non-zero), and heard on every topic."""
        if not self.ready():
            return False
        msgs = self.cmds.messages[-last:]
        return len(msgs) == last and all(abs(adapters.twist_from_msg(m)[0]) > 1e-3 for m in msgs)

    def stopped(self, last: int = 3) -> bool:
        msgs = self.cmds.messages[-last:]
        return len(msgs) == last and all(adapters.twist_from_msg(m)[:2] == (0.0, 0.0)
                                         for m in msgs)

    def first_zero_after(self, t_ns: int):
        """Reception time of the first zero command received after ``t_ns`` (or None)."""
        for t, m in self.cmds.items:
            if t > t_ns and adapters.twist_from_msg(m)[:2] == (0.0, 0.0):
                return t
        return None

    def longest_gap(self, since_ns: int, until_ns: int) -> float:
        """Longest time between two commands received in ``[since_ns, until_ns]``, s."""
        t = np.array([t for t, _ in self.cmds.items if since_ns <= t <= until_ns], dtype=np.int64)
        return float(np.diff(t).max()) * 1e-9 if t.size > 1 else math.inf

    def first_moving_after(self, t_ns: int):
        """Reception time of the first non-zero command received after ``t_ns`` (or None)."""
        for t, m in self.cmds.items:
            if t > t_ns and adapters.twist_from_msg(m)[:2] != (0.0, 0.0):
                return t
        return None

    # --- state and diagnostics ------------------------------------------------------
    def state_rows(self, since_ns: int = 0) -> list[dict]:
        return [state_fields(m) for t, m in self.states.items if t >= since_ns]

    def diagnostics(self, since_ns: int = 0) -> list[dict]:
        out = []
        for t, m in self.diags.items:
            if t < since_ns:
                continue
            values = adapters.diagnostics_values(m, "controller")
            if values is not None:
                values["_received_ns"] = t
                out.append(values)
        return out

    def last_diagnostics(self) -> dict:
        diags = self.diagnostics()
        return diags[-1] if diags else {}

    def statuses(self, since_ns: int = 0) -> set[str]:
        return {d["status"] for d in self.diagnostics(since_ns)}


def wait_log(run, node, pattern: str, timeout: float = 5.0, *, since: int = 0):
    """Wait for a log line of ``node`` while the probe spins (the scripted robot keeps
    publishing, which ``NodeProcess.wait_for_log`` alone would pause)."""
    import re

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


def finite_and_limited(cmds: np.ndarray, v_max: float = V_MAX, w_max: float = W_MAX) -> bool:
    v, w = cmds[:, 1], cmds[:, 2]
    return bool(np.all(np.isfinite(v)) and np.all(np.isfinite(w))
                and np.all(np.abs(v) <= v_max) and np.all(np.abs(w) <= w_max))


def median_max(values) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    return float(np.median(a)), float(a.max())
