"""The in-process closed loops: plant and controller stepped at the control period (ZOH).

:func:`run_closed_loop` is the truth loop (the compiled kernel for the paper's controller, a
Python loop for any other :class:`rvd.control.backstepping.Controller`);
:func:`run_closed_loop_estimated` is the lockstep loop with the estimator between plant and
controller, stepped from Python through :class:`rvd.sim.arbiter.CommandArbiter` exactly as
``plant_sim`` steps it over DDS (the compiled kernel applies the same rules,
:mod:`rvd.sim.stepping`, without Python per step).
"""
from __future__ import annotations

import numpy as np

from rvd.base.progress import Progress
from rvd.control.backstepping import DIAG_FIELDS, BacksteppingController, Controller, d_star, make_controller
from rvd.dynamics.orbit import KeplerOrbit, TargetState
from rvd.dynamics.plant import Plant
from rvd.dynamics.relative import disturbance
from rvd.params.estimator import EstimatorConfig
from rvd.params.scenario import ScenarioConfig
from rvd.sim.arbiter import CommandArbiter, StepState, Verdict
from rvd.sim.compiled import run_compiled
from rvd.sim.estimator import EstimatorModel
from rvd.sim.safety import divergence_reason, saturate
from rvd.sim.series import RunSeries
from rvd.sim.stepping import lag_steps


def approximation_error(run: RunSeries, cfg: ScenarioConfig) -> np.ndarray:
    """d* minus the compensation the controller applied, (K, 6): the residual of Fig. 4.

    d* = d - D~ x2 - N~1 (16) from the true and estimated models; the compensation is
    (1-h)(Ŵ^T Phi + Tanh(z2/varpi) ε̂) + h Tanh(z2/varpi) γ̂ (the negative of the adaptive
    terms of (20)), read from the run's diagnostics ``robust_0`` .. ``robust_5``.
    """
    if run.diag is None or "robust_0" not in run.diag_fields:
        raise ValueError("this run has no controller diagnostics")
    orbit = KeplerOrbit.from_config(cfg.orbit)
    amp = np.concatenate([cfg.disturbance.force_amplitude_N, cfg.disturbance.torque_amplitude_Nm])
    n_dist = orbit.mean_motion * cfg.disturbance.frequency_scale
    i0 = run.diag_fields.index("robust_0")
    out = np.empty((len(run.u), 6))
    for k in range(len(run.u)):
        r, v = orbit.eci_state(run.t[k])
        tgt = TargetState.from_eci(r, v, orbit.mu)
        d_true = disturbance(float(run.t[k]), n_dist, amp)
        out[k] = d_star(run.x[k], tgt, cfg, d_true) + run.diag[k, i0:i0 + 6]
    return out


def run_closed_loop(cfg: ScenarioConfig, controller: Controller | None = None, label: str = "",
                    progress: bool = False) -> RunSeries:
    """Run the scenario of ``cfg`` for cfg.timing.duration_s; returns the sampled run.

    u is the applied wrench: the controller's, clipped to ``cfg.actuator`` limits. A state that
    diverges (``rvd.sim.safety.divergence_reason``) ends the run at that step (``RunSeries.diverged``).
    The paper's controller runs as one compiled kernel (:func:`rvd.sim.compiled.run_compiled`); any other
    :class:`Controller` is stepped from Python with the same plant.
    """
    report = progress_printer(label, cfg) if progress else None
    try:
        return _run_truth_loop(cfg, controller, label, report)
    finally:
        if report is not None:
            report.close()


def _run_truth_loop(cfg: ScenarioConfig, controller, label: str, report) -> RunSeries:
    if controller is None or isinstance(controller, BacksteppingController):
        return run_compiled(cfg, None, controller, label, on_chunk=report)
    plant = Plant(cfg)
    ctrl = controller
    ctrl.reset()
    T = cfg.timing.control_period_s
    K = cfg.timing.steps
    t = np.empty(K + 1)
    x = np.empty((K + 1, 12))
    u = np.empty((K, 6))
    diag = np.zeros((K, len(DIAG_FIELDS)))
    has_diag = hasattr(ctrl, "diag")
    limits = cfg.actuator.limits()
    diverged = None
    for k in range(K):
        t[k] = plant.t
        x[k] = plant.x
        u[k], _ = saturate(ctrl.compute(plant.t, plant.x, plant.target_state()), limits)
        if has_diag:
            diag[k] = ctrl.diag
        plant.step(u[k], T)
        diverged = divergence_reason(plant.x, cfg.divergence)
        if diverged:
            K = k + 1
            break
        if report and (k + 1) % 250 == 0:
            report(k + 1, K)
    t[K] = plant.t
    x[K] = plant.x
    t, x, u, diag = t[:K + 1], x[:K + 1], u[:K], diag[:K]
    nominal = getattr(ctrl, "variant", "") == "nominal"
    h = np.full(K, np.nan) if (nominal or not has_diag) else diag[:, 0].copy()
    return RunSeries(t=t, x=x, u=u, h=h, label=label, diag=diag if has_diag else None,
                     diag_fields=tuple(DIAG_FIELDS) if has_diag else (), diverged=diverged)


def run_closed_loop_estimated(scenario, est_cfg: EstimatorConfig | None = None, *, lag_s: float | None = None,
                              watchdog_periods: int = 5, timeout_policy: str = "hold_last", controller=None,
                              label: str = ""):
    """The in-process loop with the estimator model between plant and controller (lockstep rule).

    What the ROS nodes do in ``lockstep`` mode, step for step (docs/interfaces.md), through the
    same :class:`rvd.sim.arbiter.CommandArbiter` as ``plant_sim``:

    * the truth x_k (stamp t_k) goes through :class:`EstimatorModel` (push at t_k, pop at t_k:
      the delay is counted on the stamps and released samples keep their stamps);
    * every released sample (s, y) is answered with u = saturate(ctrl.compute(s, y, target(s)))
      and offered to the arbiter, in release order, as its wrench would reach the plant;
    * the first D = ceil(lag / T) steps run with the zero wrench (``lag_s`` defaults to the
      estimator delay); a step without an acceptable answer (a dropped sample) is the lockstep
      timeout: ``timeout_policy`` for N - 1 steps in a row, then zero (the watchdog);
    * a state that diverges (``rvd.sim.safety.divergence_reason``) ends the run at that step.

    Returns an :class:`rvd.sim.series.RunSeries` (h from the controller's diagnostics) whose
    ``meta`` holds ``command_state`` (per step, :class:`rvd.sim.arbiter.StepState`), ``dropped``,
    ``passed`` and the arbiter's counters. With ``est_cfg`` inactive this is ``run_closed_loop``.
    """
    est = EstimatorModel(est_cfg or EstimatorConfig())
    cfg = scenario
    plant = Plant(cfg)
    ctrl = controller if controller is not None else make_controller(cfg)
    ctrl.reset()
    T = cfg.timing.control_period_s
    T_ns = int(round(T * 1e9))
    K = cfg.timing.steps
    lag = lag_steps(est.cfg.delay_s if lag_s is None else lag_s, T)
    limits = cfg.actuator.limits()
    arbiter = CommandArbiter(K, T_ns, mode="lockstep", lag_steps=lag, timeout_policy=timeout_policy,
                             watchdog_periods=watchdog_periods, limits=limits)
    has_h = hasattr(ctrl, "diag") and getattr(ctrl, "variant", "") != "nominal"
    t = np.arange(K + 1) * T_ns / 1e9
    x = np.empty((K + 1, 12))
    h = np.full(K, np.nan)
    targets = {}

    def answer(s, y):
        """The controller's (clipped) wrench for the sample of stamp s; its h kept by stamp."""
        u, _ = saturate(ctrl.compute(s / 1e9, y, targets[s]), limits)
        if has_h and s < K * T_ns:
            h[s // T_ns] = float(ctrl.diag[0])
        return u

    n = K
    diverged = None
    for k in range(K):
        stamp = k * T_ns
        x[k] = plant.x
        targets[stamp] = plant.target_state()
        est.push(stamp, plant.x, stamp)
        applied = False
        for s, y in est.pop_ready(stamp):
            u = answer(s, y)
            if k >= lag and not applied:
                applied = arbiter.offer(k, s, u) is Verdict.APPLY
        if k < lag:
            arbiter.lag_fill(k)
        elif not applied:
            arbiter.timeout(k)
        plant.step(arbiter.wrench(k), T)
        diverged = divergence_reason(plant.x, cfg.divergence)
        if diverged:
            n = k + 1
            break
    x[n] = plant.x
    if diverged is None:
        targets[K * T_ns] = plant.target_state()
        est.push(K * T_ns, plant.x, K * T_ns)          # the final state is published too (its answer is not applied)
        for s, y in est.pop_ready(K * T_ns):
            answer(s, y)
    state = arbiter.state[:n]
    assert not (state == StepState.NONE).any()
    return RunSeries(t=t[:n + 1], x=x[:n + 1], u=arbiter.applied[:n], h=h[:n], label=label,
                     diverged=diverged, meta=dict(command_state=state, dropped=est.dropped, passed=est.passed,
                                                  lag_steps=lag, **arbiter.values()))


def progress_printer(label: str, cfg: ScenarioConfig):
    """A callback (steps done, K) showing a run's progress in simulated seconds on the one progress
    display (:class:`rvd.base.progress.Progress`: a bar on a terminal, a line every 2 s otherwise);
    it closes the display at the last step."""
    T = cfg.timing.control_period_s
    bar = Progress(cfg.timing.duration_s, f"rvd-sim {label or 'run'}", "s simulated", fmt=lambda v: f"{v:.1f}")

    def report(k: int, K: int) -> None:
        bar.set(k * T)
        if k >= K:
            bar.close()
    report.close = bar.close
    return report
