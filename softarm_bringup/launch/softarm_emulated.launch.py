"""The emulated rig (no hardware) for a full ROS 2 Jazzy install:

    ros2 launch softarm_bringup softarm_emulated.launch.py policy_file:=$PWD/runs/policy/policy.npz
    ros2 launch softarm_bringup softarm_emulated.launch.py arm:=twin   # the MuJoCo twin behind the devices

pcc_rig_emulator (the Dynamixels and the trakSTAR on two pseudo-terminals with the PCC arm, or
the twin, between them, reading the drivers' own YAML), tracker_node and motor_node on its ptys, cpg_node,
estimator_node and learner_node, on the wall clock. From softarm_bringup.description, the same
as `softarm-bringup --rig emulated` (tests/test_bringup_description.py checks that they agree).
"""

from softarm_bringup.launching import launch_description


def generate_launch_description():  # -> launch.LaunchDescription
    return launch_description("emulated")
