# cpg_node parameters (ros2 run softarm_cpg cpg_node --ros-args --params-file cpg.yaml)
# Set the action by hand: ros2 param set /softarm/cpg_node amplitude_1 0.01
/**:
  ros__parameters:
    modules: 1              # modules in series, 3 tendons each: 3N oscillators (amplitude_1..3N,
                            # phase_21_deg..phase_(3N)1_deg; unlisted ones start at 0 m / nominal phase)
    rate_hz: 100.0          # control rate, Hz (timer on the node clock: follows use_sim_time)
    frequency_hz: 1.0       # CPG frequency ν, Hz (the estimator's frequency_hz must match)
    alpha: 20.0             # amplitude gain α, 1/s (critically damped, time constant 0.1 s)
    coupling: 3.0           # phase coupling w, 1/s (phase error e-folds in 1/(3w) ≈ 0.11 s)
    max_amplitude: 0.03     # m: larger A1..A3 (parameters or cpg/params) are refused
    amplitude_1: 0.0        # m: tendon i oscillates in [0, 2 Ai]; 0 = the arm rests at start
    amplitude_2: 0.0
    amplitude_3: 0.0
    phase_21_deg: 120.0     # φ21, degrees (cpg/params carries radians)
    phase_31_deg: 240.0     # φ31, degrees
    max_catchup_s: 1.0      # s: a longer clock gap integrates only this much (sub-stepped)
    horizon_s: 0.1          # s: the command ahead on cpg/trajectory (0: cpg/command only)
