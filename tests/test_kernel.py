"""The allocation-free kernels and the compiled whole-run loop against the frozen reference.

``tests/reference_loop.py`` is a verbatim copy of the kernels and loops before they were rewritten
(commit e91db4a). What is validated and why:

* every variant of the paper (full, robust, nn, nominal) with both gain presets, the paper's 200 s scenario:
  the compiled loop's final state equals the reference's to 1e-12 relative (the rewrite reorders
  floating-point operations; its differences stay at round-off, about 1e-16 m absolute);
* with estimator errors (noise, biases, delay, dropout) and both timeout policies, a command lag
  shorter than the delay (every answer stale: timeouts, then the watchdog) and a short watchdog:
  the compiled loop equals the reference and ``run_closed_loop_estimated`` (the loop through
  ``CommandArbiter``) step for step: the same command states, wrenches to round-off;
* the objects the ROS nodes use (``Plant.step``, ``BacksteppingController.compute``) stepped from
  Python give the compiled loop's states bit for bit: they call the same njit functions;
* the controller kernel alone (both switching forms) equals the reference on the same inputs;
* a diverging run ends at the same step with the same reason.
"""
import numpy as np
import pytest
import reference_loop as ref

from rvd.control.backstepping import VARIANT_CODE, Variant, make_controller
from rvd.dynamics.plant import Plant
from rvd.params.estimator import EstimatorConfig
from rvd.params.loop import LoopConfig
from rvd.params.scenario import GAIN_PRESETS, PAPER_VARIANTS, ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.compiled import run_compiled
from rvd.sim.closed_loop import run_closed_loop_estimated
from rvd.sim.safety import saturate

TOL = 1e-12
ERRORS = EstimatorConfig(
    position_noise_m=0.01,
    attitude_noise_rad=0.002,
    velocity_noise_mps=0.002,
    rate_noise_radps=2e-4,
    position_bias_m=[0.02, -0.01, 0.0],
    attitude_bias_rad=[0.0, 0.003, 0.0],
    velocity_bias_mps=[0.0, 0.0, 1e-3],
    rate_bias_radps=[1e-4, 0.0, 0.0],
    delay_s=0.2,
    dropout_probability=0.15,
    seed=11,
)


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def scenario(variant="full", gains="29", duration=200.0, **over):
    return ScenarioConfig().with_overrides(
        controller={"variant": variant, "gains": gains}, timing={"duration_s": duration}, **over
    )


@pytest.mark.parametrize("gains", sorted(GAIN_PRESETS))
@pytest.mark.parametrize("variant", PAPER_VARIANTS)
def test_compiled_loop_equals_the_frozen_reference(variant, gains):
    cfg = scenario(variant, gains)
    t, x, u, h, diverged = ref.run_closed_loop(cfg)
    run = run_closed_loop(cfg)
    assert diverged is None and run.diverged is None
    assert np.array_equal(run.t, t)
    assert rel(run.x[-1], x[-1]) <= TOL, rel(run.x[-1], x[-1])
    assert np.abs(run.u - u).max() <= TOL * np.abs(u).max()
    if variant == "nominal":
        assert np.all(np.isnan(run.h)) and np.all(np.isnan(h))
    else:
        assert np.abs(run.h - h).max() <= 1e-12
    assert np.linalg.norm(x[-1] - x[0]) > 10.0  # the run did something


@pytest.mark.parametrize(
    "policy,lag_s,watchdog",
    [("hold_last", None, 5), ("zero", None, 5), ("hold_last", 0.1, 3), ("zero", 0.5, 2)],
)
@pytest.mark.parametrize("variant", ["full", "nominal"])
def test_compiled_estimated_loop_equals_reference_and_arbiter_loop(variant, policy, lag_s, watchdog):
    cfg = scenario(variant, duration=60.0)
    t, x, u, h, diverged, state = ref.run_closed_loop_estimated(
        cfg, ERRORS, lag_s=lag_s, watchdog_periods=watchdog, timeout_policy=policy
    )
    arb = run_closed_loop_estimated(
        cfg, ERRORS, lag_s=lag_s, watchdog_periods=watchdog, timeout_policy=policy
    )
    run = run_compiled(cfg, LoopConfig(ERRORS, lag_s, policy, watchdog))
    for r in (arb, run):
        assert np.array_equal(r.meta["command_state"], state)
        assert np.array_equal(r.t, t)
        assert rel(r.x[-1], x[-1]) <= TOL
        assert np.abs(r.u - u).max() <= TOL * np.abs(u).max()
        assert np.array_equal(np.isnan(r.h), np.isnan(h))
        assert np.nanmax(np.abs(r.h - h), initial=0.0) <= 1e-12
    assert run.meta["dropped"] == arb.meta["dropped"] > 0 and run.meta["passed"] == arb.meta["passed"]
    kinds = set(np.unique(state))
    assert 3 in kinds and 2 in kinds  # lag fill and timeouts happen
    if lag_s is not None and lag_s < ERRORS.delay_s:
        assert 4 in kinds  # every answer stale: the watchdog engages


def test_objects_stepped_from_python_equal_the_compiled_loop_bit_for_bit():
    """What the ROS nodes call (Plant.step, compute, target_state) is the compiled loop's arithmetic."""
    cfg = scenario("full", "30", duration=60.0)
    plant, ctrl, lim = Plant(cfg), make_controller(cfg), cfg.actuator.limits()
    xs = [plant.x]
    for _ in range(cfg.timing.steps):
        u, _ = saturate(ctrl.compute(plant.t, plant.x, plant.target_state()), lim)
        xs.append(plant.step(u, cfg.timing.control_period_s))
    assert np.array_equal(np.array(xs), run_closed_loop(cfg).x)


def test_plant_equals_reference_open_loop_tumbling():
    cfg = ScenarioConfig().with_overrides(initial_state={"omega_radps": [0.2, -0.1, 0.25]})
    a, b = Plant(cfg), ref.RefPlant(cfg)
    switches = 0
    for k in range(500):
        u = np.array([np.sin(0.1 * k), 1.0, -0.5, 0.01, -0.02, 0.005 * np.cos(0.3 * k)])
        s = a.x[3:6].copy()
        a.step(u, 0.1)
        b.step(u, 0.1)
        switches += np.linalg.norm(a.x[3:6] - s) > 0.5
        assert rel(a.x, b.x) <= TOL
        assert np.allclose(a.target_state().as_array(), b.target(), rtol=1e-14, atol=0)
    assert switches >= 2  # the shadow switch is exercised


@pytest.mark.parametrize("mode", ["region", "literal"])
@pytest.mark.parametrize("variant", PAPER_VARIANTS)
def test_controller_kernel_equals_reference_on_the_same_inputs(variant, mode):
    cfg = ScenarioConfig().with_overrides(switching={"mode": mode})
    plant, new, old = ref.RefPlant(cfg), make_controller(cfg, variant), ref.RefController(cfg, variant)
    rng = np.random.default_rng(5)
    for k in range(150):
        x = plant.x + rng.normal(0.0, 0.05, 12) * (k % 3 == 0)
        tg = plant.target()
        u_new = new.compute(plant.t, x, _target(tg, plant))
        u_old = old.compute(plant.t, x, tg)
        assert np.abs(u_new - u_old).max() <= 1e-12 * np.abs(u_old).max()
        assert np.allclose(new.diag, old.diag, rtol=1e-11, atol=1e-13)
        plant.step(u_old, 0.1)
    assert new.variant == variant and new.code is Variant(VARIANT_CODE[variant])


def _target(arr, plant):
    from rvd.dynamics.orbit import TargetState

    return TargetState(arr[0], 0.0, arr[1], arr[2], arr[3], arr[4])


def test_a_diverging_run_ends_where_the_reference_ends():
    cfg = scenario(
        "nominal", duration=60.0, actuator={"max_force_N": [0.01] * 3}, divergence={"max_position_m": 30.0}
    )
    t, x, u, h, diverged = ref.run_closed_loop(cfg)
    run = run_closed_loop(cfg)
    assert diverged and run.diverged == diverged and len(run.t) == len(t) < cfg.timing.steps + 1
    assert rel(run.x[-1], x[-1]) <= TOL
