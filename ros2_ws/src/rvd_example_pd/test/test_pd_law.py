"""Unit tests of the PD law alone (no ROS, no rvd): run by ``colcon test`` and by pytest.

They check the conventions of the wire interface (quaternion -> MRP -> DCM), the limits, the
error paths, and the equilibrium: at zero error the wrench is the feedforward only.
"""

import math

import numpy as np
import pytest
from rvd_example_pd.pd_law import (
    PDParams,
    TargetRates,
    mrp_to_dcm,
    pd_wrench,
    quat_to_mrp,
    saturate,
)

TARGET = TargetRates(
    r_t=6778137.0, r_dot=0.0, nu_dot=math.sqrt(3.986e14 * 6778137.0 * 1.3) / 6778137.0**2
)


def _axis_angle_quat(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([a * math.sin(angle / 2), [math.cos(angle / 2)]])


def test_dcm_is_the_passive_rotation_of_the_quaternion():
    """A rotation of +30 deg about z of pb relative to tb: tb's x axis has pb components
    (cos, -sin, 0)."""
    q = _axis_angle_quat([0, 0, 1], math.radians(30))
    R = mrp_to_dcm(quat_to_mrp(q))
    assert np.allclose(
        R @ [1.0, 0.0, 0.0], [math.cos(math.radians(30)), -math.sin(math.radians(30)), 0.0]
    )
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)


def test_quaternion_sign_and_norm_do_not_matter():
    q = _axis_angle_quat([1, -2, 0.5], 2.9)
    s = quat_to_mrp(q)
    assert np.allclose(quat_to_mrp(-3.0 * q), s)
    assert np.linalg.norm(s) <= 1.0
    assert np.allclose(s, q[:3] / (1 + q[3]))


def test_zero_error_gives_only_feedforward_and_rest_gives_zero_force_without_target():
    p = PDParams()
    u = pd_wrench([0, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0], None, p)
    assert np.array_equal(u, np.zeros(6))
    u = pd_wrench([0, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0], TARGET, p)
    # at the target's CoM the differential gravity vanishes; the pursuer must still turn with LVLH
    assert np.linalg.norm(u[:3]) < 1e-9
    assert np.allclose(
        u[3:], np.cross([0, 0, TARGET.nu_dot], p.inertia_matrix() @ [0, 0, TARGET.nu_dot])
    )


def test_pd_signs_oppose_the_error():
    p = PDParams(
        orbital_feedforward=False, gyroscopic_feedforward=False, max_force_N=0, max_torque_Nm=0
    )
    u = pd_wrench([1.0, 0, 0], [0, 0, 0, 1], [0, 0.1, 0], [0, 0, 0.2], None, p)
    assert np.allclose(u[:3], [-p.kp_r, -0.1 * p.kd_r, 0.0])
    q = _axis_angle_quat([0, 1, 0], 0.4)
    u = pd_wrench([0, 0, 0], q, [0, 0, 0], [0, 0, 0.2], None, p)
    assert u[4] < 0 and np.isclose(u[5], -0.2 * p.kd_omega)


def test_saturation_keeps_direction():
    f = saturate(np.array([30.0, 40.0, 0.0]), 10.0)
    assert np.allclose(f, [6.0, 8.0, 0.0])
    assert np.array_equal(saturate(np.array([30.0, 40.0, 0.0]), 0.0), [30.0, 40.0, 0.0])
    u = pd_wrench([100.0, -50, 20], [0.3, 0.1, 0.9, 0.2], [1, 2, 3], [1, 1, 1], TARGET, PDParams())
    assert np.linalg.norm(u[:3]) <= 40.0 + 1e-9 and np.linalg.norm(u[3:]) <= 10.0 + 1e-9


@pytest.mark.parametrize(
    'bad',
    [
        dict(position_tb=[math.nan, 0, 0]),
        dict(quat_xyzw=[0, 0, 0, 0]),
        dict(quat_xyzw=[0, 0, 0, math.inf]),
        dict(v_pb=[0, math.inf, 0]),
        dict(omega_pb=[0, 0, math.nan]),
        dict(target=TargetRates(math.nan, 0, 0)),
        dict(target=TargetRates(0.0, 0, 0)),
    ],
)
def test_non_finite_inputs_raise(bad):
    args = dict(
        position_tb=[1, 2, 3],
        quat_xyzw=[0, 0, 0, 1],
        v_pb=[0, 0, 0],
        omega_pb=[0, 0, 0],
        target=TARGET,
    )
    args.update(bad)
    with pytest.raises(ValueError):
        pd_wrench(p=PDParams(), **args)


@pytest.mark.parametrize(
    'field,value',
    [
        ('kp_r', 0.0),
        ('kd_omega', -1.0),
        ('mass_hat_kg', math.nan),
        ('inertia_hat_kgm2', [1.0, -1.0, 1.0]),
        ('inertia_hat_kgm2', [1.0, 2.0]),
    ],
)
def test_bad_parameters_are_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        PDParams(**{field: value})


def test_nu_ddot_from_constant_angular_momentum():
    t = TargetRates(7.0e6, 1500.0, 1.1e-3)
    # h = r^2 nu_dot constant: d/dt (r^2 nu_dot) = 2 r r_dot nu_dot + r^2 nu_ddot = 0
    assert math.isclose(2 * t.r_t * t.r_dot * t.nu_dot + t.r_t**2 * t.nu_ddot, 0.0, abs_tol=1e-9)
