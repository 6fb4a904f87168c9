<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_sim</name>
  <version>0.1.0</version>
  <description>Piecewise-constant-curvature simulator of one soft-arm module, with actuator lag, tracker noise and latency.</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>  <!-- cpg/trajectory: the command ahead -->
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>  <!-- identification: least_squares -->
  <exec_depend>softarm_core</exec_depend>
  <exec_depend>python3-yaml</exec_depend>  <!-- calibration.py reads parameter files (overlays) -->
  <exec_depend>softarm_cpg</exec_depend>  <!-- CPG numerics for the plants and steady features -->
  <exec_depend>softarm_ros</exec_depend>  <!-- node main, parameters, stamps, JointState parsing, names, bags (softarm-identify) -->
  <exec_depend>python3-mujoco-pip</exec_depend>  <!-- the physics twin (twin.py): PyPI only, rosdep uses pip -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>softarm_estimator</test_depend>  <!-- test_twin measures through the lock-in estimator -->
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
