# learner_node defaults (softarm_learner/learner_params.py documents every parameter;
# `ros2 param describe /softarm/learner_node <name>` shows descriptions and ranges).
#   ros2 run softarm_learner learner_node --ros-args \
#     --params-file $(ros2 pkg prefix softarm_learner)/share/softarm_learner/config/learner.yaml \
#     -p policy_file:=runs/experiment/policy.npz
/**:
  ros__parameters:
    policy_dir: ""             # the only directory policy files are read from / written to ('' = the start-up policy_file's and save_file's); read-only
    policy_file: ""            # policy .npz written by softarm-experiment ('' = none: requests are refused)
    save_file: ""              # '' = overwrite policy_file (atomically)
    save_on_shutdown: true     # save on shutdown if a learn request changed the policy
    settle_time_s: 0.0         # fixed dead time after cpg_node confirms an action; 0 = the CPG's settling + arm_lag_s + one period
    arm_lag_s: 0.17            # CPG command to tracker stamp: command delay 0.1 + actuator lag 0.05 + latency 0.02 (realistic)
    settle_threshold: 0.8      # estimator settledness needed (1 = steady; 0.5 = features moved one tolerance)
    iteration_timeout_s: 30.0  # wall-clock safety net per iteration
    default_max_iterations: 50 # learn budget when a request says 0
    default_tolerance: 0.05    # learning stops below this error |R| when a request says 0
    learning_rate: 0.2         # CACLA critic and actor rate (normalised steps)
    known_tolerance: 0.1       # accept targets this far outside the workspace box (fraction of each range)
    explore_h: 0.1             # σ(R) = h / (1 + exp(c (R + b))), unit action box
    explore_b: 0.2
    explore_c: 22.0
    hindsight: true
    refine: broyden            # learn mode: broyden (Broyden/LM steps from the policy's Jacobian: fewest trials) | cacla (Gaussian exploration)
    seed: -1                   # -1: exploration seeded from the OS
    motion_check: true         # features count only if joint_states show every tendon moving 2A (± tolerance)
    motion_check_tolerance: 0.3
    cpg_node: cpg_node           # CPG node whose /parameter_events confirm each published action
