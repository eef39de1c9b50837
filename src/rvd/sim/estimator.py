"""Estimator realism: seeded noise, constant biases, a fixed transport delay and random dropout.

All off by default (the estimator then passes the truth through unchanged, keeping its stamp).
Noise and biases act on the relative state x = [r, sigma, v, omega] (pursuer_body components);
the attitude error is a small rotation: sigma_meas = sigma composed with the MRP of a rotation
vector drawn with the given standard deviation [rad] (plus the bias rotation).
"""
from __future__ import annotations

from collections import deque

import numpy as np
from numba import njit

from rvd.base.keys import KeyTable, keys
from rvd.dynamics.attitude import dcm_to_mrp_into, mrp_dcm_entries
from rvd.params.estimator import EstimatorConfig


#: The keys of /rvd/estimator/status (``state_estimator``, every status_period_s; docs/interfaces.md).
ESTIMATOR_STATUS_KEYS = KeyTable("/rvd/estimator/status", keys(
    ("taken_truth", "truth messages the node took; = received + repeats + refused_truth_total"),
    ("received", "truth stamps taken (each once)"),
    ("published", "estimates published"),
    ("repeats", "truth stamps seen again: what the stamp released is published again, no new noise"),
    ("dropped", "samples dropped by the error model (dropout)"),
    ("delayed", "samples waiting for their delay"),
    ("error_model", "true when any estimator.* parameter is set (else a byte pass-through)"),
    ("refused_truth_<reason>", "truths refused, per reason (`conflict`: the same stamp with other bytes; "
                               "`future`: more than 1 s ahead of the node's clock)",
     ("malformed", "oversized", "unsupported_encoding", "wrong_frame", "non_finite", "not_a_rotation",
      "conflict", "backwards", "future")),
    ("refused_truth_total", "truths refused, all reasons"),
    ("instance", "`host:pid` of the node's process (another one after a restart)"),
    ("state_calls", "`~/reset` calls taken"),
    ("last_state_call", "the last of them, with its time (simulated)"),
    ("intrusions", "publishers outside the run's description seen on loop topics"),
    ("intruders", "who, and on which topic"),
    ("callback_errors", "exceptions caught in a callback"),
))


@njit(cache=True)
def _rotvec_mrp(p0, p1, p2):
    """The MRP tan(|phi|/4) phi/|phi| of a rotation vector phi [rad] (0 for |phi| < 1e-300)."""
    a = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if a < 1e-300:
        return 0.0, 0.0, 0.0
    k = np.tan(a / 4.0) / a
    return k * p0, k * p1, k * p2


def rotvec_to_dcm(phi: np.ndarray) -> np.ndarray:
    """Passive DCM of a rotation vector phi [rad] (the frame rotated by |phi| about phi/|phi|)."""
    phi = np.asarray(phi, dtype=float)
    return np.array(mrp_dcm_entries(*_rotvec_mrp(phi[0], phi[1], phi[2]))).reshape(3, 3)


@njit(cache=True)
def corrupt_into(x, bias, sd, z, out, C):
    """out = x with biases and noise (``bias``, ``sd``: :meth:`EstimatorConfig.error_arrays`); C: 3x3 scratch.

    z (12,) standard normals in the order :class:`EstimatorModel` draws them: r, v, omega, attitude.
    The attitude error is the rotation phi = bias + sd z composed onto sigma (as DCMs, then Shepperd).
    """
    for i in range(12):
        out[i] = x[i]
    for i in range(3):
        out[i] += bias[i] + sd[0] * z[i]
        out[6 + i] += bias[6 + i] + sd[2] * z[3 + i]
        out[9 + i] += bias[9 + i] + sd[3] * z[6 + i]
    p0, p1, p2 = bias[3] + sd[1] * z[9], bias[4] + sd[1] * z[10], bias[5] + sd[1] * z[11]
    if p0 != 0.0 or p1 != 0.0 or p2 != 0.0:
        d = mrp_dcm_entries(*_rotvec_mrp(p0, p1, p2))
        r = mrp_dcm_entries(out[3], out[4], out[5])
        for i in range(3):
            for j in range(3):
                C[i, j] = d[3 * i] * r[j] + d[3 * i + 1] * r[3 + j] + d[3 * i + 2] * r[6 + j]
        dcm_to_mrp_into(C, out[3:6])


class EstimatorModel:
    """Corrupts truth samples; :meth:`push` a sample, :meth:`pop_ready` the ones whose delay has passed.

    Random numbers, per pushed sample: one uniform for the dropout (when its probability is > 0),
    then, for a sample kept, 12 standard normals (:meth:`_draw_noise`). :meth:`predraw` gives the
    same numbers for a whole run (the compiled loop's input).
    """

    def __init__(self, cfg: EstimatorConfig | None = None):
        self.cfg = cfg or EstimatorConfig()
        self._bias, self._sd = self.cfg.error_arrays()
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.cfg.seed)
        self.queue: deque = deque()
        self.dropped = 0
        self.passed = 0

    def _draw_kept(self) -> bool:
        return not (self.cfg.dropout_probability > 0.0 and self.rng.random() < self.cfg.dropout_probability)

    def _draw_noise(self) -> np.ndarray:
        return self.rng.standard_normal(12)  # the same numbers as four draws of 3 (r, v, omega, attitude)

    def predraw(self, samples: int):
        """(kept (samples,) bool, z (samples, 12)): the draws of ``samples`` pushes in order (0: dropped)."""
        if not self.cfg.dropout_probability > 0.0:
            return np.ones(samples, dtype=np.bool_), self.rng.standard_normal((samples, 12))
        kept = np.zeros(samples, dtype=np.bool_)
        z = np.zeros((samples, 12))
        for i in range(samples):
            kept[i] = self._draw_kept()
            if kept[i]:
                z[i] = self._draw_noise()
        return kept, z

    def corrupt(self, x: np.ndarray) -> np.ndarray:
        """x (12,) with noise and biases applied."""
        y = np.empty(12)
        corrupt_into(
            np.asarray(x, dtype=float), self._bias, self._sd, self._draw_noise(), y, np.empty((3, 3))
        )
        return y

    def push(self, stamp_ns: int, x: np.ndarray, now_ns: int) -> None:
        """Take a truth sample received at now_ns [ns]; it may be dropped."""
        if not self._draw_kept():
            self.dropped += 1
            return
        self.queue.append((now_ns + int(round(self.cfg.delay_s * 1e9)), stamp_ns, self.corrupt(x)))

    def pop_ready(self, now_ns: int):
        """Samples whose release time has come: list of (stamp_ns, x) in order, keeping their stamps."""
        out = []
        while self.queue and self.queue[0][0] <= now_ns:
            _, stamp, x = self.queue.popleft()
            out.append((stamp, x))
            self.passed += 1
        return out
