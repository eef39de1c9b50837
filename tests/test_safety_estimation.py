"""Input guard, actuator saturation and the estimator error model (ROS-free parts of HIL readiness)."""
import numpy as np
import pytest

from rvd.dynamics.attitude import mrp_to_dcm, mrp_to_quat
from rvd.params.estimator import EstimatorConfig
from rvd.params.guard import GuardConfig
from rvd.sim.estimator import EstimatorModel
from rvd.sim.safety import StateGuard, saturate

Q = mrp_to_quat(np.array([0.1, -0.2, 0.05]))
GOOD = dict(position=[1.0, 2.0, 3.0], quaternion=Q, linear=[0.1, 0.0, 0.0], angular=[0.0, 0.01, 0.0],
            stamp_ns=10_000_000_000, now_ns=10_050_000_000, frame_id="target_lvlh", child_frame_id="pursuer_body")


@pytest.mark.parametrize("change,reason", [
    ({}, None),
    ({"position": [np.nan, 0.0, 0.0]}, "non_finite"),
    ({"angular": [np.inf, 0.0, 0.0]}, "non_finite"),
    ({"quaternion": [0.0, 0.0, 0.0, np.nan]}, "non_finite"),
    ({"frame_id": "map"}, "wrong_frame"),
    ({"child_frame_id": "base_link"}, "wrong_frame"),
    ({"now_ns": 11_000_000_000}, "stale"),
    ({"now_ns": 9_000_000_000}, "future"),
    ({"quaternion": [0.0, 0.0, 0.0, 2.0]}, "bad_quaternion"),
    ({"position": [1e5, 0.0, 0.0]}, "out_of_range"),
    ({"linear": [0.0, 1e3, 0.0]}, "out_of_range"),
    ({"angular": [0.0, 0.0, 50.0]}, "out_of_range"),
])
def test_state_guard(change, reason):
    g = StateGuard(GuardConfig())
    assert g.check(**{**GOOD, **change}) == reason
    if reason:
        assert g.counts[reason] == 1 and g.accepted == 0
    else:
        assert g.accepted == 1


def test_saturate_clips_per_axis_and_removes_non_finite():
    lim = np.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0])
    u, sat = saturate(np.array([20.0, -3.0, np.nan, 0.5, -2.0, np.inf]), lim)
    assert u.tolist() == [10.0, -3.0, 0.0, 0.5, -1.0, 0.0]
    assert sat.tolist() == [True, False, True, False, True, True]
    assert np.all(np.isfinite(u))


def test_estimator_off_by_default_is_a_passthrough():
    m = EstimatorModel()
    x = np.arange(12.0) / 10
    m.push(5, x, 5)
    (stamp, y), = m.pop_ready(5)
    assert stamp == 5 and np.array_equal(y, x)
    assert not EstimatorConfig().active()


def test_estimator_noise_statistics_bias_and_seed():
    cfg = EstimatorConfig(position_noise_m=0.1, attitude_noise_rad=0.01, velocity_noise_mps=0.02,
                          rate_noise_radps=0.001, position_bias_m=[1.0, 0.0, 0.0], seed=4)
    x = np.zeros(12)
    a = np.array([EstimatorModel(cfg).corrupt(x) for _ in range(1)])
    m = EstimatorModel(cfg)
    ys = np.array([m.corrupt(x) for _ in range(4000)])
    assert np.allclose(ys[:, 0].mean(), 1.0, atol=0.01) and np.allclose(ys[:, 1:3].std(axis=0), 0.1, rtol=0.05)
    assert np.allclose(ys[:, 6:9].std(axis=0), 0.02, rtol=0.05)
    assert np.allclose(ys[:, 9:12].std(axis=0), 0.001, rtol=0.05)
    # small-angle attitude noise: sigma ~ phi / 4
    assert np.allclose(ys[:, 3:6].std(axis=0), 0.01 / 4, rtol=0.05)
    assert np.array_equal(EstimatorModel(cfg).corrupt(x), a[0])          # seeded


def test_estimator_attitude_bias_is_a_rotation():
    m = EstimatorModel(EstimatorConfig(attitude_bias_rad=[0.0, 0.0, 0.1]))
    sigma = np.array([0.2, 0.1, -0.3])
    y = m.corrupt(np.concatenate([np.zeros(3), sigma, np.zeros(6)]))
    E = mrp_to_dcm(y[3:6]) @ mrp_to_dcm(sigma).T
    assert np.isclose(np.arccos((np.trace(E) - 1) / 2), 0.1, atol=1e-12)


def test_estimator_delay_and_dropout():
    m = EstimatorModel(EstimatorConfig(delay_s=0.3))
    T = 100_000_000
    out = []
    for k in range(10):
        m.push(k * T, np.full(12, k), k * T)
        out += m.pop_ready(k * T)
    assert [s for s, _ in out] == [k * T for k in range(7)]                # three steps behind, stamps kept
    d = EstimatorModel(EstimatorConfig(dropout_probability=0.2, seed=9))
    for k in range(5000):
        d.push(k, np.zeros(12), k)
    assert d.dropped / 5000 == pytest.approx(0.2, abs=0.02)
    assert len(d.pop_ready(10 ** 9)) == 5000 - d.dropped
