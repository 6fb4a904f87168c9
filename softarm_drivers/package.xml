<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_drivers</name>
  <version>0.1.0</version>
  <description>Rig drivers: 3D Guidance trakSTAR tracker (RS-232) and Dynamixel tendon motors, with device emulators.</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>softarm_ros</exec_depend>  <!-- node main, parameters, diagnostics, JointState parsing -->
  <exec_depend>softarm_sim</exec_depend>  <!-- PCC kinematics of the pcc_rig emulator -->
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>  <!-- cpg/trajectory: the command ahead -->
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-yaml</exec_depend>  <!-- pcc_rig emulator: reads the nodes parameter files -->
  <exec_depend>dynamixel_sdk</exec_depend>
  <exec_depend>softarm_core</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
