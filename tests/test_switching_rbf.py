"""Switching function (Definition 1, D3) and RBF network shapes."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rvd.control.rbfnn import RBFNetwork, median_nn_distance, rbf_phi, sphere_centres
from rvd.control.switching import h_region, h_tilde, wrap_angle
from rvd.params.scenario import NetworkConfig, ScenarioConfig

A, B, N = 5.0, 15.0, 2


@given(st.floats(0.0, 100.0))
def test_h_tilde_range_and_regions(x):
    h = h_tilde(x, A, B, N)
    assert 0.0 <= h <= 1.0
    if x <= A:
        assert h == 0.0
    if x >= B:
        assert h == 1.0


def test_h_tilde_is_monotone():
    x = np.linspace(0, 20, 2001)
    h = np.array([h_tilde(v, A, B, N) for v in x])
    assert np.all(np.diff(h) >= -1e-15)


@pytest.mark.parametrize("edge", [A, B])
def test_h_tilde_first_and_second_derivatives_are_continuous(edge):
    """Outside the band h is constant, so h' and h'' must tend to 0 at both edges (C^2)."""
    d = 1e-3
    f = lambda x: h_tilde(x, A, B, N)  # noqa: E731
    inside = edge + d if edge == A else edge - d
    h1 = (f(inside + 1e-5) - f(inside - 1e-5)) / 2e-5
    h2 = (f(inside + 1e-4) - 2 * f(inside) + f(inside - 1e-4)) / 1e-8
    assert abs(h1) < 1e-4 and abs(h2) < 1e-2
    # and they are not zero in the middle: the test can tell a jump
    mid = 0.5 * (A + B)
    assert (f(mid + 1e-5) - f(mid - 1e-5)) / 2e-5 > 0.05


def test_region_switching_is_zero_inside_and_one_outside():
    b = ScenarioConfig().switching.bounds()
    assert h_region(4.9, 0.4, 0.09, 0.09, 0.9, b, 2) == 0.0           # inside Omega_n2
    assert h_region(16.0, 0.0, 0.0, 0.0, 0.0, b, 2) == 1.0            # |r| outside Omega_n1
    assert h_region(0.0, 0.0, 0.0, 0.0, 0.9 * np.pi, b, 2) == 1.0     # |nu| outside
    h = h_region(10.0, 0.0, 0.0, 0.0, 0.0, b, 2)
    assert 0.0 < h < 1.0 and h == pytest.approx(h_tilde(10.0, 5.0, 15.0, 2))
    # two groups in their bands combine as 1 - (1-h1)(1-h2)
    h2 = h_region(10.0, 1.0, 0.0, 0.0, 0.0, b, 2)
    assert h2 == pytest.approx(1 - (1 - h) * (1 - h_tilde(1.0, 0.5, 1.5, 2)))


def test_literal_h_is_identically_one_for_the_paper_numbers():
    """D3: |y| = iota = 30 >= b = 28."""
    assert h_tilde(30.0, 5.0, 28.0, 2) == 1.0


def test_wrap_angle():
    assert wrap_angle(3 * np.pi) == pytest.approx(np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(0.5) == 0.5


def test_rbf_shapes():
    c = sphere_centres(200, 13, 30.0, seed=1)
    assert c.shape == (200, 13)
    assert np.allclose(np.linalg.norm(c, axis=1), 30.0)
    assert np.array_equal(c, sphere_centres(200, 13, 30.0, seed=1))     # seeded
    net = RBFNetwork(c, 10.0)
    phi = net.phi(c[7])
    assert phi[7] == 1.0 and np.all((phi > 0) & (phi <= 1))
    y = np.random.default_rng(0).standard_normal(13)
    ref = np.exp(-np.sum((y - c) ** 2, axis=1) / 100.0)
    assert np.allclose(rbf_phi(y, net.centres, net.inv_eta2), ref, rtol=1e-14)


def test_network_from_config_uses_the_spread_factor():
    nc = NetworkConfig(nodes=50, spread_factor=2.0)
    net = RBFNetwork.from_config(nc)
    assert net.nodes == 50
    assert np.allclose(net.spreads, 2.0 * median_nn_distance(net.centres))
