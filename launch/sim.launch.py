"""The closed loop in simulation: Powerbot simulator (owning /clock), reference, controller.

    ros2 launch dwmr_stsmc sim.launch.py trajectory:=C2 controller:=fosmc_bl profile:=harsh

Every node runs on the simulator's clock (use_sim_time). ``lockstep:=true`` makes the
result independent of the machine's load; ``record:=true`` adds the recorder. Parameters
come from config/*.yaml; the arguments override a few of them.
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription


def generate_launch_description():
    config = PathJoinSubstitution([FindPackageShare("dwmr_stsmc"), "config"])
    trajectory = LaunchConfiguration("trajectory")
    controller = LaunchConfiguration("controller")
    profile = LaunchConfiguration("profile")
    lockstep = LaunchConfiguration("lockstep")
    record = LaunchConfiguration("record")
    return LaunchDescription([
        DeclareLaunchArgument("trajectory", default_value="C1",
                              description="C1, C2, circle, backward_circle, figure8, line"),
        DeclareLaunchArgument("controller", default_value="stsmc",
                              description="stsmc, fosmc_bl or kanayama"),
        DeclareLaunchArgument("profile", default_value="sip100",
                              description="simulator profile: nominal, sip100, harsh"),
        DeclareLaunchArgument("lockstep", default_value="false",
                              description="advance the clock only when each command arrived"),
        DeclareLaunchArgument("record", default_value="false", description="record a bag"),
        Node(package="dwmr_stsmc", executable="simulator", name="simulator", output="screen",
             parameters=[PathJoinSubstitution([config, "simulator.yaml"]),
                         {"profile": profile, "lockstep": lockstep, "publish_clock": True}]),
        Node(package="dwmr_stsmc", executable="reference", name="reference", output="screen",
             parameters=[PathJoinSubstitution([config, "reference.yaml"]),
                         {"trajectory": trajectory, "use_sim_time": True}]),
        Node(package="dwmr_stsmc", executable="controller", name="controller", output="screen",
             parameters=[PathJoinSubstitution([config, "controller.yaml"]),
                         {"controller": controller, "use_sim_time": True,
                          "lockstep": lockstep}]),
        Node(package="dwmr_stsmc", executable="recorder", name="recorder", output="screen",
             condition=IfCondition(record),
             parameters=[PathJoinSubstitution([config, "recorder.yaml"]),
                         {"use_sim_time": True}]),
    ])
