"""The one fake robot: odometry (and the reference it follows) from the test's probe node.

The nodes run as real processes (:mod:`support.nodes`); the test process plays the robot
through its probe with :class:`FakeRobot`, which is one of:

- a robot standing still at ``pose`` (x, y, theta);
- a robot on a reference ``trajectory`` (the core's, as the reference node encodes it: a
  transient-local ``nav_msgs/Path``, published unless ``publish_path`` is False), due from
  ``start_ns`` (default: ``delay`` s from now), ``behind`` m back along its heading and
  drifting ``lateral_speed`` m/s to its left;
- either of them scripted: ``fault``, while set, replaces each message it would publish.

It publishes at ``rate`` Hz on its own timer, stamped with the wall clock, in ``frame_id``
and with ``reliability``; with ``rate=None`` whoever owns the time calls
:meth:`FakeRobot.publish` with the stamp (a simulated clock). :func:`start_tracking` starts
the controller on one and waits until it drives.
"""

from __future__ import annotations

import math
import time

from nav_msgs.msg import Odometry, Path
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from dwmr_stsmc.core.geometry import quaternion_to_yaw
from dwmr_stsmc.core.timed_path import sample_times, sample_trajectory
from dwmr_stsmc.core.trajectories import make_trajectory
from dwmr_stsmc.ros.wire import adapters, qos

from .watch import Watch


def yaw_of(q) -> float:
    """The heading of a quaternion message (what the nodes published: not checked)."""
    return quaternion_to_yaw(q.x, q.y, q.z, q.w)


def path_message(trajectory: str = "C1", *, start_ns: int, horizon: float = 60.0, **kwargs):
    """The reference node's encoding of a core trajectory: poses due from ``start_ns`` (0:
    relative stamps, the trajectory starting when the controller first has odometry)."""
    traj = make_trajectory(trajectory, **kwargs)
    times = sample_times(traj, horizon=horizon)
    x, y, yaw = sample_trajectory(traj, times)
    return traj, adapters.path_msg(times + start_ns, x, y, yaw)


def publish_reference(probe, trajectory: str = "C1", *, start_ns: int = 0, **kwargs) -> Path:
    """Publish a trajectory's Path (latched) on ``reference`` from a publisher of its own;
    by default with relative stamps. Returns the message."""
    _, path = path_message(trajectory, start_ns=start_ns, **kwargs)
    probe.publisher("reference", Path, qos.REFERENCE).publish(path)
    return path


class FakeRobot:
    """Odometry of a robot standing still or on a reference (see the module docstring).

    ``fault`` (``None`` for good data) is called at each odometry instant as
    ``fault(now_ns, good_msg) -> Odometry | None``: the message to publish instead of the
    good one, or ``None`` to publish nothing. ``published`` lists ``(stamp_ns, kind)``,
    ``kind`` being ``"good"`` or the fault's ``__name__``; ``last_good`` is the last good
    message published.
    """

    def __init__(self, probe, trajectory: str = "C1", *, pose=None, delay: float = 0.3,
                 start_ns: int | None = None, behind: float = 0.02,
                 lateral_speed: float = 0.0, horizon: float = 60.0, publish_path: bool = True,
                 rate: float | None = 50.0, frame_id: str = "odom",
                 reliability=ReliabilityPolicy.RELIABLE, fault=None) -> None:
        self.probe = probe
        self.pose = None if pose is None else tuple(pose)
        self.frame_id = frame_id
        self.behind = behind
        self.lateral_speed = lateral_speed   # m/s drift to the reference's left (dist_stop)
        self.fault = fault
        self.published: list[tuple[int, str]] = []
        self.last_good: Odometry | None = None
        self._path_pub = None
        self.path: Path | None = None     # the reference it published last
        if self.pose is None:
            self.start_ns = time.time_ns() + int(delay * 1e9) if start_ns is None else start_ns
            self.traj = make_trajectory(trajectory)
            if publish_path:          # (its poses take some 50 ms to build: only if needed)
                _, self.path = path_message(trajectory, start_ns=self.start_ns,
                                            horizon=horizon)
                self.path_pub.publish(self.path)
        self.odom_pub = probe.publisher("odom", Odometry,
                                        QoSProfile(depth=10, reliability=reliability))
        self.timer = None if rate is None else probe.node.create_timer(1.0 / rate,
                                                                        self.publish)

    @property
    def path_pub(self):
        """Its publisher of the reference (latched), made when it first publishes one."""
        if self._path_pub is None:
            self._path_pub = self.probe.publisher("reference", Path, qos.REFERENCE)
        return self._path_pub

    @property
    def sent(self) -> int:
        """How many messages it published, good or not."""
        return len(self.published)

    def replace_reference(self, trajectory: str = "C1", *, delay: float = 0.0,
                          follow: bool = True, here: bool = False, shift: float = 0.0,
                          horizon: float = 60.0, lead: float = 0.4, **kwargs) -> int:
        """Publish a new reference, due from ``delay`` s after its publication; with
        ``follow`` the odometry follows it from then on; with ``here`` it starts where the
        robot is at that moment (``shift`` m to its left). Returns the publication's wall
        time. The message is built and serialized ``lead`` s ahead, while the probe spins,
        so that neither the building nor the serializing holds the fake robot or delays
        the publication."""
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
        """Where the robot is at ``now_ns``, at rest or on its reference."""
        if self.pose is not None:
            return adapters.odometry_msg(now_ns, *self.pose, 0.0, 0.0, frame_id=self.frame_id)
        t = max(now_ns - self.start_ns, 0) * 1e-9
        ref = self.traj.sample(t)
        b = self.behind
        side = self.lateral_speed * t
        c, s = math.cos(ref.theta), math.sin(ref.theta)
        return adapters.odometry_msg(now_ns, ref.x - b * c - side * s, ref.y - b * s + side * c,
                                     ref.theta, ref.v, ref.w, frame_id=self.frame_id)

    def publish(self, now_ns: int | None = None) -> None:
        """Publish the odometry of ``now_ns`` (default: the wall clock now)."""
        now = time.time_ns() if now_ns is None else now_ns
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
        """No more odometry."""
        if self.timer is not None:
            self.probe.node.destroy_timer(self.timer)
            self.timer = None


def start_tracking(run, params: dict | None = None, *, robot=FakeRobot, timeout: float = 20.0):
    """The controller started in ``run`` (with ``params``) and watched (:class:`Watch`), a
    fake robot made by ``robot(probe)`` (default: on C1, 2 cm behind), and the controller
    driving it within ``timeout`` s (asserted). Returns ``(controller, watch, robot)``."""
    ctrl = run.start("controller", params=params or {})
    watch = Watch(run.probe)
    made = robot(run.probe)
    assert run.spin_until(watch.moving, timeout), run.logs()
    return ctrl, watch, made
