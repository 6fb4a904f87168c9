<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 glue shared by every softarm node: the graph's names and QoS, the node main, one parameter system, labelled arrays, stamps, JointState parsing, diagnostics, bags.</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>softarm_core</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>  <!-- bag.py reads and writes rosbag2: PyPI only, rosdep uses pip -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
