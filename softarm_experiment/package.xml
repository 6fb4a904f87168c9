<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softarm_experiment</name>
  <version>0.1.0</version>
  <description>The paper's batch experiment: learners trained and evaluated in-process on the simulated arm (softarm-experiment), and sweeps of it and of benchmark cells over seeds on a process pool or a Ray cluster (softarm-sweep).</description>
  <maintainer email="softarm-dev@example.com">softarm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>softarm_core</exec_depend>
  <exec_depend>softarm_cpg</exec_depend>
  <exec_depend>softarm_estimator</exec_depend>
  <exec_depend>softarm_learner</exec_depend>
  <exec_depend>softarm_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>  <!-- the sweep's Student-t intervals -->
  <exec_depend>python3-yaml</exec_depend>  <!-- the sweep's grid file -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>  <!-- one BLAS thread for the tiny updates -->
  <exec_depend>python3-ray-pip</exec_depend>  <!-- softarm-sweep on a Ray cluster (PyPI only: rosdep installs it with pip) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
