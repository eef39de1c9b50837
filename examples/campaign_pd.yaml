# A certificate for a third-party controller: rvd_example_pd's node over DDS on the paper campaign's
# dispersions (examples/campaign_paper.yaml), 100 runs, against the PD's own design envelope (its
# steady offsets, ~0.06 m and ~0.014, are the disturbance over its stiffness: it has no integral action).
#   rvd-mc run examples/campaign_pd.yaml --out runs/mc_pd --engine dds --controller pd --lanes 2
# docs/campaigns.md, "Through the flight code path".
name: pd
runs: 100
seed: 20261215
base:                               # the same shape as an rvd-sim --config file
  /**:
    ros__parameters:
      scenario:
        controller: {variant: full, gains: "29"}
  state_estimator:                  # a relative-navigation sensor (1 sigma per axis, white)
    ros__parameters:
      estimator:
        position_noise_m: 0.005
        attitude_noise_rad: 0.002
        velocity_noise_mps: 0.001
        rate_noise_radps: 1.0e-4
dispersions:
  scenario.initial_state.r_m: {dist: box, half_width: 5.0, mode: offset}          # +-5 m per axis
  scenario.initial_state.v_mps: {dist: box, half_width: 0.2, mode: offset}        # +-0.2 m/s per axis
  scenario.initial_state.sigma:                                                   # up to 30 deg, random axis
    dist: attitude
    mode: offset
    angle: {dist: uniform, low: 0.0, high: 0.5235987755982988}
  scenario.initial_state.omega_radps: {dist: box, half_width: 0.05, mode: offset} # +-0.05 rad/s per axis
  scenario.spacecraft.mass_kg: {dist: uniform, low: 0.9, high: 1.1, mode: scale}  # true mass +-10 %
  scenario.spacecraft.inertia_kgm2: {dist: uniform, low: 0.9, high: 1.1, mode: scale}  # per axis +-10 %
  scenario.disturbance.force_amplitude_N: {dist: loguniform, low: 0.5, high: 2.0, mode: scale, common: true}
  scenario.disturbance.torque_amplitude_Nm: {dist: loguniform, low: 0.5, high: 2.0, mode: scale, common: true}
criteria:                           # the PD's design envelope (rvd_example_pd/config/pd.yaml)
  final_position_error_m: {lt: 0.5}
  final_attitude_error_mrp: {lt: 0.05}
  settle_time_position_0p1m_s: {le: 120.0}
retain: {series: [r_norm, sigma_norm, f_norm, tau_norm, h], period_s: 1.0}
wall_limit_s: 300                   # the whole run over DDS, the nodes' start included
