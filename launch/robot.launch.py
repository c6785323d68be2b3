"""The controller on a real Powerbot through the ros2aria driver.

    ros2 launch dwmr_stsmc robot.launch.py trajectory:=C1

The driver (package ``ros2aria``, https://github.com/wust-dcr/ros2aria) runs in the
namespace ``robot_ns`` and so publishes ``/<robot_ns>/odom`` (nav_msgs/Odometry, frames
``/<robot_ns>/odom`` -> ``/<robot_ns>/base_link``) and subscribes ``/<robot_ns>/cmd_vel``
(geometry_msgs/Twist, 1 s watchdog); the controller's, the reference's and the recorder's
``odom`` and ``cmd_vel`` are remapped onto them, and their frames are the driver's. The
driver starts with the motors disabled: enable them (``ros2 topic pub --once
/<robot_ns>/clutch std_msgs/msg/Bool '{data: true}'``) when the robot stands clear, before
the reference starts ``start_delay`` seconds after it is published. ``record:=true``
records a bag. The driver always opens /dev/ttyS0 (docs/robot.md): ``port`` is there
only to refuse another port instead of ignoring it.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

# ros2aria opens this port whatever it is given: RAIIBot(this, "/dev/ttyS0") in its
# ros2aria.cpp, appended as -robotPort after ARIA's default arguments, which it never
# loads (it does not call Aria::init(), which registers /etc/Aria.args and ARIAARGS).
DRIVER_PORT = "/dev/ttyS0"


def refuse_other_port(context):
    """Stop the launch when ``port`` names another port than the driver's (a port the
    driver would not open, while the robot's is left unread)."""
    port = context.launch_configurations.get("port", DRIVER_PORT)
    if port != DRIVER_PORT:
        raise RuntimeError(f"port:={port}: ros2aria always opens {DRIVER_PORT} (hard-coded; "
                           "it reads no port parameter, ARIAARGS or /etc/Aria.args); connect "
                           f"the robot there or change the driver (docs/robot.md)")
    return []


def generate_launch_description():
    config = PathJoinSubstitution([FindPackageShare("dwmr_stsmc"), "config"])
    robot_ns = LaunchConfiguration("robot_ns")
    odom_topic = ["/", robot_ns, "/odom"]
    cmd_topic = ["/", robot_ns, "/cmd_vel"]
    # The driver's frame ids are its namespace + "/odom" and + "/base_link" (its pose.cpp);
    # the frame checks ignore the leading slash it writes.
    odom_frame = ParameterValue([robot_ns, "/odom"], value_type=str)
    base_frame = ParameterValue([robot_ns, "/base_link"], value_type=str)
    return LaunchDescription([
        DeclareLaunchArgument("robot_ns", default_value="powerbot",
                              description="namespace of the ros2aria driver"),
        DeclareLaunchArgument("port", default_value=DRIVER_PORT,
                              description="the driver opens /dev/ttyS0 only: another port "
                                          "stops the launch"),
        DeclareLaunchArgument("trajectory", default_value="C1"),
        DeclareLaunchArgument("controller", default_value="stsmc"),
        DeclareLaunchArgument("start_delay", default_value="5.0",
                              description="s between publishing the reference and its start"),
        DeclareLaunchArgument("record", default_value="false", description="record a bag"),
        OpaqueFunction(function=refuse_other_port),
        Node(package="ros2aria", executable="ros2aria", name="ros2aria", namespace=robot_ns,
             output="screen",
             parameters=[{"use_sonar": False, "use_safety_system": False}]),
        Node(package="dwmr_stsmc", executable="reference", name="reference", output="screen",
             parameters=[PathJoinSubstitution([config, "reference.yaml"]),
                         {"trajectory": LaunchConfiguration("trajectory"),
                          "start_delay": LaunchConfiguration("start_delay"),
                          "frame_id": odom_frame}],
             remappings=[("odom", odom_topic)]),
        Node(package="dwmr_stsmc", executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"]),
                         {"controller": LaunchConfiguration("controller"),
                          "frame_id": odom_frame, "base_frame_id": base_frame}],
             remappings=[("odom", odom_topic), ("cmd_vel", cmd_topic)]),
        Node(package="dwmr_stsmc", executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[PathJoinSubstitution([config, "recorder.yaml"])],
             remappings=[("odom", odom_topic), ("cmd_vel", cmd_topic)]),
    ])
