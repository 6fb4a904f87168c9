"""sim_node's parameters, declared up front: the arm's geometry and calibration (read by
:meth:`~softarm_sim.calibration.SimModel.from_parameters`), the fidelity effects, the time keeping."""

from __future__ import annotations

from rclpy.parameter import Parameter

from softarm_ros.params import Param

from .calibration import GEOMETRY_PARAMS, LISTS
from .fidelity import PRESETS

_FIDELITY_DOCS = {
    "actuator_lag_s": "first-order lag time constant of each tendon actuator, s",
    "latency_s": "delay from a tip pose to its tracker sample being published, s",
    "tracker_rate_hz": "tracker sample rate (0 = one sample per sim step), Hz",
    "noise_std_m": "white position noise per axis (std), m",
    "bias_std_m": "slowly varying position bias per axis (std), m",
    "bias_tau_s": "time constant of the bias drift, s",
    "quantization_m": "position quantisation step (0 = none), m",
}

PARAMS = [
    Param(
        "modules",
        1,
        "modules of the arm in series (three tendons each; joint names tendon_1..tendon_3N); "
        "the geometry below applies to every module unless module_* lists it per module",
        (1, 100),
        read_only=True,
    ),
    Param("rest_length", 0.25, "module rest length L0, m", (0.01, 10.0), read_only=True),
    Param("actuator_radius", 0.05, "actuator distance d from the backbone, m", (0.001, 1.0), read_only=True),
    Param("bias", 0.01, "fixed bias shortening b of every actuator, m", (0.0, 10.0), read_only=True),
    # A mismatched arm (softarm_sim/calibration.py; softarm-identify writes these): unset = nominal.
    Param(
        "module_rest_length",
        Parameter.Type.DOUBLE_ARRAY,
        "L0 of each module, N values, m (unset: rest_length for every module)",
        read_only=True,
    ),
    Param(
        "module_actuator_radius",
        Parameter.Type.DOUBLE_ARRAY,
        "d of each module, N values, m (unset: actuator_radius for every module)",
        read_only=True,
    ),
    Param(
        "module_bias",
        Parameter.Type.DOUBLE_ARRAY,
        "b of each module, N values, m (unset: bias for every module)",
        read_only=True,
    ),
    Param(
        "tendon_gains",
        Parameter.Type.DOUBLE_ARRAY,
        "per tendon, 3N values: the arm bends under "
        "gain*x + offset of the motor position x (joint_states reports x) (unset: 1.0 each)",
        read_only=True,
    ),
    Param(
        "tendon_offsets",
        Parameter.Type.DOUBLE_ARRAY,
        "per tendon, 3N values, m: see tendon_gains (unset: 0.0 each)",
        read_only=True,
    ),
    Param(
        "tracker_translation",
        Parameter.Type.DOUBLE_ARRAY,
        "x, y, z of softarm_base in the tracker frame, "
        "m: poses are published as the tracker sees them, p_tracker = R p + t (unset: 0, 0, 0)",
        read_only=True,
    ),
    Param(
        "tracker_rpy_deg",
        Parameter.Type.DOUBLE_ARRAY,
        "roll, pitch, yaw of softarm_base in the tracker frame, deg, R = Rz(yaw) Ry(pitch) Rx(roll) (unset: 0, 0, 0)",
        read_only=True,
    ),
    Param(
        "fidelity",
        "kinematic",
        f"fidelity preset: {' | '.join(PRESETS)} | twin (the MuJoCo physics twin in "
        "place of the PCC arm: 80 Hz tracker, 20 ms latency, no noise); the *_s/*_m/*_hz parameters below "
        "override single effects",
        read_only=True,
    ),
    Param(
        "twin_params",
        "",
        "with fidelity twin: the twin's physical parameters, a YAML file ('' = the "
        "installed share/softarm_sim/config/twin.yaml)",
        read_only=True,
    ),
    *(
        Param(n, Parameter.Type.DOUBLE, f"{doc} (unset: from the preset)", (0.0, 1e6), read_only=True)
        for n, doc in _FIDELITY_DOCS.items()
    ),
    Param("seed", -1, "random seed of the tracker noise (< 0: fresh entropy)", (-1, 2**31 - 1), read_only=True),
    Param("frame_id", "softarm_base", "frame of the published pose", read_only=True),
    Param("min_tendon", 0.0, "commands are clamped to [min_tendon, max_tendon], m", (-1.0, 1.0), read_only=True),
    Param("max_tendon", 0.06, "commands are clamped to [min_tendon, max_tendon], m", (0.0, 1.0), read_only=True),
    Param(
        "command_delay_s",
        0.1,
        "the arm follows each command this long after its stamp; with "
        "sync_to_command and cpg/command alone also how far the CPG may lag the clock "
        "(> CPG period + step_s), s",
        (0.0, 1.0),
        read_only=True,
    ),
    Param(
        "step_s", 0.01, "simulation step: joint_states period and sim clock increment, s", (1e-4, 1.0), read_only=True
    ),
    Param("publish_clock", False, "own simulated time and publish /clock (others: use_sim_time:=true)", read_only=True),
    Param("time_scale", 1.0, "with publish_clock: sim seconds per wall second (an upper bound)", (0.01, 1000.0)),
    Param(
        "clock_period_s",
        0.0,
        "with publish_clock: /clock at most this often in sim time, and always at a time the "
        "lock-step waits at (0: every step); each /clock wakes every use_sim_time node, so a "
        "coarser clock leaves them more CPU; their timers then tick at this period at the fastest, s",
        (0.0, 1.0),
        read_only=True,
    ),
    Param(
        "sync_to_command",
        True,
        "with publish_clock: lock-step with cpg/command and cpg/trajectory (see command_delay_s)",
        read_only=True,
    ),
    Param(
        "sync_timeout_s",
        0.5,
        "with publish_clock: wall time to wait for a command before the clock runs free, s",
        (0.001, 60.0),
        read_only=True,
    ),
]


CALIBRATION_PARAMS = ("modules", *GEOMETRY_PARAMS, *sorted(LISTS))
