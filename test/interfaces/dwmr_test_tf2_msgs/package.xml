<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- Named tf2_msgs on purpose: the same import works here and with the real package. -->
  <name>tf2_msgs</name>
  <version>0.36.4</version>
  <description>Test stand-in for tf2_msgs: only msg/TFMessage, the ROS 2 Jazzy definition.</description>
  <maintainer email="dev@dwmr.invalid">dwmr_stsmc developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
