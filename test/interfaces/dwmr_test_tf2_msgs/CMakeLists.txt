# A stand-in for tf2_msgs with only the TFMessage message (ROS 2 Jazzy's definition), so that
# `from tf2_msgs.msg import TFMessage` works in the tests exactly as it does on a robot with
# ros-jazzy-tf2-msgs (and its DDS type name, tf2_msgs::msg::dds_::TFMessage_, is the real
# one's). Built by scripts/build-test-interfaces; never installed beside a real tf2_msgs.
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
