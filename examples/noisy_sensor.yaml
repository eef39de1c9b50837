# The paper's scenario seen through a relative-navigation sensor (1 sigma per axis) with 0.2 s of
# transport delay: the plant, the estimator and the controller over DDS (the node sections reach the nodes).
#   ./scripts/demo.sh --config examples/noisy_sensor.yaml
#   .venv/bin/rvd-sim --config examples/noisy_sensor.yaml      # the same loop in process
/**:
  ros__parameters:
    scenario:
      timing: {duration_s: 100.0}
state_estimator:
  ros__parameters:
    estimator:
      position_noise_m: 0.01
      attitude_noise_rad: 0.002
      velocity_noise_mps: 0.001
      rate_noise_radps: 1.0e-4
      delay_s: 0.2
      seed: 7
