"""The backstepping controller against its own derivation, eq. (10)-(23)."""
import numpy as np
import pytest

from rvd.control.backstepping import alpha_dot, backstepping_terms, make_controller
from rvd.dynamics.plant import Plant
from rvd.dynamics.relative import model_terms, relative_derivative
from rvd.params.scenario import GAIN_PRESETS, VARIANTS, ScenarioConfig


def state_samples(n=5, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.concatenate([rng.normal(0, 10, 3), rng.uniform(-0.5, 0.5, 3), rng.normal(0, 0.5, 3),
                            rng.normal(0, 0.1, 3)])
        yield x


@pytest.fixture(scope="module")
def setup():
    cfg = ScenarioConfig()
    plant = Plant(cfg)
    return cfg, plant


def target_at(plant, t):
    plant.t = t
    return plant.target_state()


@pytest.mark.parametrize("gains", sorted(GAIN_PRESETS))
def test_alpha_dot_matches_finite_difference_along_the_plant_flow(setup, gains):
    cfg, plant = setup
    K1 = np.array(GAIN_PRESETS[gains][0])
    u = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.2])
    for x in state_samples():
        t, h = 300.0, 1e-4
        tg = target_at(plant, t)

        def flow(dt):
            plant.x, plant.k, plant.t = x.copy(), 0, t
            return x if dt == 0 else _rk4(plant, x, t, u, dt)
        xp, xm = flow(h), flow(-h)
        fd = (-K1 * (_CT(xp, plant, t + h, K1) @ xp[0:6]) + K1 * (_CT(xm, plant, t - h, K1) @ xm[0:6])) / (2 * h)
        an = alpha_dot(x, tg.as_array(), K1)
        assert np.allclose(an, fd, rtol=1e-6, atol=1e-9), (an, fd)


def _CT(x, plant, t, K1):
    return backstepping_terms(x, target_at(plant, t).as_array(), 1.0, np.eye(3), K1)[2]


def _rk4(plant, x, t, u, dt):
    """One fine RK4 step of the true plant of size dt (may be negative)."""
    from rvd.dynamics.plant import rk4_propagate
    return rk4_propagate(x, t, u, dt, 1, plant._m, plant._J, plant._J_inv, plant._orb, plant._dist_n,
                         plant._dist_amp)


def test_matrix_form_equals_block_form_of_the_dynamics(setup):
    """(8)-(9) as matrices (used by the controller) equal the plant's block form (1), (4), (6), (7)."""
    cfg, plant = setup
    m, J = plant._m, plant._J
    tg = target_at(plant, 100.0)
    u, d = np.arange(6.0), np.linspace(-1, 1, 6)
    for x in state_samples():
        A, C, M, D, N, _ = model_terms(x, m, J, tg.r_t, tg.nu_dot, tg.nu_ddot, tg.mu)
        xdot = relative_derivative(x, u, d, m, J, plant._J_inv, tg.r_t, tg.nu_dot, tg.nu_ddot, tg.mu)
        assert np.allclose(xdot[0:6], A @ x[0:6] + C @ x[6:12], rtol=1e-13, atol=1e-15)
        assert np.allclose(M @ xdot[6:12], D @ x[6:12] + N + u + d, rtol=1e-12, atol=1e-12)


def test_eq15_holds_to_round_off_with_exact_model(setup):
    """M z2_dot = D x2 + N1 + u + d (15) when m_hat = m and J_hat = J."""
    cfg, plant = setup
    m, J = plant._m, plant._J
    K1 = np.array(GAIN_PRESETS["29"][0])
    tg = target_at(plant, 50.0)
    u, d = np.array([3.0, 1.0, -2.0, 0.3, -0.1, 0.2]), np.array([0.1, 0.2, 0.15, 0.1, 0.2, 0.15])
    for x in state_samples():
        A, C, M, D, N, _ = model_terms(x, m, J, tg.r_t, tg.nu_dot, tg.nu_ddot, tg.mu)
        xdot = relative_derivative(x, u, d, m, J, plant._J_inv, tg.r_t, tg.nu_dot, tg.nu_ddot, tg.mu)
        z2dot = xdot[6:12] - alpha_dot(x, tg.as_array(), K1)
        _, _, _, D1, N1 = backstepping_terms(x, tg.as_array(), m, J, K1)
        lhs, rhs = M @ z2dot, D1 @ x[6:12] + N1 + u + d
        scale = m * tg.mu / tg.r_t ** 2          # the gravity terms (~480 N) cancel inside N
        assert np.abs(lhs - rhs).max() < 1e-14 * scale * 10, (lhs - rhs)


def test_u0_is_the_same_for_every_variant(setup):
    """With W_hat(0) = 0 and Theta_hat(0) = 0 the adaptive terms vanish at t = 0 (D6)."""
    cfg, plant = setup
    plant.reset()
    tg = plant.target_state()
    us = [make_controller(cfg, v).compute(0.0, plant.x, tg) for v in VARIANTS]
    for u in us[1:]:
        assert np.array_equal(u, us[0])


def test_adaptation_moves_the_estimates_and_reset_restores_them(setup):
    cfg, plant = setup
    plant.reset()
    c = make_controller(cfg, "nn")
    tg = plant.target_state()
    u0 = c.compute(0.0, plant.x, tg)
    u1 = c.compute(0.1, plant.x, tg)
    assert np.linalg.norm(c.W_hat) > 0 and np.linalg.norm(c.Theta_hat[0:6]) > 0
    assert not np.allclose(u0, u1)
    c.reset()
    assert np.array_equal(c.compute(0.0, plant.x, tg), u0)


def test_exact_zoh_adaptation_matches_fine_euler(setup):
    """The closed-form ZOH update of (23) equals many small Euler steps with the same held inputs."""
    cfg, plant = setup
    plant.reset()
    tg = plant.target_state()
    a, b = make_controller(cfg, "nn"), make_controller(cfg, "nn")
    a.compute(0.0, plant.x, tg)
    b.compute(0.0, plant.x, tg)
    held = a._held.copy()
    a.compute(0.1, plant.x, tg)
    # manual Euler integration of (23) with h = 0 held inputs
    W, Th = np.zeros_like(b.W_hat), np.zeros(12)
    z2, phi, g1, g2, th = held[2:8], held[8:], b._g1, b._g2, cfg.network.vartheta
    psi = np.concatenate([np.tanh(z2 / cfg.network.varpi) * z2, np.zeros(6)])
    n = 10000
    for _ in range(n):
        W = W + 0.1 / n * g1[:, None] * (np.outer(phi, z2) - th * W)
        Th = Th + 0.1 / n * g2 * (psi - th * Th)
    assert np.allclose(a.W_hat, W, rtol=1e-6, atol=1e-12)
    assert np.allclose(a.Theta_hat, Th, rtol=1e-6, atol=1e-12)
