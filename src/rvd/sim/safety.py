"""Input guards and actuator limits of the controller (what stands between a message and the thrusters).

:class:`StateGuard` decides whether a measured relative state may be used: it must be finite,
in the expected frames, fresh and within physical range. :func:`saturate` clips a wrench to
the per-axis actuator limits of ``scenario.actuator``. Both are ROS-free; the controller node and
the in-process loop use them. The step rules (the stamp window, the watchdog, the command lag)
are :mod:`rvd.sim.stepping`'s.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rvd.params.guard import GuardConfig


class StateGuard:
    """Refuses states that are non-finite, in the wrong frames, stale or out of range; counts why."""

    REASONS = ("non_finite", "wrong_frame", "stale", "future", "out_of_range", "bad_quaternion")

    def __init__(self, cfg: GuardConfig | None = None):
        self.cfg = cfg or GuardConfig()
        self.counts = dict.fromkeys(self.REASONS, 0)
        self.accepted = 0

    def check(self, position, quaternion, linear, angular, stamp_ns: int, now_ns: int | None,
              frame_id: str, child_frame_id: str) -> str | None:
        """None if the state may be used, else the reason (also counted)."""
        reason = self._reason(position, quaternion, linear, angular, stamp_ns, now_ns, frame_id, child_frame_id)
        if reason is None:
            self.accepted += 1
        else:
            self.counts[reason] += 1
        return reason

    def _reason(self, p, q, v, w, stamp_ns, now_ns, frame_id, child_frame_id):
        # plain floats and math: about 10x faster than NumPy for 13 numbers (once per estimate)
        c = self.cfg
        try:
            vals = [float(a) for part in (p, q, v, w) for a in part]
        except (TypeError, ValueError):
            return "non_finite"
        if len(vals) != 13 or not all(math.isfinite(a) for a in vals):
            return "non_finite"
        if frame_id != c.expected_frame_id or child_frame_id != c.expected_child_frame_id:
            return "wrong_frame"
        if now_ns is not None and now_ns > 0:
            reason = stamp_age_reason(stamp_ns, now_ns, c.max_age_s, c.max_age_s)
            if reason:
                return reason
        if abs(math.sqrt(sum(a * a for a in vals[3:7])) - 1.0) > c.quaternion_norm_tol:
            return "bad_quaternion"
        if (math.sqrt(sum(a * a for a in vals[0:3])) > c.max_position_m
                or math.sqrt(sum(a * a for a in vals[7:10])) > c.max_velocity_mps
                or math.sqrt(sum(a * a for a in vals[10:13])) > c.max_rate_radps):
            return "out_of_range"
        return None


def stamp_age_reason(stamp_ns: int, now_ns: int, max_age_s: float, max_future_s: float) -> str | None:
    """``stale`` when a stamp is older than max_age_s against now, ``future`` when ahead by more than max_future_s."""
    age = (now_ns - stamp_ns) * 1e-9
    if age > max_age_s:
        return "stale"
    if age < -max_future_s:
        return "future"
    return None


@njit(cache=True)
def saturate_into(u, limits, out, mask):
    """Clip u (6,) per axis to +-limits (6,) into out; mask[i] True where axis i saturated or non-finite.

    A non-finite input is never passed on: such axes become 0 and count as saturated.
    """
    for i in range(u.shape[0]):
        if not np.isfinite(u[i]):
            out[i] = 0.0
            mask[i] = True
        else:
            out[i] = min(max(u[i], -limits[i]), limits[i])
            mask[i] = abs(u[i]) > limits[i]


def saturate(u: np.ndarray, limits: np.ndarray):
    """Clip u (6,) per axis to +-limits (6,): (u_clipped, mask of saturated axes), :func:`saturate_into`."""
    u = np.asarray(u, float)
    out, mask = np.empty(u.shape), np.empty(u.shape, dtype=np.bool_)
    saturate_into(u, np.asarray(limits, float), out, mask)
    return out, mask


DIVERGED_NON_FINITE, DIVERGED_POSITION, DIVERGED_VELOCITY, DIVERGED_RATE = 1, 2, 3, 4


@njit(cache=True)
def divergence_code(x, limits):
    """0, or why x (12,) diverged: 1 non-finite, 2 |r|, 3 |v|, 4 |omega| beyond limits (3,) [m, m/s, rad/s].

    Written so that a non-finite value can only fail (a NaN is a failure, never "small").
    """
    for i in range(12):
        if not np.isfinite(x[i]):
            return DIVERGED_NON_FINITE
    for code, i in ((DIVERGED_POSITION, 0), (DIVERGED_VELOCITY, 6), (DIVERGED_RATE, 9)):
        n = np.sqrt(x[i] * x[i] + x[i + 1] * x[i + 1] + x[i + 2] * x[i + 2])
        if not n <= limits[code - 2]:
            return code
    return 0


def divergence_limits(cfg) -> np.ndarray:
    """[max |r| m, max |v| m/s, max |omega| rad/s] of a :class:`rvd.params.scenario.DivergenceConfig`."""
    return np.array([cfg.max_position_m, cfg.max_velocity_mps, cfg.max_rate_radps], dtype=float)


def divergence_reason(x, cfg) -> str | None:
    """Why the relative state x (12,) counts as diverged, or None: non-finite, or beyond ``cfg`` limits.

    ``cfg`` is a :class:`rvd.params.scenario.DivergenceConfig`; the rule is :func:`divergence_code`.
    """
    x = np.asarray(x, float)
    code = divergence_code(x, divergence_limits(cfg))
    if code == 0:
        return None
    if code == DIVERGED_NON_FINITE:
        return "non-finite state"
    i = {DIVERGED_POSITION: 0, DIVERGED_VELOCITY: 6, DIVERGED_RATE: 9}[code]
    n = float(np.sqrt(x[i : i + 3] @ x[i : i + 3]))
    name, unit, lim = {
        DIVERGED_POSITION: ("|r|", "m", cfg.max_position_m),
        DIVERGED_VELOCITY: ("|v|", "m/s", cfg.max_velocity_mps),
        DIVERGED_RATE: ("|omega|", "rad/s", cfg.max_rate_radps),
    }[code]
    return f"{name} = {n:.3g} {unit} > {lim:g} {unit}"


class EstimateAdmission:
    """The controller's rules for each estimate, before it computes (ROS-free; the node and the offline re-run).

    First :class:`StateGuard` (finite, frames, fresh against ``now_ns``, in range, a unit
    quaternion), then the stamps: the stamp answered last, with the same numbers, is a repeat
    (the plant repeats a step: answer it again, compute nothing); with other numbers it is a
    ``conflict``; an older stamp is ``backwards`` (both evidence of a second source, refused).
    :meth:`admit` returns ``"new"``, ``"repeat"`` or the refusal reason (counted in
    :attr:`refusals`); :meth:`answered` records the stamp answered; :meth:`reset` is a new run.
    """

    def __init__(self, cfg: GuardConfig | None = None):
        from rvd.base.refusals import Refusals
        self.guard = StateGuard(cfg)
        self.refusals = Refusals()
        self.reset()

    def reset(self) -> None:
        self.last_stamp = -1
        self.last_fields = None

    def admit(self, stamp_ns: int, frame_id: str, child_frame_id: str, fields, now_ns: int | None) -> str:
        """``fields``: the 13 numbers (position, quaternion xyzw, linear, angular)."""
        reason = self.guard.check(fields[0:3], fields[3:7], fields[7:10], fields[10:13], stamp_ns, now_ns,
                                  frame_id, child_frame_id)
        if reason is None:
            if stamp_ns == self.last_stamp:
                if tuple(fields) == self.last_fields:
                    return "repeat"
                reason = "conflict"
            elif stamp_ns < self.last_stamp:
                reason = "backwards"
            else:
                return "new"
        self.refusals.count(reason)
        return reason

    def answered(self, stamp_ns: int, fields) -> None:
        self.last_stamp, self.last_fields = int(stamp_ns), tuple(fields)
