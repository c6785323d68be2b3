<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- Named nav2_msgs on purpose: the same import works here and with the real package. -->
  <name>nav2_msgs</name>
  <version>1.3.0</version>
  <description>Test stand-in for nav2_msgs: only action/FollowPath and msg/SpeedLimit, the ROS 2 Jazzy definitions.</description>
  <maintainer email="dev@dwmr.invalid">dwmr_stsmc developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>nav_msgs</depend>
  <depend>std_msgs</depend>
  <depend>action_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
