"""The graph's names and QoS as every node and client uses them (docs/DESIGN.md §10).

Names are relative (they resolve in the node's namespace, ``/softarm`` by default) except the
ROS-wide ``/diagnostics``, ``/clock`` and ``/parameter_events``.

cpg_node holds the action in force as parameters; learner_node confirms an applied action
through ``/parameter_events`` by these same names, so they live here rather than in either node.
"""

from __future__ import annotations

from typing import Any, Final

from softarm_core.layout import ArmLayout

# ------------------------------------------------------------------ topics
TRACKER_POSE: Final = "tracker/pose"  # geometry_msgs/PoseStamped: the tip in softarm_base (tracker_node, sim_node)
JOINT_STATES: Final = "joint_states"  # sensor_msgs/JointState: measured tendons (motor_node, sim_node)
CPG_COMMAND: Final = "cpg/command"  # sensor_msgs/JointState: commanded tendons (cpg_node)
CPG_TRAJECTORY: Final = "cpg/trajectory"  # trajectory_msgs/JointTrajectory: the command ahead (cpg_node)
MAX_HORIZON_S: Final = 1.0  # s: consumers refuse a cpg/trajectory spanning longer (a runaway publisher)
CPG_PARAMS: Final = "cpg/params"  # std_msgs/Float64MultiArray: the action (learner_node)
ESTIMATOR_FEATURES: Final = "estimator/features"  # std_msgs/Float64MultiArray (estimator_node)
ESTIMATOR_FEATURES_NAMED: Final = "estimator/features_named"  # diagnostic_msgs/DiagnosticArray, same values
LEARNER_PROGRESS: Final = "learner/progress"  # diagnostic_msgs/DiagnosticStatus (learner_node)
MARKERS: Final = "markers"  # visualization_msgs/MarkerArray (marker_node)
DIAGNOSTICS: Final = "/diagnostics"  # diagnostic_msgs/DiagnosticArray (drivers, learner_node)
CLOCK: Final = "/clock"  # rosgraph_msgs/Clock (sim_node with publish_clock)
PARAMETER_EVENTS: Final = "/parameter_events"  # rcl_interfaces/ParameterEvent (every node, by rclpy)

# ------------------------------------------------------------------ services and the action
CPG_RESET: Final = "cpg/reset"  # std_srvs/Trigger
ESTIMATOR_RESET: Final = "estimator/reset"  # std_srvs/Trigger
SIM_RESET: Final = "sim/reset"  # std_srvs/Trigger
MOTOR_ENABLE_TORQUE: Final = "motor/enable_torque"  # std_srvs/SetBool
LEARNER_SET_TARGET: Final = "learner/set_target"  # softarm_interfaces/SetTarget
LEARNER_SAVE_POLICY: Final = "learner/save_policy"  # std_srvs/Trigger
LEARNER_RELOAD_POLICY: Final = "learner/reload_policy"  # std_srvs/Trigger
LEARNER_REACH_TARGET: Final = "learner/reach_target"  # softarm_interfaces/ReachTarget (action)


# ------------------------------------------------------------------ QoS
# Every profile is reliable, volatile, keep-last: only the depth (a local queue, not on the wire)
# differs. Nothing is latched (transient local): a late joiner waits for the next sample.
QOS_DEPTHS: Final = {
    # What every publisher of the graph offers, and what a subscriber that keeps pace asks for
    # (commands, features, diagnostics): rclpy's profile for a plain depth of 10.
    "TOPIC_QOS": 10,
    # A subscriber that wants every sample of an 80-100 Hz stream through a short stall of its
    # process (marker_node's tip path, the identification's recording, the demo's views).
    "STREAM_QOS": 100,
    # A subscriber that reduces every sample of a sensor stream (the estimator's poses, the
    # learner's joint_states): at 100 Hz x time_scale 5 a queue of 10 overflows in a 20 ms stall.
    "SENSOR_QOS": 500,
    # The bag recorder: a busy recorder must not drop what it was asked to keep.
    "RECORD_QOS": 1000,
    # Services and the action's goal service: requests wait in DDS until an executor thread
    # takes them, and the default depth of 10 drops all but 10 of a burst. Keep-last, so a flood
    # is bounded.
    "SERVICE_QOS": 1000,
}


def __getattr__(name: str) -> Any:
    """``TOPIC_QOS`` ... ``SERVICE_QOS`` (one per QOS_DEPTHS entry) and ``PARAMETER_EVENTS_QOS``
    (/parameter_events as rclpy publishes it): rclpy profiles, made on first use, so the names
    above import without ROS (the bag reader and the identification run without it)."""
    if name == "PARAMETER_EVENTS_QOS":
        from rclpy.qos import qos_profile_parameter_events as profile
    elif name in QOS_DEPTHS:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        profile = QoSProfile(
            depth=QOS_DEPTHS[name],
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = profile
    return profile


# ------------------------------------------------------------------ cpg_node's action parameters
def amplitude_params(layout: ArmLayout) -> list[str]:
    """``amplitude_j``: the amplitude of tendon j = 1..3N, m."""
    return [f"amplitude_{j}" for j in range(1, layout.n_tendons + 1)]


def phase_params(layout: ArmLayout) -> list[str]:
    """``phase_j1_deg``: oscillator j relative to oscillator 1 (j = 2..3N), degrees."""
    return [f"phase_{j}1_deg" for j in range(2, layout.n_tendons + 1)]


def action_params(layout: ArmLayout) -> list[str]:
    """cpg_node's parameters that hold the action in force, in action order."""
    return amplitude_params(layout) + phase_params(layout)
