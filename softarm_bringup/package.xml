<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_bringup</name>
  <version>0.1.0</version>
  <description>Bring-up of the simulated, emulated and real rigs (softarm-bringup, launch files), the demo (softarm-demo) and the bag tools.</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>  <!-- launch/*.launch.py, on rigs with a full Jazzy -->
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>  <!-- marker_node -->
  <exec_depend>softarm_interfaces</exec_depend>
  <!-- the nodes it starts, and the modules the demo and the bag tools import -->
  <exec_depend>softarm_sim</exec_depend>
  <exec_depend>softarm_cpg</exec_depend>
  <exec_depend>softarm_estimator</exec_depend>
  <exec_depend>softarm_learner</exec_depend>
  <exec_depend>softarm_ros</exec_depend>  <!-- node main, parameters, JointState parsing, names, bags -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>softarm_core</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
