<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mobi_viewer</name>
  <version>0.1.0</version>
  <description>The live view: a Foxglove WebSocket server and the local status page (the Lisp machine's display).</description>
  <maintainer email="mobi@example.com">Mobi developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>mobi_common</exec_depend>
  <exec_depend>mobi_interfaces</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- foxglove-sdk (python module foxglove) is a pip dependency: requirements.lock -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>mobi_launch</test_depend>
  <test_depend>chromium</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
