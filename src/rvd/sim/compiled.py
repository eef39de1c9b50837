"""One run of the closed loop as one compiled kernel: no Python per control step.

:func:`run_compiled` is the in-process loop of :func:`rvd.sim.closed_loop.run_closed_loop` and, given a
:class:`rvd.params.loop.LoopConfig` with estimator errors, of
:func:`rvd.sim.closed_loop.run_closed_loop_estimated`: the same results (tested to round-off against
both and against the frozen reference of the original code). The kernel :func:`run_steps` calls
the same njit functions as the objects the ROS nodes use: :func:`rvd.dynamics.plant.rk4_steps`,
:func:`rvd.control.backstepping.controller_step`, :func:`rvd.dynamics.orbit.target_array_into`,
:func:`rvd.sim.safety.saturate_into`, :func:`rvd.sim.safety.divergence_code` and
:func:`rvd.sim.estimator.corrupt_into` with the random numbers of
:meth:`rvd.sim.estimator.EstimatorModel.predraw`.

The estimated loop follows the lockstep rules of :class:`rvd.sim.arbiter.CommandArbiter` for this
loop, where one sample is published per step and the estimator releases the sample of step j at
step j + L (L = its delay in whole periods): the first D steps (the command lag) get the zero wrench
(LAG_FILL); an answer stamped in [t_k - D, t_k] is applied (ANSWERED); otherwise the step times out:
``timeout_policy`` (hold_last / zero) for N - 1 steps in a row, then zero (WATCHDOG) until a command
returns. The kernel runs in chunks of steps so that a caller can show progress and stop a run
that passes a wall-time limit.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from numba import njit

from rvd.control.backstepping import DIAG_FIELDS, BacksteppingController, controller_step
from rvd.dynamics.orbit import KeplerOrbit, target_array_into, target_params
from rvd.dynamics.plant import initial_state, plant_params, rk4_steps, rk4_work
from rvd.sim.arbiter import StepState
from rvd.sim.estimator import EstimatorModel, corrupt_into
from rvd.sim.safety import divergence_code, divergence_limits, divergence_reason, saturate_into
from rvd.sim.series import RunSeries
from rvd.sim.stepping import ACCEPT, STALE, check_lag, command_verdict, lag_steps, watchdog_step

_ANSWERED, _HELD, _LAG_FILL, _WATCHDOG = (
    int(StepState.ANSWERED),
    int(StepState.HELD),
    int(StepState.LAG_FILL),
    int(StepState.WATCHDOG),
)
_ACCEPT, _STALE = ACCEPT, STALE
CHUNK_STEPS = 250  # control steps per kernel call (progress and wall-time checks between calls)


class EstimatorArrays(NamedTuple):
    """The estimator error model and lockstep rules of a run, as the kernel takes them."""

    mode: int  # 0: truth to the controller (run_closed_loop); 1: estimator + lockstep rules
    bias: np.ndarray  # (12,) EstimatorConfig.error_arrays()
    sd: np.ndarray  # (4,)
    kept: np.ndarray  # (K + 1,) bool: sample k not dropped
    z: np.ndarray  # (K + 1, 12) its standard normals
    release: int  # L: the sample of step j is released at step j + L
    lag: int  # D: command lag [steps]
    hold_last: bool  # timeout policy
    watchdog: int  # N [steps]
    period_ns: int  # T [ns]


class LoopBuffers(NamedTuple):
    """Work buffers and the loop's carried state between chunks."""

    work: np.ndarray  # rk4_work()
    kin: np.ndarray  # (3, 4)
    tgt: np.ndarray  # (6,) target now
    tgts: np.ndarray  # (K + 1, 6) target per stamp (estimated loop)
    ys: np.ndarray  # (K + 1, 12) corrupted samples per stamp (estimated loop)
    u: np.ndarray  # (6,) controller output
    ua: np.ndarray  # (6,) applied wrench
    mask: np.ndarray  # (6,) bool
    C: np.ndarray  # (3, 3) scratch of the estimator
    f: np.ndarray  # (1,) [t of the last controller call (NaN: none)]
    i: np.ndarray  # (4,) [watchdog streak, samples dropped, samples released, newest stamp index taken]
    taken: np.ndarray  # (K + 1,) bool: stamps whose command was taken (estimated loop)
    taken_u: np.ndarray  # (K + 1, 6) ... and that command


class LoopOutputs(NamedTuple):
    t: np.ndarray  # (K + 1,) [s]
    x: np.ndarray  # (K + 1, 12)
    u: np.ndarray  # (K, 6) applied wrench
    h: np.ndarray  # (K,) NaN where none
    diag: np.ndarray  # (K, len(DIAG_FIELDS))
    state: np.ndarray  # (K,) int8 StepState


@njit(cache=True)
def _control(t, x, tgt, cp, cs, lim, b):
    """The controller at time t [s] on x, its wrench clipped into b.u (D19: called once per sample)."""
    dt = 0.0 if np.isnan(b.f[0]) else max(0.0, t - b.f[0])
    b.f[0] = t
    controller_step(cp, cs, x, tgt, dt, b.u)
    saturate_into(b.u, lim, b.u, b.mask)


@njit(cache=True)
def _answer(j, K, cp, cs, lim, est, b, out, has_h):
    """The estimated loop: the controller answers the sample of stamp j (if it was not dropped)."""
    if j < 0 or not est.kept[j]:
        return False
    b.i[2] += 1
    _control((j * est.period_ns) / 1e9, b.ys[j], b.tgts[j], cp, cs, lim, b)
    if has_h and j < K:
        out.h[j] = cs.diag[0]
    return True


@njit(cache=True)
def run_steps(k0, k1, K, n_sub, x, pp, cp, cs, tp, lim, div_lim, est, b, out, has_h):
    """Control steps k0 .. k1-1 of K on the state x (12,) in place; returns (steps done, divergence code).

    Step k: sample x at t_k, the controller's wrench (saturated), n_sub RK4 steps over the period,
    divergence check.
    """
    for k in range(k0, k1):
        out.x[k, :] = x
        t_plant = (k * n_sub) * pp.h  # Plant.t = k_plant * h
        target_array_into(t_plant, tp, b.tgt)
        if est.mode == 0:
            out.t[k] = t_plant
            _control(t_plant, x, b.tgt, cp, cs, lim, b)
            b.ua[:] = b.u
            out.h[k] = cs.diag[0]
            out.state[k] = _ANSWERED
        else:
            b.tgts[k, :] = b.tgt
            if est.kept[k]:
                corrupt_into(x, est.bias, est.sd, est.z[k], b.ys[k], b.C)
            else:
                b.i[1] += 1
            j = k - est.release
            answered = _answer(j, K, cp, cs, lim, est, b, out, has_h)
            if k < est.lag:  # no answer can exist yet: the zero wrench
                out.state[k] = _LAG_FILL
                b.ua[:] = 0.0
            else:  # the step rules of rvd.sim.stepping, as CommandArbiter applies them
                code = _STALE
                if answered:
                    code, i = command_verdict(k, j * est.period_ns, b.u, est.period_ns, est.lag, True, True,
                                              b.taken, b.taken_u, b.i[3])
                if code == _ACCEPT:
                    b.taken[i] = True
                    b.taken_u[i, :] = b.u
                    b.i[3] = i
                    b.i[0], zero = watchdog_step(b.i[0], True, est.watchdog)
                    out.state[k] = _ANSWERED
                    b.ua[:] = b.u
                else:  # lockstep timeout: the policy, then the watchdog's zero wrench
                    b.i[0], zero = watchdog_step(b.i[0], False, est.watchdog)
                    if zero:
                        out.state[k] = _WATCHDOG
                        b.ua[:] = 0.0
                    else:
                        out.state[k] = _HELD
                        if not est.hold_last:
                            b.ua[:] = 0.0  # hold_last: the previous wrench stays
        out.diag[k, :] = cs.diag
        out.u[k, :] = b.ua
        rk4_steps(x, t_plant, b.ua, n_sub, pp, b.work, b.kin)
        code = divergence_code(x, div_lim)
        if code != 0:
            return k + 1, code
    return k1, 0


@njit(cache=True)
def finish_estimated(K, x, cp, cs, tp, lim, est, b, out, has_h, t_end):
    """The final state is published too: its sample pushed, and the answer released at K computed."""
    target_array_into(t_end, tp, b.tgt)
    b.tgts[K, :] = b.tgt
    if est.kept[K]:
        corrupt_into(x, est.bias, est.sd, est.z[K], b.ys[K], b.C)
    else:
        b.i[1] += 1
    _answer(K - est.release, K, cp, cs, lim, est, b, out, has_h)


def estimator_arrays(loop, steps: int, period_s: float) -> EstimatorArrays:
    """The kernel's estimator input for a :class:`rvd.params.loop.LoopConfig` (None: the truth loop)."""
    if loop is None:
        z = np.zeros((1, 12))
        return EstimatorArrays(0, np.zeros(12), np.zeros(4), np.ones(1, dtype=np.bool_), z, 0, 0, True, 1, 1)
    ec = loop.estimator
    kept, z = EstimatorModel(ec).predraw(steps + 1)
    bias, sd = ec.error_arrays()
    lag_s = ec.delay_s if loop.command_lag_s is None else loop.command_lag_s
    lag = check_lag(lag_steps(lag_s, period_s), steps, lag_s)
    return EstimatorArrays(1, bias, sd, kept, z, lag_steps(ec.delay_s, period_s), lag,
                           loop.timeout_policy == "hold_last", int(loop.watchdog_periods),
                           int(round(period_s * 1e9)))


def run_compiled(cfg, loop=None, controller: BacksteppingController | None = None, label: str = "",
                 on_chunk=None, wall_limit_s: float | None = None):
    """One run of scenario ``cfg`` (with the estimator and lockstep settings ``loop``, or the truth loop).

    Returns a :class:`rvd.sim.series.RunSeries`; ``meta`` holds ``command_state`` and the estimator's
    ``dropped`` / ``passed`` counts. ``on_chunk(steps_done, K)`` is called between kernel chunks;
    ``wall_limit_s`` raises :class:`WallTimeExceeded` when a run computes for longer.
    """
    ctrl = controller if controller is not None else BacksteppingController(cfg)
    ctrl.reset()
    T, K = cfg.timing.control_period_s, cfg.timing.steps
    pp = plant_params(cfg)
    tp = target_params(KeplerOrbit.from_config(cfg.orbit))
    est = estimator_arrays(loop, K, T)
    lim = cfg.actuator.limits()
    m = est.kept.shape[0] if est.mode else 1
    b = LoopBuffers(rk4_work(), np.empty((3, 4)), np.empty(6), np.empty((m, 6)), np.zeros((m, 12)),
                    np.zeros(6), np.zeros(6), np.zeros(6, dtype=np.bool_), np.empty((3, 3)),
                    np.array([np.nan]), np.array([0, 0, 0, -1], dtype=np.int64), np.zeros(m, dtype=np.bool_),
                    np.zeros((m, 6)))
    n_sub = int(round(T / pp.h))
    out = LoopOutputs(np.empty(K + 1), np.empty((K + 1, 12)), np.empty((K, 6)), np.full(K, np.nan),
                      np.zeros((K, len(DIAG_FIELDS))), np.zeros(K, dtype=np.int8))
    x = initial_state(cfg)
    has_h = ctrl.variant != "nominal"
    div_lim = divergence_limits(cfg.divergence)
    wall0 = time.perf_counter()
    k, code = 0, 0
    while k < K and code == 0:
        k, code = run_steps(k, min(K, k + CHUNK_STEPS), K, n_sub, x, pp, ctrl.params, ctrl.state, tp, lim,
                            div_lim, est, b, out, has_h)
        if on_chunk is not None:
            on_chunk(k, K)
        if wall_limit_s is not None and k < K and code == 0 and time.perf_counter() - wall0 > wall_limit_s:
            raise WallTimeExceeded(f"passed the wall-time limit of {wall_limit_s:g} s at step {k} of {K}")
    n = k
    out.x[n] = x
    diverged = divergence_reason(x, cfg.divergence) if code else None
    if est.mode:
        t = np.arange(n + 1) * est.period_ns / 1e9
        if code == 0:
            finish_estimated(K, x, ctrl.params, ctrl.state, tp, lim, est, b, out, has_h, (K * n_sub) * pp.h)
    else:
        t = out.t[:n + 1]
        t[n] = (n * n_sub) * pp.h
    h = out.h[:n].copy() if has_h else np.full(n, np.nan)
    meta = dict(command_state=out.state[:n].copy())
    if est.mode:
        meta.update(dropped=int(b.i[1]), passed=int(b.i[2]), lag_steps=est.lag)
    ctrl._t_last = None if np.isnan(b.f[0]) else float(b.f[0])
    return RunSeries(t=t.copy(), x=out.x[:n + 1].copy(), u=out.u[:n].copy(), h=h, label=label,
                     diag=out.diag[:n].copy(), diag_fields=tuple(DIAG_FIELDS), meta=meta, diverged=diverged)


class WallTimeExceeded(RuntimeError):
    """A run computed for longer than its wall-time limit."""
