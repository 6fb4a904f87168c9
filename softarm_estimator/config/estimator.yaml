# estimator_node parameters (ros2 run softarm_estimator estimator_node --ros-args --params-file estimator.yaml)
/**:
  ros__parameters:
    method: lockin          # lockin (sliding least squares) | adaptive (the paper's Fourier series)
    frequency_hz: 1.0       # must equal cpg_node's frequency_hz, Hz
    lockin_periods: 1.0     # lockin window, periods: one is exact on a steady motion and is what learner_node's
                            # settle_time_s waits for; longer windows smooth tracker noise but slow every trial
    settle_history_periods: 0.25  # settledness history: short, so it checks the window without adding a period
    publish_rate_hz: 0.0    # most features/s of stamp time; 0 = one message per pose
    expected_frame_id: softarm_base
