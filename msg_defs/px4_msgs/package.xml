<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>px4_msgs</name>
  <version>1.16.0</version>
  <description>The px4_msgs messages DECO-ROS uses, copied unchanged: five from PX4/px4_msgs v1.16.0
    (commit 392e831c1f659429ca83902e66820d7094591410) and AuxGlobalPosition from release/1.18
    (commit 598c7aad7b2386f9406ebd2a2f841619fddc3c78). Skip this package where the real px4_msgs
    (release/1.16 or release/1.18) is built.</description>
  <maintainer email="deco-ros@example.org">DECO-ROS team</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
