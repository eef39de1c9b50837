"""The plant against an independent inertial truth.

Both spacecraft are propagated in ``eci`` with two-body gravity (the pursuer
as a deviation from the target, Encke style, to keep round-off far below the
tolerance), the pursuer's attitude as a DCM with Euler's rigid-body equation,
all with scipy's DOP853 at rtol 1e-13. The same open-loop body-frame wrench,
piecewise constant over each 0.1 s period, plus the §5 disturbances, drive
both. The relative state is then formed from the inertial states and compared
with the plant's own (8)-(9) RK4 propagation. The motion is large (about
0.3 rad/s, many turns) so the plant's MRP shadow switch is exercised many
times. (The paper's dynamics agree with truth to ~5e-8 m over 200 s with D11 and D12.)
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rvd.dynamics.attitude import mrp_to_dcm, skew
from rvd.dynamics.orbit import KeplerOrbit, lvlh_dcm
from rvd.dynamics.plant import Plant
from rvd.params.scenario import ScenarioConfig

T = 0.1


def open_loop_wrench(t, plant):
    """A body-frame wrench [N, N m] that translates the pursuer and keeps it tumbling.

    The torque cancels the disturbance torque sampled at t (which alone would
    spin the pursuer up to over 2 rad/s) and adds a small oscillation, so the
    rate stays near its initial 0.3 rad/s: many turns, many shadow switches.
    """
    tau = -plant.disturbance(t)[3:6] + 0.01 * np.array([np.sin(0.1 * t), 0.5, -np.cos(0.07 * t)])
    return np.concatenate([[2.0 * np.sin(0.05 * t), -1.5 * np.cos(0.03 * t), 1.0], tau])


def truth_rhs(t, s, mu, m, J, J_inv, u, dist):
    rT, VT, dr, dV = s[0:3], s[3:6], s[6:9], s[9:12]
    C = s[12:21].reshape(3, 3)            # C_pb<-eci
    wp = s[21:24]                          # pursuer inertial rate, pb components
    d = dist(t)
    aT = -mu * rT / np.linalg.norm(rT) ** 3
    rP = rT + dr
    a_grav_diff = -mu * rP / np.linalg.norm(rP) ** 3 - aT
    a_ctrl = C.T @ (u[0:3] + d[0:3]) / m
    Cdot = -skew(wp) @ C
    wdot = J_inv @ (u[3:6] + d[3:6] - np.cross(wp, J @ wp))
    return np.concatenate([VT, aT, dV, a_grav_diff + a_ctrl, Cdot.ravel(), wdot])


def relative_from_truth(s, mu):
    rT, VT, dr, dV = s[0:3], s[3:6], s[6:9], s[9:12]
    C = s[12:21].reshape(3, 3)
    C_tb = lvlh_dcm(rT, VT)
    R = C @ C_tb.T                          # target_lvlh -> pursuer_body
    h = np.linalg.norm(np.cross(rT, VT))
    w_t = np.array([0.0, 0.0, h / (rT @ rT)])
    return C @ dr, R, C @ dV, s[21:24] - R @ w_t


@pytest.mark.slow
def test_plant_matches_inertial_two_body_truth():
    cfg = ScenarioConfig().with_overrides(initial_state={"omega_radps": [0.2, -0.1, 0.25]})
    plant = Plant(cfg)
    orbit = KeplerOrbit.from_config(cfg.orbit)
    m, J = cfg.spacecraft.mass_kg, cfg.spacecraft.inertia_matrix()
    x0 = plant.x.copy()
    rT, VT = orbit.eci_state(0.0)
    R0 = mrp_to_dcm(x0[3:6])
    C0 = R0 @ lvlh_dcm(rT, VT)
    nu_dot0 = orbit.kinematics(0.0)[1]
    wp0 = x0[9:12] + R0 @ np.array([0.0, 0.0, nu_dot0])
    s = np.concatenate([rT, VT, C0.T @ x0[0:3], C0.T @ x0[6:9], C0.ravel(), wp0])

    worst_r = worst_att = worst_v = worst_w = 0.0
    switches = 0
    for k in range(int(round(200.0 / T))):
        u = open_loop_wrench(k * T, plant)
        sol = solve_ivp(truth_rhs, (k * T, (k + 1) * T), s, method="DOP853", rtol=1e-13, atol=1e-13,
                        args=(orbit.mu, m, J, np.linalg.inv(J), u, plant.disturbance))
        s = sol.y[:, -1]
        sigma_before = plant.x[3:6].copy()
        plant.step(u, T)
        switches += int(np.linalg.norm(plant.x[3:6] - sigma_before) > 0.5)
        r, R, v, w = relative_from_truth(s, orbit.mu)
        E = R @ mrp_to_dcm(plant.x[3:6]).T                      # attitude error rotation
        worst_r = max(worst_r, np.linalg.norm(plant.x[0:3] - r))
        worst_v = max(worst_v, np.linalg.norm(plant.x[6:9] - v))
        worst_att = max(worst_att, 0.5 * np.linalg.norm([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]]))
        worst_w = max(worst_w, np.linalg.norm(plant.x[9:12] - w))
    print(f"worst |dr| {worst_r:.3e} m, |dv| {worst_v:.3e} m/s, attitude {worst_att:.3e} rad, "
          f"|dw| {worst_w:.3e} rad/s, shadow switches {switches}")
    assert switches >= 5, "the motion must exercise the MRP shadow switch"
    assert np.linalg.norm(plant.x[0:3]) > 50.0, "the motion must be large"
    # The issue asks 1e-6 m and 1e-9 rad; RK4 at 0.01 s gives about 1e-8 m and 1e-12 rad here.
    assert worst_r < 1e-7
    assert worst_v < 1e-9
    assert worst_att < 1e-10
    assert worst_w < 1e-12
