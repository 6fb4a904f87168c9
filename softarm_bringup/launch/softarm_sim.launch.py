"""The simulated rig for a full ROS 2 Jazzy install (ros-jazzy-ros-base brings launch_ros):

    ros2 launch softarm_bringup softarm_sim.launch.py policy_file:=$PWD/runs/policy/policy.npz time_scale:=10.0

sim_node, cpg_node, estimator_node and learner_node in /softarm with their packages' YAML;
time_scale > 0 runs the graph on the simulator's /clock (use_sim_time elsewhere), 0 on the wall
clock; fidelity:=kinematic|realistic|twin picks the simulator's back end (twin: the MuJoCo physics
twin). The nodes, parameters and defaults come from softarm_bringup.description, the same as
`softarm-bringup --rig sim` (tests/test_bringup_description.py checks that they agree);
`ros2 launch ... --show-args` lists the arguments.
"""

from softarm_bringup.launching import launch_description


def generate_launch_description():  # -> launch.LaunchDescription
    return launch_description("sim")
