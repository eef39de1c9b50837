"""Metrics of a run (the keys of ``rvd-sim --json``), from the sampled series alone.

A diverged run (``diverged_at_s`` set, or a non-finite state anywhere) has no final errors
and no settle times (``None``): a NaN is a failure, never "below a threshold".
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rvd.control.backstepping import network_input
from rvd.dynamics.orbit import KeplerOrbit, target_array_into, target_params

METRIC_KEYS = ("final_position_error_m", "final_velocity_error_mps", "final_attitude_error_mrp",
               "final_angular_rate_error_radps", "settle_time_position_0p1m_s", "settle_time_position_0p01m_s",
               "settle_time_attitude_1e-3_s", "peak_force_N", "peak_torque_Nm", "force_impulse_Ns",
               "torque_impulse_Nms", "h_fraction", "h_exit_s", "h_active_fraction", "coverage_exit_s",
               "uncovered_fraction", "coverage_min", "diverged_at_s")
FINAL_WINDOW_S = 20.0
#: A sample is covered by the network when its largest activation max_i phi_i(y) is at least this.
COVERAGE_THRESHOLD = 0.5
#: ... and the network is taken as in charge once that (or h = 0) held for this long [s].
EXIT_DWELL_S = 20.0
_EXIT = ("the first sample time t_k at which {} no longer holds, after it held at every sample of a span of "
         f"at least {EXIT_DWELL_S:g} s (the network in charge, then not); none if it never held that long or "
         "held to the end{}")
_FINAL = (f"the mean of {{}} over the samples t_k >= t_K − {FINAL_WINDOW_S:g} s (the last {FINAL_WINDOW_S:g} s of "
          "the run, its end point included); none for a diverged run")
_SETTLE = ("the first sample time t_k after which {} at every later sample to the end (t_0 if always; none "
           "if it ends above, or the run diverged)")
#: Each metric's exact definition (docs, generated; tests/test_contract.py recomputes each from it).
METRIC_DEFINITIONS = {
    "final_position_error_m": _FINAL.format("‖r(t_k)‖ [m]"),
    "final_velocity_error_mps": _FINAL.format("‖v(t_k)‖ [m/s]"),
    "final_attitude_error_mrp": _FINAL.format("‖σ(t_k)‖"),
    "final_angular_rate_error_radps": _FINAL.format("‖ω(t_k)‖ [rad/s]"),
    "settle_time_position_0p1m_s": _SETTLE.format("‖r‖ < 0.1 m"),
    "settle_time_position_0p01m_s": _SETTLE.format("‖r‖ < 0.01 m"),
    "settle_time_attitude_1e-3_s": _SETTLE.format("‖σ‖ < 1e-3"),
    "peak_force_N": "per axis of pursuer_body, the largest |f_i| of the applied wrenches [N]",
    "peak_torque_Nm": "per axis, the largest |τ_i| of the applied wrenches [N m]",
    "force_impulse_Ns": "Σ_k ‖f_k‖ (t_k+1 − t_k) over the applied wrenches [N s]",
    "torque_impulse_Nms": "Σ_k ‖τ_k‖ (t_k+1 − t_k) [N m s]",
    "h_fraction": "the fractions of steps with h ≤ 0 (network only), 0 < h < 1 (blend), h ≥ 1 (robust only); "
                  "none without h (the nominal law)",
    "h_exit_s": _EXIT.format("h_k ≤ 0", "; none without h (the nominal law)"),
    "h_active_fraction": "the fraction of steps with h > 0 (the robust term acting, alone or blended); none "
                         "without h",
    "coverage_exit_s": _EXIT.format(f"the coverage c_k ≥ {COVERAGE_THRESHOLD:g}", "; c_k = max_i φ_i(y_k), the "
                                    "largest activation of any centre at the network's input y_k of the true "
                                    "state x_k and the target at t_k (§2.2, (17)); none without a network "
                                    "(the nominal law) or where the run's network is not known (a controller "
                                    "node the run did not start as adaptive_controller: pd, external)"),
    "uncovered_fraction": f"the fraction of samples with c_k < {COVERAGE_THRESHOLD:g}; none without a network",
    "coverage_min": "the smallest c_k over the samples; none without a network",
    "diverged_at_s": "when the run was ended as diverged (or its first non-finite sample); none otherwise",
}
assert tuple(METRIC_DEFINITIONS) == METRIC_KEYS


def settle_time(t: np.ndarray, norm: np.ndarray, threshold: float):
    """First time after which ``norm`` stays below ``threshold`` to the end; None if it ends above.

    A non-finite value counts as above the threshold.
    """
    above = np.nonzero(~(norm < threshold))[0]
    if len(above) == 0:
        return round(float(t[0]), 9)
    if above[-1] == len(norm) - 1:
        return None
    return round(float(t[above[-1] + 1]), 9)


def first_exit(t: np.ndarray, held: np.ndarray, dwell_s: float = EXIT_DWELL_S):
    """The first t_k with ``held[k]`` False after ``held`` was True at every sample of a span of at least
    ``dwell_s`` [s]; None if it never held that long or held to the end. t (>= len(held),)."""
    held = np.asarray(held, bool)
    t = np.asarray(t, float)[:len(held)]
    k, n = 0, len(held)
    while k < n:
        if not held[k]:
            k += 1
            continue
        off = np.nonzero(~held[k:])[0]
        end = n if len(off) == 0 else k + off[0]
        if end == n:
            return None
        if t[end] - t[k] >= dwell_s:
            return round(float(t[end]), 9)
        k = end
    return None


@njit(cache=True)
def _coverage(p, tp, t, x, out):
    """out[k] = max_i phi_i(y_k) = exp(-min_i |y_k - c_i|^2 / eta_i^2) (exp is monotone: one exponential per
    sample), NaN where y_k is not finite. The samples are the innermost loop, so the distances vectorize;
    each |y_k - c_i|^2 is summed over j in rbf_phi_into's order, so for a finite y_k the number is
    max(rbf_phi) to the bit (tests/test_anywhere.py; a finite state gives a finite y, one that is not gives
    NaN in y and so NaN, as before). Per 200 s run: 2.8-5.2 ms against 8.9-14.6 ms for the per-sample max of the
    exponentials (medians of 30 calls in 3 interleaved pairs of processes)."""
    n, (l, m) = t.shape[0], p.centres.shape
    ys = np.empty((m, n))
    finite = np.ones(n, dtype=np.bool_)
    tgt, y = np.empty(6), np.empty(m)
    for k in range(n):
        target_array_into(t[k], tp, tgt)
        network_input(p, x[k], tgt, y)
        for j in range(m):
            ys[j, k] = y[j]
            if not np.isfinite(y[j]):
                finite[k] = False
    q_min = np.full(n, np.inf)
    s = np.empty(n)
    for i in range(l):
        s[:] = 0.0
        for j in range(m):
            c = p.centres[i, j]
            for k in range(n):
                d = ys[j, k] - c
                s[k] += d * d
        inv = p.inv_eta2[i]
        for k in range(n):
            q = s[k] * inv
            if q < q_min[k]:
                q_min[k] = q
    for k in range(n):
        out[k] = (np.exp(-q_min[k]) if l > 0 else 0.0) if finite[k] else np.nan


def network_coverage(cfg, t, x, controller=None) -> np.ndarray | None:
    """c_k = max_i φ_i(y_k) per sample (K+1,): the network's input y_k of the state x_k and the target at t_k.

    ``controller``: the run's :class:`rvd.control.backstepping.BacksteppingController` (built from ``cfg``
    otherwise). None for the nominal law (no network). NaN where the state is not finite.
    """
    from rvd.control.backstepping import BacksteppingController

    ctrl = controller if controller is not None else BacksteppingController(cfg)
    if ctrl.variant == "nominal":
        return None
    t = np.ascontiguousarray(t, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty(len(t))
    _coverage(ctrl.params, target_params(KeplerOrbit.from_config(cfg.orbit)), t, x, out)
    return out


def _finite(v: float):
    """A float, or None when it is not finite (JSON has no NaN)."""
    return float(v) if math.isfinite(v) else None


def compute_metrics(t, x, u, h, final_window_s: float = FINAL_WINDOW_S, diverged_at_s: float | None = None,
                    coverage=None) -> dict:
    """t (K+1,), x (K+1, 12), u (K, 6) held over [t_k, t_k+1), h (K,) or NaN; coverage (K+1,) c_k of
    :func:`network_coverage` or None (its metrics are then none).

    ``diverged_at_s``: the time the run was ended as diverged (the loop's verdict); a
    non-finite state is taken as divergence at its first sample in any case.
    """
    t, x, u, h = (np.asarray(a, float) for a in (t, x, u, h))
    bad = np.nonzero(~np.isfinite(x).all(axis=1))[0]
    if bad.size and diverged_at_s is None:
        diverged_at_s = float(t[bad[0]])
    diverged = diverged_at_s is not None
    n = {name: np.linalg.norm(x[:, sl], axis=1) for name, sl in
         (("r", slice(0, 3)), ("sigma", slice(3, 6)), ("v", slice(6, 9)), ("omega", slice(9, 12)))}
    last = t >= t[-1] - final_window_s
    dt = np.diff(t)
    hf = h_exit = h_active = None
    if len(h) and not np.all(np.isnan(h)):
        hf = {"nn_only": float(np.mean(h <= 0.0)), "blend": float(np.mean((h > 0.0) & (h < 1.0))),
              "robust_only": float(np.mean(h >= 1.0))}
        h_exit, h_active = first_exit(t, h <= 0.0), float(np.mean(h > 0.0))
    cov_exit = uncovered = cov_min = None
    if coverage is not None and len(coverage):
        c = np.asarray(coverage, float)
        covered = c >= COVERAGE_THRESHOLD
        cov_exit, uncovered = first_exit(t, covered), float(np.mean(~covered))
        cov_min = _finite(np.min(np.where(np.isfinite(c), c, np.inf))) if np.isfinite(c).any() else None

    def final(name):
        return None if diverged else _finite(n[name][last].mean())

    def settle(name, threshold):
        return None if diverged else settle_time(t, n[name], threshold)

    uf = np.where(np.isfinite(u), u, 0.0)
    return {
        "final_position_error_m": final("r"),
        "final_velocity_error_mps": final("v"),
        "final_attitude_error_mrp": final("sigma"),
        "final_angular_rate_error_radps": final("omega"),
        "settle_time_position_0p1m_s": settle("r", 0.1),
        "settle_time_position_0p01m_s": settle("r", 0.01),
        "settle_time_attitude_1e-3_s": settle("sigma", 1e-3),
        "peak_force_N": np.abs(uf[:, 0:3]).max(axis=0, initial=0.0).tolist(),
        "peak_torque_Nm": np.abs(uf[:, 3:6]).max(axis=0, initial=0.0).tolist(),
        "force_impulse_Ns": float(np.sum(np.linalg.norm(uf[:, 0:3], axis=1) * dt)),
        "torque_impulse_Nms": float(np.sum(np.linalg.norm(uf[:, 3:6], axis=1) * dt)),
        "h_fraction": hf,
        "h_exit_s": h_exit,
        "h_active_fraction": h_active,
        "coverage_exit_s": cov_exit,
        "uncovered_fraction": uncovered,
        "coverage_min": cov_min,
        "diverged_at_s": None if diverged_at_s is None else round(float(diverged_at_s), 9),
    }


def format_value(v) -> str:
    """A metric value as the tables print it."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, dict):
        return "/".join(f"{x:.2f}" for x in v.values())
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"
    return f"{v:.4g}"


def format_table(rows: dict[str, dict]) -> str:
    """A text table: one column per run label, one row per metric."""
    labels = list(rows)
    fmt = format_value
    names = list(METRIC_KEYS)
    width = max(len(s) for s in names) + len(" (nn/blend/robust)") + 2
    cols = [max(len(lb), *(len(fmt(rows[lb][k])) for k in names)) + 2 for lb in labels]
    out = ["metric".ljust(width) + "".join(lb.rjust(c) for lb, c in zip(labels, cols))]
    for k in names:
        key = k + (" (nn/blend/robust)" if k == "h_fraction" else "")
        out.append(key.ljust(width) + "".join(fmt(rows[lb][k]).rjust(c) for lb, c in zip(labels, cols)))
    return "\n".join(out)
