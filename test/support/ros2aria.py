"""A stand-in for the ros2aria driver that ``launch/robot.launch.py`` starts, driving the
package's Powerbot plant (:class:`dwmr_stsmc.core.plant.Powerbot`) on the wall clock.

It copies the driver's ROS interface as its source has it (wust-dcr/ros2aria at 609f847,
with the AriaCoda of its submodule, reedhedges/AriaCoda at 4f60425): each behaviour below
names the line it copies. Run as a process of its own (it imports nothing of ``support``)::

    python test/support/ros2aria.py --ros-args -r __ns:=/powerbot -p use_sonar:=false

:func:`start_driver` starts it in a :class:`support.nodes.RosRun`. What the driver has and
this has not: sonar, joint states, battery and robot_info, the gripper, the safety
system's topics (with ``use_safety_system`` on, every command is zero, as the driver's
stop flags start set and nothing here clears them).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

RATE_NS = 100_000_000   # one ARIA cycle: ArRobot.cpp:154 myCycleTime = 100 (ms), SIP-chained
WATCHDOG_NS = 1_000_000_000   # raiibot.cpp:99: no cmd_vel for 1 s -> velocity zero
WATCHDOG_CHECK_S = 0.1        # raiibot.cpp:92: create_wall_timer(0.1s, watchdog_cb)


def start_driver(run, namespace: str = "powerbot", parameters: dict | None = None):
    """This stand-in as a node process of ``run`` (a :class:`support.nodes.RosRun`) in
    ``namespace`` with ``parameters`` (the launch file's), once it is ready."""
    ros_args = ["-r", f"__ns:=/{namespace.strip('/')}"]
    for name, value in (parameters or {}).items():
        ros_args += ["-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    return run.start(sys.executable, name="ros2aria", args=[str(Path(__file__))],
                     ros_args=ros_args)


def _node_class():
    from geometry_msgs.msg import TransformStamped, Twist
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Bool

    from dwmr_stsmc.core.geometry import Pose, yaw_to_quaternion
    from dwmr_stsmc.core.plant import Powerbot
    from dwmr_stsmc.ros.wire import adapters
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:      # not on PyPI: /tf only where it is installed, as the simulator
        TFMessage = None

    class Ros2AriaStandIn(Node):
        def __init__(self) -> None:
            super().__init__("ros2aria")                       # ros2aria.cpp:25
            self._dwmr_parameters_checked = True   # rclcpp ignores undeclared ones (port)
            # ros2aria.cpp:105-111: the driver's only parameters.
            self.use_sonar = self.declare_parameter("use_sonar", True).value
            self.declare_parameter("num_of_sonars", 0)
            self.use_safety_system = self.declare_parameter("use_safety_system", True).value
            ns = self.get_namespace()
            self.ns = "" if ns == "/" else ns                     # ros2aria.cpp:86
            # raiibot.cpp:24: rclcpp::Clock::make_shared(), the system clock, stamps
            # everything (publish.cpp:5) and runs the watchdog (raiibot.cpp:84, 98).
            self.clock = self.get_clock()
            # ARIA's pose starts at zero on connection: the plant at rest there.
            self.plant = Powerbot(pose=Pose(0.0, 0.0, 0.0), t=0.0)
            self.t0 = time.monotonic_ns()
            self.full_torque = self.plant.torque_limit
            self.motors_enabled = True
            self.set_v = self.set_w = 0.0          # ArRobot::setVel / setRotVel, SI units
            self.sip = self.plant.take_odometry()[-1]
            self.create_subscription(Twist, "cmd_vel", self._on_cmd_vel, 10)  # ros2aria.cpp:46
            self.create_subscription(Bool, "clutch", self._on_clutch, 10)     # ros2aria.cpp:48
            self._set_motors(False)                                           # ros2aria.cpp:59
            # ros2aria.cpp:61: depth 1000, rclcpp's default reliability (reliable).
            self.pose_pub = self.create_publisher(Odometry, "odom", QoSProfile(depth=1000))
            # ros2aria.cpp:62: tf2_ros::TransformBroadcaster, /tf at depth 100.
            self.tf_pub = (None if TFMessage is None
                           else self.create_publisher(TFMessage, "/tf", QoSProfile(depth=100)))
            self._TFMessage, self._TransformStamped = TFMessage, TransformStamped
            self.last_poke_ns = self.clock.now().nanoseconds       # raiibot.cpp:91
            self.create_timer(WATCHDOG_CHECK_S, self._watchdog)    # raiibot.cpp:92
            # ros2aria.cpp:84: publish() is a sensor interpretation task, run once per ARIA
            # cycle; the cycle is chained to the SIP packets, one per 100 ms.
            self.create_timer(RATE_NS * 1e-9, self._cycle)
            self.get_logger().info(f"NAMESPACE = {self.ns}")      # ros2aria.cpp:87
            self.get_logger().info("ready")

        # --- the robot ---------------------------------------------------------------
        def _set_motors(self, enabled: bool) -> None:
            """ArRobot::enableMotors / disableMotors: without torque the plant coasts
            (torque_reduction 1 is 'motors off' in the plant's terms)."""
            self.motors_enabled = enabled
            self.plant.torque_limit = self.full_torque if enabled else 0.0

        def _plant_time(self) -> float:
            return (time.monotonic_ns() - self.t0) * 1e-9

        def _cycle(self) -> None:
            """One ARIA cycle in ArRobot's sync task order (ArRobot.cpp:363-369): the SIP's
            packet handler, the sensor interpretation tasks (the driver's publish()), the
            state reflector that sends the set velocity to the firmware."""
            t = self._plant_time()
            self.plant.advance(t)
            samples = self.plant.take_odometry()
            if samples:
                self.sip = samples[-1]
            self._publish()
            # ArRobot.cpp:3640 and 3907-3942: VEL in whole mm/s, RVEL in whole deg/s.
            v = round(self.set_v * 1e3) * 1e-3
            w = math.radians(round(math.degrees(self.set_w)))
            self.plant.command(t, v, w)

        def _publish(self) -> None:
            now = self.clock.now()                                # publish.cpp:5
            s = self.sip
            # pose.cpp:28-42: pose in m and rad, twist from getVel() / getRotVel(), frames
            # namespace + "/odom" and namespace + "/base_link" (with the leading slash).
            msg = adapters.odometry_msg(now.nanoseconds, s.x, s.y, s.theta, s.v, s.w,
                                        frame_id=self.ns + "/odom",
                                        child_frame_id=self.ns + "/base_link")
            if self.pose_pub.get_subscription_count() > 0:        # pose.cpp:58
                self.pose_pub.publish(msg)
            if self.tf_pub is not None:                           # pose.cpp:44-50, 63-64
                tf = self._TransformStamped()
                tf.header = msg.header
                tf.child_frame_id = msg.child_frame_id
                tf.transform.translation.x, tf.transform.translation.y = s.x, s.y
                (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
                 tf.transform.rotation.w) = yaw_to_quaternion(s.theta)
                self.tf_pub.publish(self._TFMessage(transforms=[tf]))

        # --- commands ----------------------------------------------------------------
        def _on_cmd_vel(self, msg) -> None:
            x, z = msg.linear.x, msg.angular.z
            self.get_logger().info(f"cmd_vel: x:{x:f} y:{msg.linear.y:f} z:{z:f}")  # cmd_vel.cpp:29
            self.last_poke_ns = self.clock.now().nanoseconds      # cmd_vel.cpp:33
            if self.use_safety_system:         # cmd_vel.cpp:37-41, ros2aria.hpp:67-69
                x = z = 0.0
            self.set_v, self.set_w = x, z                         # cmd_vel.cpp:49-54

        def _on_clutch(self, msg) -> None:
            self._set_motors(bool(msg.data))                      # clutch.cpp:8-11
            self.get_logger().info(f"motors {'enabled' if msg.data else 'disabled'}")

        def _watchdog(self) -> None:
            if self.clock.now().nanoseconds - self.last_poke_ns > WATCHDOG_NS:  # raiibot.cpp:99
                self.set_v = self.set_w = 0.0                     # raiibot.cpp:102-103

    return Ros2AriaStandIn


def main() -> int:
    from dwmr_stsmc.ros.process.runtime import run_node

    return run_node(_node_class())


if __name__ == "__main__":
    sys.exit(main())
