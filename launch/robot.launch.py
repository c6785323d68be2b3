"""The controller on a real Powerbot through the ros2aria driver.

    ros2 launch dwmr_stsmc robot.launch.py port:=/dev/ttyUSB0 trajectory:=C1

The driver (package ``ros2aria``, https://github.com/wust-dcr/ros2aria) runs in the
namespace ``robot_ns`` and so publishes ``/<robot_ns>/odom`` (nav_msgs/Odometry) and
subscribes ``/<robot_ns>/cmd_vel`` (geometry_msgs/Twist, 1 s watchdog); the controller's
``odom`` and ``cmd_vel`` are remapped onto them. The driver starts with the motors
disabled: enable them (``ros2 topic pub --once /<robot_ns>/clutch std_msgs/Bool
'{data: true}'`` on ros2aria) when the robot stands clear. The reference starts
``start_delay`` seconds after it is published; ``record:=true`` records a bag.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    config = PathJoinSubstitution([FindPackageShare("dwmr_stsmc"), "config"])
    robot_ns = LaunchConfiguration("robot_ns")
    odom_topic = ["/", robot_ns, "/odom"]
    cmd_topic = ["/", robot_ns, "/cmd_vel"]
    return LaunchDescription([
        DeclareLaunchArgument("robot_ns", default_value="powerbot",
                              description="namespace of the ros2aria driver"),
        DeclareLaunchArgument("port", default_value="/dev/ttyUSB0",
                              description="serial port of the Powerbot"),
        DeclareLaunchArgument("trajectory", default_value="C1"),
        DeclareLaunchArgument("controller", default_value="stsmc"),
        DeclareLaunchArgument("start_delay", default_value="5.0",
                              description="s between publishing the reference and its start"),
        DeclareLaunchArgument("record", default_value="false", description="record a bag"),
        Node(package="ros2aria", executable="ros2aria", name="ros2aria", namespace=robot_ns,
             output="screen",
             parameters=[{"port": LaunchConfiguration("port"), "use_sonar": False,
                          "use_safety_system": False}]),
        Node(package="dwmr_stsmc", executable="reference", name="reference", output="screen",
             parameters=[PathJoinSubstitution([config, "reference.yaml"]),
                         {"trajectory": LaunchConfiguration("trajectory"),
                          "start_delay": LaunchConfiguration("start_delay")}]),
        Node(package="dwmr_stsmc", executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"]),
                         {"controller": LaunchConfiguration("controller")}],
             remappings=[("odom", odom_topic), ("cmd_vel", cmd_topic)]),
        Node(package="dwmr_stsmc", executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record")),
             parameters=[PathJoinSubstitution([config, "recorder.yaml"])],
             remappings=[("odom", odom_topic), ("cmd_vel", cmd_topic)]),
    ])
