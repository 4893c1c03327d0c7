<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>twinfit_bringup</name>
  <version>0.1.0</version>
  <description>Launch files and installed configuration for a real two-UR5e twinfit cell.</description>
  <maintainer email="dev@twinfit.example.org">twinfit developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>twinfit_ros</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
