# A short run of the paper's scenario with gains (30), for rvd-sim, demo.sh and rvd-replay:
#   .venv/bin/rvd-sim --config examples/scenario_short.yaml
#   ./scripts/demo.sh --config examples/scenario_short.yaml
# Every key is optional; the defaults are the paper's section 5 (docs/interfaces.md, "The numbers").
/**:
  ros__parameters:
    scenario:
      controller: {variant: full, gains: "30"}
      timing: {control_period_s: 0.1, plant_step_s: 0.01, duration_s: 60.0}
      initial_state: {r_m: [15.0, -10.0, 8.0]}
