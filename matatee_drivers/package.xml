<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>matatee_drivers</name>
  <version>0.1.0</version>
  <description>MA-TEE drivers: magnetometer array and IMU over serial, UR5 over RTDE, bag recorder.</description>
  <maintainer email="dev@matatee.invalid">MA-TEE developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>matatee_msgs</exec_depend>
  <exec_depend>matatee_common</exec_depend>
  <exec_depend>matatee_core</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
