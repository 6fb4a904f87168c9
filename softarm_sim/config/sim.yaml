# sim_node parameters (ros2 run softarm_sim sim_node --ros-args --params-file sim.yaml)
# Faster than real time: publish_clock: true, time_scale: 10, and use_sim_time:=true elsewhere.
/**:
  ros__parameters:
    modules: 1              # modules in series, 3 tendons each (joint names tendon_1..tendon_3N)
    rest_length: 0.25       # module rest length L0, m
    actuator_radius: 0.05   # actuator distance d from the backbone, m
    bias: 0.01              # fixed bias shortening b, m
    # A mismatched arm (softarm-identify writes these as an overlay; unset = the nominal arm):
    # module_rest_length: [0.25]      # L0 per module (N values), overrides rest_length
    # module_actuator_radius: [0.05]  # d per module
    # module_bias: [0.01]             # b per module
    # tendon_gains: [1.0, 1.0, 1.0]   # per tendon (3N): the arm bends under gain*x + offset
    # tendon_offsets: [0.0, 0.0, 0.0] # per tendon, m (joint_states reports x, the motor position)
    # tracker_translation: [0.0, 0.0, 0.0]  # softarm_base in the tracker frame, m
    # tracker_rpy_deg: [0.0, 0.0, 0.0]      # roll, pitch, yaw of it, deg (poses as the tracker sees them)
    fidelity: kinematic     # kinematic (the paper's simulator) | realistic (lag, latency, noise)
                            # | twin (MuJoCo physics twin instead of PCC; 80 Hz tracker, 20 ms latency)
    twin_params: ""         # with twin: its physics, a YAML file ("" = installed config/twin.yaml)
    # Single effects over the preset (leave out to keep the preset's value):
    # actuator_lag_s: 0.05    # first-order actuator lag, s
    # latency_s: 0.02         # tracker latency, s
    # tracker_rate_hz: 80.0   # 0 = one sample per step
    # noise_std_m: 0.0003     # white noise per axis, m
    # bias_std_m: 0.0005      # slowly drifting bias per axis, m
    # bias_tau_s: 30.0        # drift time constant, s
    # quantization_m: 0.0     # position quantisation, m
    seed: -1                # tracker noise seed (< 0: fresh entropy)
    frame_id: softarm_base
    min_tendon: 0.0         # commands clamped to [min_tendon, max_tendon], m
    max_tendon: 0.06
    command_delay_s: 0.1    # s: the arm follows each command this long after its stamp; with
                            # sync_to_command, also how far the CPG may lag the clock
    step_s: 0.01            # simulation step (joint_states period, sim clock increment), s
    publish_clock: false    # true: own sim time and publish /clock
    time_scale: 1.0         # with publish_clock: sim s per wall s (upper bound)
    clock_period_s: 0.0     # with publish_clock: /clock at most this often in sim time (0: every step)
    sync_to_command: true   # with publish_clock: lock-step with cpg/command and cpg/trajectory
    sync_timeout_s: 0.5     # wall s without the awaited command before the clock runs free
