"""Input guards and actuator limits of the controller (what stands between a message and the thrusters).

:class:`StateGuard` decides whether a measured relative state may be used: it must be finite,
in the expected frames, fresh and within physical range. :func:`saturate` clips a wrench to
the per-axis actuator limits of ``scenario.actuator``. Both are ROS-free; the controller node and the in-process loop use them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class GuardConfig:
    """Acceptance limits for a measured relative state (pb components, SI units)."""
    max_age_s: float = 0.5               # older than this (against the node's clock) is stale
    max_position_m: float = 1.0e4
    max_velocity_mps: float = 100.0
    max_rate_radps: float = 5.0
    quaternion_norm_tol: float = 1.0e-3  # |q| must be 1 within this
    expected_frame_id: str = "target_lvlh"
    expected_child_frame_id: str = "pursuer_body"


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
        c = self.cfg
        vals = np.concatenate([np.asarray(p, float), np.asarray(q, float), np.asarray(v, float), np.asarray(w, float)])
        if not np.all(np.isfinite(vals)):
            return "non_finite"
        if frame_id != c.expected_frame_id or child_frame_id != c.expected_child_frame_id:
            return "wrong_frame"
        if now_ns is not None and now_ns > 0:
            age = (now_ns - stamp_ns) * 1e-9
            if age > c.max_age_s:
                return "stale"
            if age < -c.max_age_s:
                return "future"
        if abs(np.linalg.norm(vals[3:7]) - 1.0) > c.quaternion_norm_tol:
            return "bad_quaternion"
        if (np.linalg.norm(vals[0:3]) > c.max_position_m or np.linalg.norm(vals[7:10]) > c.max_velocity_mps
                or np.linalg.norm(vals[10:13]) > c.max_rate_radps):
            return "out_of_range"
        return None


def saturate(u: np.ndarray, limits: np.ndarray):
    """Clip u (6,) per axis to +-limits (6,); returns (u_clipped, mask of saturated axes).

    A non-finite input is never passed on: such axes become 0 and count as saturated.
    """
    u = np.asarray(u, float)
    bad = ~np.isfinite(u)
    out = np.clip(np.where(bad, 0.0, u), -limits, limits)
    return out, bad | (np.abs(u) > limits)
