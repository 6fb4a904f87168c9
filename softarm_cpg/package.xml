<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_cpg</name>
  <version>0.1.0</version>
  <description>Central pattern generator (three coupled phase/amplitude oscillators) for the softarm tendon motors.</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>  <!-- cpg/trajectory: the command ahead -->
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>softarm_core</exec_depend>
  <exec_depend>softarm_ros</exec_depend>  <!-- node main, parameters, stamps, arrays -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
