# A stand-in for nav2_msgs with only the FollowPath action and the SpeedLimit and
# CollisionMonitorState messages (ROS 2 Jazzy's definitions, copied), so that
# `from nav2_msgs.action import FollowPath` and `from nav2_msgs.msg import SpeedLimit` work in
# the tests exactly as they do on a robot with ros-jazzy-nav2-msgs. Built by
# scripts/build-test-interfaces; never installed beside a real nav2_msgs.
cmake_minimum_required(VERSION 3.16)
project(nav2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(std_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "action/FollowPath.action"
  "msg/SpeedLimit.msg"
  "msg/CollisionMonitorState.msg"
  DEPENDENCIES nav_msgs std_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
