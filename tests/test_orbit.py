"""The target orbit against an independent two-body propagation and Kepler's laws."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rvd.dynamics.orbit import KeplerOrbit, TargetState, lvlh_dcm
from rvd.params.scenario import ScenarioConfig


@pytest.fixture(scope="module")
def orbit():
    return KeplerOrbit.from_config(ScenarioConfig().orbit)


def test_paper_orbit_numbers(orbit):
    """D1: perigee radius R_E + 400 km, e = 0.3."""
    assert orbit.a == pytest.approx((6378137.0 + 400e3) / 0.7)
    assert orbit.mean_motion == pytest.approx(6.63e-4, rel=2e-3)
    assert orbit.period == pytest.approx(9483.0, rel=1e-3)


@pytest.mark.parametrize("elements", [dict(), dict(nu0=2.0, raan=0.4, inclination=0.9, arg_perigee=1.3)])
def test_kepler_solution_matches_numerical_two_body(orbit, elements):
    """Propagate r, v from t = 0 with DOP853 and compare at several times over 1.5 orbits."""
    orb = KeplerOrbit(mu=orbit.mu, a=orbit.a, e=orbit.e, **elements)
    r0, v0 = orb.eci_state(0.0)
    times = np.array([1.0, 100.0, 1000.0, 4000.0, 9000.0, 14000.0])
    sol = solve_ivp(lambda t, s: np.concatenate([s[3:], -orb.mu * s[:3] / np.linalg.norm(s[:3]) ** 3]),
                    (0.0, times[-1]), np.concatenate([r0, v0]), method="DOP853", rtol=1e-13, atol=1e-9,
                    t_eval=times)
    for k, t in enumerate(times):
        r, v = orb.eci_state(t)
        assert np.linalg.norm(r - sol.y[:3, k]) < 1e-3          # 1 mm on 7,000-12,000 km
        assert np.linalg.norm(v - sol.y[3:, k]) < 1e-6


def test_nu_rates_are_the_derivatives_of_nu(orbit):
    h = 1e-2
    for t in (0.0, 500.0, 3000.0, 7000.0):
        nu_m, nud_m, _, _ = orbit.kinematics(t - h)
        nu, nu_dot, nu_ddot, r_t = orbit.kinematics(t)
        nu_p, nud_p, _, _ = orbit.kinematics(t + h)
        assert nu_dot == pytest.approx((nu_p - nu_m) / (2 * h), rel=1e-8)
        assert nu_ddot == pytest.approx((nud_p - nud_m) / (2 * h), rel=1e-5, abs=1e-14)
        r, v = orbit.eci_state(t)
        assert r_t == pytest.approx(np.linalg.norm(r), rel=1e-14)


def test_target_state_from_eci_recovers_the_orbit(orbit):
    for t in (0.0, 1234.0, 5000.0, 9000.0):
        nu, nu_dot, nu_ddot, r_t = orbit.kinematics(t)
        ts = TargetState.from_eci(*orbit.eci_state(t), orbit.mu)
        assert ts.r_t == pytest.approx(r_t, rel=1e-13)
        assert ts.nu_dot == pytest.approx(nu_dot, rel=1e-12)
        assert ts.nu_ddot == pytest.approx(nu_ddot, rel=1e-9, abs=1e-15)
        assert np.angle(np.exp(1j * (ts.nu - nu))) == pytest.approx(0.0, abs=1e-9)


def test_lvlh_frame(orbit):
    r, v = orbit.eci_state(1000.0)
    C = lvlh_dcm(r, v)
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-14)
    assert np.allclose(C @ r, [np.linalg.norm(r), 0, 0])
    assert (C @ v)[1] > 0 and abs((C @ v)[2]) < 1e-9


def test_cross3_is_np_cross_bit_for_bit():
    """The plant's per-step cross products (rvd.dynamics.orbit.cross3) are np.cross's, to the bit."""
    from rvd.dynamics.orbit import cross3
    rng = np.random.default_rng(7)
    for _ in range(2000):
        a = rng.normal(size=3) * 10 ** rng.uniform(-6, 8)
        b = rng.normal(size=3) * 10 ** rng.uniform(-6, 8)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
    assert np.array_equal(cross3([1, 0, 0], [0, 1, 0]), [0.0, 0.0, 1.0])
