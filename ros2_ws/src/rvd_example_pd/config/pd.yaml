# Parameters of rvd_example_pd's pd_controller (the PD law of rvd_example_pd/pd_law.py).
# Tuned offline against the scenario plant (tests/test_example_pd.py): from the paper's initial
# state |r| < 0.5 m after ~15 s and |sigma| < 0.05 after ~2 s; steady offsets ~0.06 m and
# ~0.014 are the disturbance divided by the stiffness (a PD has no integral action).
# Write every number as a float: the parameters are declared as doubles.
pd_controller:
  ros__parameters:
    use_sim_time: true
    kp_r: 10.0            # [N/m]    position stiffness (scalar: frame independent)
    kd_r: 45.0            # [N s/m]  damping of the rate seen from target_lvlh (zeta ~0.92 at 60 kg)
    kp_sigma: 40.0        # [N m]    attitude stiffness on the MRP
    kd_omega: 12.0        # [N m s]  attitude damping (zeta ~0.9 at 4.35 kg m^2)
    mass_hat_kg: 60.0     # [kg]     mass used by the orbital feedforward
    inertia_hat_kgm2: [4.35, 4.337, 3.664]   # [kg m^2] diagonal (3) or row-major (9)
    mu_m3ps2: 3.986e+14   # [m^3/s^2]
    max_force_N: 40.0     # [N]      norm limit of the force (<= 0: none)
    max_torque_Nm: 10.0   # [N m]    norm limit of the torque (<= 0: none)
    orbital_feedforward: true
    gyroscopic_feedforward: true
