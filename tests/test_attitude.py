"""MRP identities (Schaub & Junkins), checked property-based."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rvd.dynamics.attitude import (
    dcm_to_mrp,
    mrp_G,
    mrp_G_dot,
    mrp_shadow,
    mrp_to_dcm,
    mrp_to_quat,
    mrp_to_short,
    quat_to_dcm,
    quat_to_mrp,
    skew,
)

vec = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3).map(np.array)
small = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


def nonzero(v):
    return np.linalg.norm(v) > 1e-3


@given(vec)
def test_dcm_is_a_rotation(sigma):
    R = mrp_to_dcm(sigma)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0, atol=1e-12)


@given(vec.filter(nonzero))
def test_shadow_set_is_the_same_attitude(sigma):
    assert np.allclose(mrp_to_dcm(sigma), mrp_to_dcm(mrp_shadow(sigma)), atol=1e-11)
    assert np.linalg.norm(mrp_to_short(sigma)) <= 1.0 + 1e-12


@given(vec)
def test_quaternion_and_dcm_round_trips(sigma):
    s = mrp_to_short(sigma)
    q = mrp_to_quat(sigma)
    assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0.0
    assert np.allclose(quat_to_mrp(q), s, atol=1e-12)
    # q and -q: the same attitude (at |sigma| = 1, w = 0, the two MRPs are each other's shadow)
    assert np.allclose(mrp_to_dcm(quat_to_mrp(-q)), mrp_to_dcm(sigma), atol=1e-11)
    assert np.allclose(quat_to_dcm(q), mrp_to_dcm(sigma), atol=1e-12)
    assert np.allclose(mrp_to_dcm(dcm_to_mrp(mrp_to_dcm(sigma))), mrp_to_dcm(sigma), atol=1e-11)


def test_quaternion_convention_matches_a_known_rotation():
    """90 deg about z: sigma = tan(pi/8) z; q = [0, 0, sin 45, cos 45]; x_pb = R x_tb."""
    sigma = np.array([0.0, 0.0, np.tan(np.pi / 8)])
    assert np.allclose(mrp_to_quat(sigma), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    # pb is tb turned +90 deg about z, so the tb x axis has pb components [0, -1, 0]
    assert np.allclose(mrp_to_dcm(sigma) @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0])


@settings(max_examples=50)
@given(small, small)
def test_G_is_the_kinematics_of_the_dcm(sigma, omega):
    """R_dot = -S(omega) R when sigma_dot = G(sigma) omega (eq. 1-3)."""
    h = 1e-6
    sd = mrp_G(sigma) @ omega
    Rdot = (mrp_to_dcm(sigma + h * sd) - mrp_to_dcm(sigma - h * sd)) / (2 * h)
    assert np.allclose(Rdot, -skew(omega) @ mrp_to_dcm(sigma), atol=1e-7)


@settings(max_examples=50)
@given(small, small)
def test_G_dot_is_the_derivative_of_G(sigma, sd):
    h = 1e-6
    fd = (mrp_G(sigma + h * sd) - mrp_G(sigma - h * sd)) / (2 * h)
    assert np.allclose(mrp_G_dot(sigma, sd), fd, atol=1e-8)
