"""On the robot as the ros2aria driver is: the reference and the controller started with the
parameters and remappings of ``launch/robot.launch.py`` (read from its source,
:mod:`support.launch_file`), against the stand-in of the driver (:mod:`support.ros2aria`:
its namespaced frames with the leading slash, odometry once per 100 ms SIP cycle stamped
with its wall clock, Twist at depth 10, motors off until ``clutch``), on the wall clock.

The tracking error is measured from the driver's odometry as the probe receives it: at
each odometry stamp, the distance to the reference Path's position due then (its poses
interpolated), over the first ``TRACK_S`` s of C1 after the reference's start.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import Bool, Float64MultiArray

from dwmr_stsmc.ros.wire import adapters, qos
from support.launch_file import robot_launch
from support.nav2 import require_nav2_msgs
from support.nodes import RosRun, wait_log
from support.robots import publish_reference, yaw_of
from support.ros2aria import start_driver

TRACK_S = 20.0          # s of C1 measured, from the reference's start
MEAN_LIMIT = 0.005      # m, mean tracking error over them
MAX_LIMIT = 0.015       # m, largest
GOAL_TIMEOUT = 60.0     # s of wall time for the FollowPath goal


def enable_motors(run: RosRun, driver, namespace: str) -> None:
    """``ros2 topic pub --once /<ns>/clutch std_msgs/msg/Bool '{data: true}'``, as the docs
    tell a user, again until the driver has it (a message before discovery is lost)."""
    pub = run.probe.publisher(f"/{namespace}/clutch", Bool, 10)
    deadline = time.monotonic() + 30.0
    while "motors enabled" not in driver.log_text():
        assert time.monotonic() < deadline, driver.log_tail()
        pub.publish(Bool(data=True))
        run.probe.spin_for(0.2)


def odometry_rows(inbox) -> np.ndarray:
    """``(stamp_ns, x, y, theta, v)`` of the odometry received."""
    return np.array([(adapters.time_to_ns(m.header.stamp), m.pose.pose.position.x,
                      m.pose.pose.position.y, yaw_of(m.pose.pose.orientation),
                      m.twist.twist.linear.x) for m in inbox.messages],
                    dtype=float).reshape(-1, 5)


def path_arrays(msg: Path):
    t = np.array([adapters.time_to_ns(p.header.stamp) for p in msg.poses], dtype=float)
    x = np.array([p.pose.position.x for p in msg.poses])
    y = np.array([p.pose.position.y for p in msg.poses])
    return t, x, y


def controller_values(diags) -> list[dict]:
    return [v for v in (adapters.diagnostics_values(m, "controller") for m in diags.messages)
            if v is not None]


class Robot:
    """The driver stand-in and the nodes of robot.launch.py in one domain, the motors on."""

    def __init__(self, tmp_path) -> None:
        from nav2_msgs.action import FollowPath
        from rclpy.action import ActionClient

        self.launch = robot_launch()
        driver = self.launch.node("ros2aria")
        self.ns = driver["namespace"]
        self.run = run = RosRun(tmp_path)
        probe = run.probe
        self.odom = probe.subscribe(f"/{self.ns}/odom", Odometry, 100000)
        self.paths = probe.subscribe("reference", Path, qos.REFERENCE)
        self.states = probe.subscribe("controller_state", Float64MultiArray, 100000)
        self.diags = probe.subscribe("/diagnostics", DiagnosticArray, 100000)
        self.driver = start_driver(run, self.ns, driver["parameters"])
        ctrl = self.launch.node("controller")
        self.ctrl = run.start("controller", params=ctrl["parameters"], remaps=ctrl["remappings"])
        enable_motors(run, self.driver, self.ns)
        ref = self.launch.node("reference")
        self.frame = ref["parameters"]["frame_id"]
        self.ref = run.start("reference", params=ref["parameters"], remaps=ref["remappings"])
        self.FollowPath = FollowPath
        self.client = ActionClient(probe.node, FollowPath, "follow_path")

    def close(self) -> None:
        print(self.run.logs())
        self.client.destroy()
        self.run.close()


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    require_nav2_msgs()
    robot = Robot(tmp_path_factory.mktemp("robot_ros2aria"))
    yield robot
    robot.close()


def test_robot_launch_tracks_c1_on_the_drivers_frames_and_clock(robot):
    probe = robot.run.probe
    assert probe.spin_until(lambda: len(robot.paths) > 0, 20.0), robot.run.logs()
    probe.spin_for(1.0)     # the node publishes twice at start; the later one is followed
    t_ref, x_ref, y_ref = path_arrays(robot.paths.last)
    start = t_ref[0]
    end = start + TRACK_S * 1e9
    assert probe.spin_until(lambda: len(robot.odom) and
                            adapters.time_to_ns(robot.odom.last.header.stamp) > end,
                            TRACK_S + 30.0, check=robot.run.nodes.check_alive), robot.run.logs()
    odom = odometry_rows(robot.odom)
    window = odom[(odom[:, 0] >= start) & (odom[:, 0] <= end)]
    assert len(window) > 0.9 * TRACK_S / 0.1, f"{len(window)} odometry samples"
    e = np.hypot(window[:, 1] - np.interp(window[:, 0], t_ref, x_ref),
                 window[:, 2] - np.interp(window[:, 0], t_ref, y_ref))
    travelled = float(np.sum(np.hypot(np.diff(window[:, 1]), np.diff(window[:, 2]))))
    period = np.diff(odom[:, 0]) * 1e-9
    rows = [adapters.controller_state_from_msg(m) for m in robot.states.messages]
    age = np.array([r["odom_age"] for r in rows if math.isfinite(r["odom_age"])])
    age_max = age.max() if len(age) else math.nan
    diag = controller_values(robot.diags)[-1]
    print(f"robot.launch.py on the ros2aria stand-in, C1: {len(window)} odometry samples in "
          f"{TRACK_S:.0f} s, {travelled:.2f} m travelled; tracking error mean "
          f"{e.mean() * 1e3:.2f} mm, rms {math.sqrt(np.mean(e ** 2)) * 1e3:.2f} mm, max "
          f"{e.max() * 1e3:.2f} mm; odometry every {np.median(period) * 1e3:.0f} ms "
          f"(p99 {np.percentile(period, 99) * 1e3:.0f} ms); odom_age at the ticks median "
          f"{np.median(age) * 1e3:.0f} ms, max {age_max * 1e3:.0f} ms; "
          f"odom_rejected {diag['odom_rejected']:.0f}, status {diag['status']}")
    assert diag["odom_rejected_frame"] == 0
    assert travelled > 0.9 * 0.5 * (TRACK_S - 2.0)     # it drove C1 (0.5 m/s after the ramp)
    assert e.mean() < MEAN_LIMIT and e.max() < MAX_LIMIT


def test_robot_launch_follow_path_goal_succeeds(robot):
    probe = robot.run.probe
    assert probe.spin_until(robot.client.server_is_ready, 20.0), robot.run.logs()
    p = robot.odom.last.pose.pose
    x0, y0, th = p.position.x, p.position.y, yaw_of(p.orientation)
    msg = Path()
    msg.header.frame_id = robot.frame
    along = np.arange(-0.1, 3.0 + 1e-9, 0.1)
    for i, s in enumerate(along):
        pose = PoseStamped()
        pose.header.frame_id = robot.frame
        pose.pose.position.x = x0 + s * math.cos(th)
        pose.pose.position.y = y0 + s * math.sin(th)
        if i == len(along) - 1:
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(th / 2), math.cos(th / 2)
        else:
            pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    sent = time.monotonic()
    future = robot.client.send_goal_async(robot.FollowPath.Goal(path=msg))
    assert probe.spin_until(future.done, 20.0)
    handle = future.result()
    assert handle.accepted
    result = handle.get_result_async()
    assert probe.spin_until(result.done, GOAL_TIMEOUT, check=robot.run.nodes.check_alive), \
        robot.run.logs()
    answer = result.result()
    end = robot.odom.last.pose.pose.position
    gx, gy = msg.poses[-1].pose.position.x, msg.poses[-1].pose.position.y
    dist = math.hypot(end.x - gx, end.y - gy)
    print(f"FollowPath in '{robot.frame}' on the stand-in: status {answer.status}, error_code "
          f"{answer.result.error_code} ({answer.result.error_msg}) after "
          f"{time.monotonic() - sent:.1f} s; robot {dist * 1e3:.1f} mm from the path's end")
    assert answer.status == GoalStatus.STATUS_SUCCEEDED
    assert answer.result.error_code == robot.FollowPath.Result.NONE
    assert dist < 0.05


def test_driver_frames_against_the_default_frames_are_refused_and_named(tmp_path):
    """What robot.launch.py gave the controller before it set the driver's frames: every
    odometry message refused, the robot held still, the log naming both frames and the
    parameters to set."""
    launch = robot_launch()
    driver = launch.node("ros2aria")
    ns = driver["namespace"]
    ctrl = launch.node("controller")
    params = {**ctrl["parameters"], "frame_id": "odom", "base_frame_id": "base_link"}
    run = RosRun(tmp_path)
    try:
        odom = run.probe.subscribe(f"/{ns}/odom", Odometry, 100000)
        diags = run.probe.subscribe("/diagnostics", DiagnosticArray, 10000)
        proc = start_driver(run, ns, driver["parameters"])
        node = run.start("controller", params=params, remaps=ctrl["remappings"])
        enable_motors(run, proc, ns)
        publish_reference(run.probe)
        line = wait_log(run, node, r"odometry ignored: [^\n]*", 20.0).group(0)
        run.probe.spin_for(3.0)
        diag = controller_values(diags)[-1]
        rows = odometry_rows(odom)
        moved = float(np.hypot(rows[:, 1], rows[:, 2]).max())
        print(f"default frames on the driver's odometry: '{line}'; "
              f"{diag['odom_rejected_frame']:.0f} refused of {diag['odom_received']:.0f}; "
              f"status {diag['status']}; robot moved {moved * 1e3:.1f} mm")
    finally:
        print(run.logs())
        run.close()
    assert f"'/{ns}/odom' -> '/{ns}/base_link'" in line
    assert "expected 'odom' -> 'base_link'" in line
    assert "set frame_id and base_frame_id" in line
    assert diag["odom_rejected_frame"] == diag["odom_received"] > 0
    assert diag["status"] == "NO_ODOMETRY" and moved == 0.0
