"""What ``adaptive_controller`` decides, without ROS: every estimate and target it takes, what becomes
of each, and the wrench and step status of each answer.

The node (``rvd_ros.adaptive_controller``) is the adapter: a lifecycle node with its
subscriptions, lifecycle publishers and services; it hands this object the bytes it takes and
its clock, publishes the wrenches and statuses it is given. The rules, each once:

* an estimate is decoded by the codec, then admitted by :class:`rvd.sim.safety.EstimateAdmission`
  (the guard: finite, frames, fresh, in range, a unit quaternion; then its stamp: the stamp
  answered last again is a repeat, answered with the same wrench; another one with other numbers
  a ``conflict``; an older one ``backwards``);
* it is answered with the target of its own stamp (:class:`rvd.sim.pairing.Pairing`);
* the wrench is ``ctrl.compute`` clipped to the actuator limits (:func:`rvd.sim.safety.saturate`,
  as the in-process loop does); a non-finite output becomes 0 on that axis, is counted, and resets
  the controller.

Every message taken is counted once, in one outcome (D44): ``taken_estimate`` = inactive +
refused + repeated + waiting repeats + new; ``taken_target`` = new + repeated + refused.
"""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from rvd.base.instance import process_instance
from rvd.base.keys import KeyTable, keys
from rvd.base.refusals import Refusals
from rvd.base.throttle import Throttle
from rvd.control.backstepping import DIAG_FIELDS, make_controller
from rvd.dynamics.orbit import KeplerOrbit, TargetState
from rvd.sim.pairing import Pairing
from rvd.sim.safety import EstimateAdmission, StateGuard, saturate, stamp_age_reason
from rvd.wire.codec import WireError, WrenchEncoder, decode_odometry, decode_target, decode_wrench_command
from rvd.wire.fields import relative_state_fields, relative_state_from_fields
from rvd.wire.names import ns_to_seconds

STEP_KEYS = tuple(DIAG_FIELDS) + ("compute_time_s",)
ESTIMATE_REASONS = StateGuard.REASONS + ("malformed", "oversized", "unsupported_encoding", "conflict", "backwards")
TARGET_REASONS = ("malformed", "oversized", "unsupported_encoding", "wrong_frame", "non_finite", "not_an_orbit",
                  "conflict", "backwards", "future")
#: A target further ahead of the node's clock than this is another source's (it would block the real ones).
TARGET_MAX_FUTURE_S = 1.0
#: The step status, right after each wrench (stamp = the answered estimate's; docs/interfaces.md).
STEP_STATUS_KEYS = KeyTable("/rvd/controller/status, step status", keys(
    ("h", "switching function h ∈ [0, 1] of the step (1: robust only, 0: network only); `nan` for `nominal`"),
    ("W_norm", "Frobenius norm of the network weights Ŵ"),
    ("phi_max", "largest RBF activation (0 where the network is not evaluated, h = 1)"),
    ("nn_out_<i>", "network output Ŵᵀ Φ, axis i ([N], [N m]; force then torque, pb)", tuple("012345")),
    ("robust_<i>", "the adaptive compensation applied: (1 − h)(α_an) + h α_r, axis i ([N], [N m], pb)",
     tuple("012345")),
    ("Theta_hat_<i>", "the adaptive bounds Θ̂ (0–5 network channels, 6–11 robust channels)",
     tuple(str(i) for i in range(12))),
    ("compute_time_s", "wall time of ctrl.compute for this step [s]"),
))
assert all(STEP_STATUS_KEYS.covers(k) for k in STEP_KEYS)
#: The counters status (no ``h``): when they change (at most every 0.1 s), every 1 s, with the final answer.
COUNTERS_STATUS_KEYS = KeyTable("/rvd/controller/status, counters status", keys(
    ("answered", "estimates answered (computed)"),
    ("repeated", "repeated stamps answered again (the same wrench, nothing computed)"),
    ("accepted", "estimates that passed the guard"),
    ("taken_estimate", "estimates the node took; = inactive_estimates + refused_total + repeated + "
                       "waiting_repeats + new_estimates"),
    ("new_estimates", "new stamps admitted (answered, or waiting for their target)"),
    ("waiting_repeats", "the same estimate again while it waits for its target"),
    ("inactive_estimates", "estimates taken while inactive (the latest is answered on activation, then "
                           "counted by its outcome)"),
    ("taken_target", "target odometries taken; = new_targets + repeated_targets + rejected_targets"),
    ("new_targets", "targets of a new stamp"),
    ("repeated_targets", "the same target of a stamp again"),
    ("refused_<reason>", "estimates refused, never answered, per reason: the guard's, the bytes', `conflict` (the "
                         "stamp answered last with other numbers), `backwards` (older than it)", ESTIMATE_REASONS),
    ("refused_total", "estimates refused, all reasons"),
    ("missed_estimates", "stamps skipped between two answered ones (never arrived, or refused)"),
    ("unanswered_no_target", "admitted estimates given up because the target of their stamp never came"),
    ("refused_target_<reason>", "target odometries refused, per reason", TARGET_REASONS),
    ("rejected_targets", "target odometries refused, all reasons"),
    ("saturated_steps", "answers clipped on at least one axis to scenario.actuator"),
    ("saturated_fraction", "saturated_steps / answered"),
    ("non_finite_outputs", "answers whose controller output was not finite (those axes sent as 0; the "
                           "controller is then reset)"),
    ("callback_errors", "exceptions caught in a callback (a defect: the node goes on and logs it)"),
    ("intrusions", "publishers outside the run's description seen on loop topics"),
    ("lifecycle_state", "the lifecycle node's state (`active`, `inactive`, ...)"),
    ("instance", "`host:pid` of the node's process (another one after a restart)"),
    ("state_calls", "state-changing calls taken (`~/enable`, `~/reset`, lifecycle transitions), start-up's included"),
    ("last_state_call", "the last of them: what, when (simulated time) and the state after it"),
    ("newest_answered_s", "the newest stamp answered on /rvd/wrench_cmd by any controller [s] (an incoming "
                          "controller answers only newer estimates: no conflict at a hand-over)"),
))
COUNTER_KEYS = tuple(k for k in (("answered", "repeated", "accepted", "taken_estimate", "new_estimates",
                                  "waiting_repeats", "inactive_estimates", "taken_target", "new_targets",
                                  "repeated_targets") + tuple(f"refused_{r}" for r in ESTIMATE_REASONS)
                                 + ("refused_total", "missed_estimates", "unanswered_no_target")
                                 + tuple(f"refused_target_{r}" for r in TARGET_REASONS)
                                 + ("rejected_targets", "saturated_steps", "saturated_fraction",
                                    "non_finite_outputs", "callback_errors", "intrusions", "lifecycle_state",
                                    "instance", "state_calls", "last_state_call", "newest_answered_s")))
assert not COUNTERS_STATUS_KEYS.undocumented(COUNTER_KEYS)


class Answer(NamedTuple):
    """A wrench to publish (CDR bytes), its stamp, and the step status values (None: a repeat)."""
    wrench: bytes
    stamp_ns: int
    step_values: dict | None


class ControllerSession:
    """The adaptive law of one node between two resets, fed with bytes."""

    def __init__(self, cfg, guard_cfg, log, warn_period_s: float = 5.0):
        self.cfg, self._log = cfg, log
        self.ctrl = make_controller(cfg)
        self.admission = EstimateAdmission(guard_cfg)
        self.pairing = Pairing()
        self.limits = cfg.actuator.limits()
        self.mu = float(cfg.orbit.mu_m3ps2)
        self.T_ns = int(round(cfg.timing.control_period_s * 1e9))
        self.K_ns = self.T_ns * cfg.timing.steps
        self.decode_refusals, self.target_refusals = Refusals(), Refusals()
        self.throttle = Throttle(warn_period_s)
        self.answered = self.repeated = self.missed = 0
        self.inactive_estimates = self.waiting_repeats = self.new_estimates = 0
        self.saturated_steps = self.non_finite_outputs = 0
        self._wrench = WrenchEncoder()
        self._last_wrench = b""
        self.calls: list[dict] = []                 # every state-changing call taken (D73)
        self.instance = process_instance()
        self.newest_answered_ns = -1                # the newest stamp anyone answered on /rvd/wrench_cmd

    # --- runs ---------------------------------------------------------------------------------
    def warm_up(self) -> None:
        """Compile the numba kernels (the first answer must not be late); the law starts afresh."""
        orbit = KeplerOrbit.from_config(self.cfg.orbit)
        tgt = TargetState.from_eci(*orbit.eci_state(0.0), orbit.mu)
        ic = self.cfg.initial_state
        x = np.concatenate([ic.r_m, ic.sigma, ic.v_mps, ic.omega_radps]).astype(float)
        x = relative_state_from_fields(*relative_state_fields(x))
        self.ctrl.compute(0.0, x, tgt)
        self.ctrl.compute(self.cfg.timing.control_period_s, x, tgt)
        saturate(np.zeros(6), self.limits)
        self.ctrl.reset()

    def forget_run(self) -> None:
        """A new run of the law (activation): Ŵ = 0, Θ̂ = 0, no stamp answered, nothing waiting."""
        self.ctrl.reset()
        self.admission.reset()
        self._last_wrench = b""
        self.pairing.forget_pending()

    def reset(self) -> None:
        """``~/reset``: a new run of the plant follows (its stamps start again at 0)."""
        self.forget_run()
        self.pairing.reset()
        self.newest_answered_ns = -1

    def call(self, what: str, now_ns: int, state: str) -> dict:
        """A state-changing call taken at ``now_ns`` (the node's clock); the record (logged by the node)."""
        rec = {"call": what, "t_s": now_ns / 1e9, "state": state}
        self.calls.append(rec)
        return rec

    # --- what others answered -------------------------------------------------------------------
    def heard_wrench(self, data) -> None:
        """A wrench on /rvd/wrench_cmd (anyone's): the newest stamp answered."""
        try:
            stamp, _ = decode_wrench_command(data)
        except WireError:
            return
        self.newest_answered_ns = max(self.newest_answered_ns, stamp)

    def answerable_on_activation(self, data) -> bool:
        """The estimate kept while inactive may be answered on activation only if nobody answered its
        stamp (or a newer one) yet: else it would be a second, different wrench for a step another
        controller decided, which the plant takes as a second source (D74)."""
        try:
            stamp, *_ = decode_odometry(data)
        except WireError:
            return True                      # refused by the normal path, counted there
        return stamp > self.newest_answered_ns

    def _warn(self, key: str, text: str, level: str = "warning") -> None:
        line = self.throttle(key, text)
        if line is not None:
            getattr(self._log, level)(line)

    # --- targets --------------------------------------------------------------------------------
    def take_target(self, data, now_ns: int, active: bool) -> list[Answer]:
        """A target's bytes; the answer to the estimate that waited for it (when ``active``)."""
        try:
            stamp, tgt = decode_target(data, self.mu)
        except WireError as exc:
            return self._refuse_target(exc.reason, str(exc))
        if stamp_age_reason(stamp, now_ns, float("inf"), TARGET_MAX_FUTURE_S):
            return self._refuse_target("future", f"target stamped {ns_to_seconds(stamp)} s, ahead of the clock")
        verdict, pair = self.pairing.target(stamp, tuple(tgt.as_array()), tgt)
        if verdict in ("conflict", "backwards"):
            return self._refuse_target(verdict, f"target stamped {ns_to_seconds(stamp)} s: {verdict}")
        return [self._answer(*pair)] if pair is not None and active else []

    def _refuse_target(self, reason: str, text: str) -> list:
        self.target_refusals.count(reason, text)
        self._warn(f"target {reason}", f"target refused ({reason}): {text}")
        return []

    # --- estimates ------------------------------------------------------------------------------
    def inactive(self) -> None:
        """An estimate taken while the node is inactive (kept by the node; counted here)."""
        self.inactive_estimates += 1

    def replayed(self) -> None:
        """The estimate kept while inactive is taken again on activation: its outcome is the answer's."""
        self.inactive_estimates -= 1

    def take_estimate(self, data, now_ns: int) -> list[Answer]:
        """An estimate's bytes taken while active: its answer (possibly a repeat), or none."""
        try:
            stamp, frame, child, v = decode_odometry(data)
        except WireError as exc:
            self.decode_refusals.count(exc.reason)
            self._warn(f"estimate {exc.reason}", f"undecodable estimate refused: {exc}")
            return []
        verdict = self.admission.admit(stamp, frame, child, v, now_ns)
        if verdict == "repeat":
            self.repeated += 1
            return [Answer(self._last_wrench, stamp, None)]
        if verdict != "new":
            self._warn(f"estimate {verdict}", f"estimate t = {ns_to_seconds(stamp)} s refused: {verdict}" + {
                "conflict": " (a second, different estimate of the stamp answered last: a second source?)",
                "backwards": " (older than the last one answered; a new run is announced by ~/reset or a "
                             "lifecycle activation)"}.get(verdict, ""))
            return []
        x = relative_state_from_fields(v[0:3], v[3:7], v[7:10], v[10:13])
        verdict, pair = self.pairing.estimate(stamp, tuple(v), (v, x))
        if verdict == "conflict":
            self.admission.refusals.count("conflict")
            self._warn("estimate conflict", f"a second, different estimate for t = {ns_to_seconds(stamp)} s: refused")
            return []
        if verdict == "waiting_repeat":
            self.waiting_repeats += 1        # the same estimate again, still waiting for its target
            return []
        self.new_estimates += 1
        return [self._answer(*pair)] if pair is not None else []

    def _answer(self, stamp: int, estimate, tgt: TargetState) -> Answer:
        fields, x = estimate
        self.pairing.answered(stamp)         # older waiting ones can no longer be answered in order
        t0 = time.perf_counter()
        u_raw = self.ctrl.compute(ns_to_seconds(stamp), x, tgt)
        dt = time.perf_counter() - t0
        u, saturated = saturate(u_raw, self.limits)     # as the in-process loop does
        if saturated.any():
            self.saturated_steps += 1
        diag = self.ctrl.diag.tolist()
        if not np.isfinite(u_raw).all():
            self.non_finite_outputs += 1
            self._warn("non-finite output", f"non-finite controller output at t = {ns_to_seconds(stamp)} s: those "
                                             "axes set to 0, controller reset", "error")
            self.ctrl.reset()
        data = self._wrench.encode(stamp, u)
        last = self.admission.last_stamp
        if last >= 0:
            gap, rem = divmod(stamp - last, self.T_ns)
            if rem == 0 and gap > 1:
                self.missed += gap - 1
        self.admission.answered(stamp, fields)
        self._last_wrench = data
        self.answered += 1
        values = dict(zip(DIAG_FIELDS, diag))
        if self.ctrl.variant == "nominal":
            values["h"] = float("nan")       # no switching function: h undefined
        values["compute_time_s"] = dt
        return Answer(data, stamp, values)

    def is_final(self, stamp_ns: int) -> bool:
        """The answer to the plant's final state (its counters status goes out with it)."""
        return stamp_ns >= self.K_ns

    # --- counters -------------------------------------------------------------------------------
    def counters(self, node_values: dict) -> dict:
        """The counters status (``node_values``: the node's taken_*, callback errors, intrusions, state)."""
        counts = self.admission.refusals.counts + self.decode_refusals.counts
        refused = {f"refused_{r}": counts.get(r, 0) for r in ESTIMATE_REASONS}
        target = {f"refused_target_{r}": self.target_refusals.counts.get(r, 0) for r in TARGET_REASONS}
        out = {"answered": self.answered, "repeated": self.repeated, "accepted": self.admission.guard.accepted,
               "taken_estimate": node_values.get("taken_estimate", 0), "new_estimates": self.new_estimates,
               "waiting_repeats": self.waiting_repeats, "inactive_estimates": self.inactive_estimates,
               "taken_target": node_values.get("taken_target", 0), "new_targets": self.pairing.new_targets,
               "repeated_targets": self.pairing.repeated_targets, **refused,
               "refused_total": sum(refused.values()), "missed_estimates": self.missed,
               "unanswered_no_target": self.pairing.unanswered_no_target, **target,
               "rejected_targets": sum(target.values()), "saturated_steps": self.saturated_steps,
               "saturated_fraction": self.saturated_steps / self.answered if self.answered else 0.0,
               "non_finite_outputs": self.non_finite_outputs, "callback_errors": node_values["callback_errors"],
               "intrusions": node_values["intrusions"], "lifecycle_state": node_values["lifecycle_state"],
               "instance": self.instance, "state_calls": len(self.calls),
               "last_state_call": (f"{self.calls[-1]['call']} at t = {self.calls[-1]['t_s']:g} s -> "
                                   f"{self.calls[-1]['state']}") if self.calls else "",
               "newest_answered_s": self.newest_answered_ns / 1e9 if self.newest_answered_ns >= 0 else -1.0}
        return {k: out[k] for k in COUNTER_KEYS}

    def mark(self, callback_errors: int, intrusions: int) -> tuple:
        """What changes when something goes wrong (not the answers themselves)."""
        return (self.admission.refusals.total + self.decode_refusals.total, self.target_refusals.total,
                self.pairing.unanswered_no_target, self.missed, self.non_finite_outputs, self.saturated_steps,
                callback_errors, intrusions)

    def summary(self) -> str:
        counts = self.admission.refusals.counts + self.decode_refusals.counts
        refused = {r: n for r, n in sorted(counts.items()) if n}
        return (f"answered {self.answered} estimates ({self.repeated} repeated, refused {sum(refused.values())}"
                f"{' ' + str(refused) if refused else ''}, missed {self.missed}, saturated {self.saturated_steps}, "
                f"non-finite outputs {self.non_finite_outputs}; warnings suppressed "
                f"{sum(self.throttle.suppressed.values())})")
