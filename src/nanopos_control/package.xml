<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nanopos_control</name>
  <version>0.1.0</version>
  <description>Damping and tracking control laws, repetitive control, hysteresis compensation, LTI analysis and tuning.</description>
  <maintainer email="maintainers@nanopos.dev">nanopos maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>nanopos_msgs</exec_depend>
  <exec_depend>nanopos_plant</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- no rosdep key: the pip name (requirements.txt pins it) -->
  <exec_depend>control</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
