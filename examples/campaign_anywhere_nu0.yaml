# Where on the orbit the paper's controller docks: the paper's §5 scenario (gains (29), controller
# `full`, no other dispersion) started at an initial true anomaly uniform on the orbit.
#   rvd-mc run examples/campaign_anywhere_nu0.yaml --out runs/mc_nu0
#   rvd-mc report runs/mc_nu0
# The same draws with `controller: {variant: anywhere}` are the proof of that variant (D75-D79,
# docs/verification.md "Docking anywhere on the orbit"); docs/campaigns.md describes every key.
name: anywhere_nu0
runs: 400
seed: 20261224
base:
  /**:
    ros__parameters:
      scenario:
        controller: {variant: full, gains: "29"}
dispersions:
  scenario.orbit.true_anomaly0_rad: {dist: uniform, low: -3.141592653589793, high: 3.141592653589793}
criteria:                           # the defaults, written out (scripts/anywhere_study.py adds the hold)
  final_position_error_m: {lt: 0.01}
  final_attitude_error_mrp: {lt: 1.0e-3}
  settle_time_position_0p1m_s: {le: 120.0}
retain: {series: [r_norm, sigma_norm, f_norm, tau_norm, h], period_s: 1.0}
wall_limit_s: 60
