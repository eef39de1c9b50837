"""In-process closed loop: plant and controller stepped at the control period (ZOH)."""
from __future__ import annotations

import sys
import time

import numpy as np

from rvd.control.backstepping import DIAG_FIELDS, BacksteppingController, Controller, d_star
from rvd.dynamics.orbit import KeplerOrbit, TargetState
from rvd.dynamics.plant import Plant
from rvd.dynamics.relative import disturbance
from rvd.params.scenario import ScenarioConfig
from rvd.sim.compiled import run_compiled
from rvd.sim.safety import divergence_reason, saturate
from rvd.sim.series import RunSeries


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


def progress_printer(label: str, cfg: ScenarioConfig):
    """A callback (steps done, K) printing a line per 10 % once a run has computed for over 1 s."""
    wall0 = time.perf_counter()
    state = {"next": 0.1}
    T = cfg.timing.control_period_s

    def report(k: int, K: int) -> None:
        if k / K >= state["next"]:
            if time.perf_counter() - wall0 > 1.0:
                print(f"[rvd-sim] {label or 'run'}: t = {k * T:.1f} / {K * T:.1f} s", file=sys.stderr)
            while k / K >= state["next"]:
                state["next"] += 0.1
    return report
