<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- The TFMessage part of ROS 2 Jazzy's tf2_msgs (geometry2, BSD-3-Clause), which is not on PyPI.
     tools/gen_tf2_msgs.sh builds it into the virtual environment. -->
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/TFMessage only, generated for a pip-installed ROS 2 Jazzy</description>
  <maintainer email="ca-i2p-ros@users.noreply.github.com">ca-i2p-ros developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
