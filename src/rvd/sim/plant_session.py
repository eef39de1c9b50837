"""What ``plant_sim`` decides, without ROS: the run's phases, the bytes of each step, every message
it takes and what becomes of it, its timers' decisions, its status, progress, summary and results.

The node (``rvd_ros.plant_sim``) is the adapter: publishers, subscriptions, timers, the graph
guard, the rclpy logger. It hands this object the bytes it takes and the wall time, publishes
the bytes it is given, and asks it what its timers must do. docs/plant.md describes the
behaviour (phases, stepping, watchdog, lag, results).

Every message taken is counted once, in one outcome (``taken_<input>`` on the statuses is the
node's count of what reached its callbacks; the outcomes are counted here, D44).
"""
from __future__ import annotations

import json
import math
import time
from typing import Protocol

import numpy as np

from rvd.base import exitcodes
from rvd.base.keys import KeyTable, keys
from rvd.base.throttle import Throttle
from rvd.sim import progress_record
from rvd.sim.arbiter import ARBITER_KEYS, Verdict
from rvd.sim.plant_phases import Event, Phase, PlantPhases
from rvd.sim.plant_run import PlantRun, write_results
from rvd.sim.provenance import Provenance, intrusion_values
from rvd.sim.realtime_stats import LoopStats
from rvd.wire.codec import (RelativeStateEncoder, TargetEncoder, WireError, decode_diagnostic, decode_wrench_command,
                            encode_clock)
from rvd.wire.names import ns_to_seconds, seconds_to_ns

HANDSHAKE_PERIOD_S = 0.5    # step 0 again while the handshake waits
PROGRESS_PERIOD_S = 2.0     # wall time between progress records (what the launcher's display shows)
STATUS_WAIT_S = 1.0         # at the end: how long to wait for the controller's last statuses
STARTUP_TICK_S = 0.02       # the start-up timer: it sees the endpoints matched (0.05 s: 25 ms a run)
ENDING_TICK_S = 0.02
WARN_PERIOD_S = 5.0         # one warning of a kind every 5 s; the next says how many were suppressed
OK, WARN, ERROR = 0, 1, 2   # diagnostic levels

_STATUS_REASONS = ("malformed", "oversized", "unsupported_encoding", "bad_value", "out_of_range", "off_grid",
                   "future", "conflict")
_SESSION_COUNTERS = keys(
    ("handshake_publishes", "publishes of step 0 while the plant waited for its wrench"),
    ("retransmissions", "lockstep: steps published again while their wrench was late"),
    ("commands_outside_run", "wrenches taken before the handshake or after the end (not applied)"),
    ("controller_counter_statuses", "counters statuses of the controller taken (/rvd/controller/status without h)"),
    ("estimator_statuses", "statuses of the estimator taken"),
)
_NODE_KEYS = keys(
    ("taken_<input>", "messages the node took on an input; = the sum of that input's outcomes (D44)",
     ("wrench", "controller_status", "estimator_status")),
    ("callback_errors", "exceptions caught in a callback (a defect: the node goes on and logs it)"),
)
_REFUSED_STATUS = keys(
    ("refused_status_<reason>", "controller and estimator statuses refused, per reason", _STATUS_REASONS),
    ("refused_status_total", "statuses refused, all reasons"),
)
_REALTIME = keys(
    ("period_nominal_s", "realtime: T / speed_factor [s]"),
    ("period_last_s", "realtime: the last measured tick interval [s]"),
    ("jitter_rms_s", "realtime: tick interval minus the nominal period, RMS over the run [s]"),
    ("jitter_max_s", "realtime: ... its largest absolute value over the run [s]"),
    ("jitter_max_window_s", "realtime: ... its largest absolute value since the previous status [s]"),
    ("overruns", "realtime: timer slots missed (a tick 1.5 periods or more after the previous one)"),
    ("tick_compute_mean_s", "realtime: mean time spent in a tick (integration and publishing) [s]"),
    ("tick_compute_max_s", "realtime: longest time spent in a tick [s]"),
    ("behind_s", "realtime: how far simulated time (scaled) lags the wall clock since the start [s]"),
)
#: The keys of /rvd/plant/status (docs/interfaces.md, generated from this table).
PLANT_STATUS_KEYS = KeyTable("/rvd/plant/status", keys(
    ("mode", "`lockstep` or `realtime`"),
    ("phase", "the run's phase (docs/plant.md)", tuple(p.value for p in Phase)),
    ("step", "the current step k"),
    ("t_s", "t_k of the current step [s]"),
    ("waiting_for", "discovery: what the plant still waits for (matched subscribers and publishers)"),
    ("end_reason", "once the run is over (`ending`): why, as in the results (a controller may watch for it)"),
) + ARBITER_KEYS + _SESSION_COUNTERS + _REFUSED_STATUS + keys(
    ("intrusions", "publishers outside the run's description seen on loop topics"),
    ("intruders", "who, and on which topic"),
    ("commanded_by", "the node that commanded the latest step someone commanded (docs/authority.md)"),
    ("handovers", "changes of commander so far"),
    ("run_nodes", "the nodes of the run's roles (plant, estimator, controllers once known, recorder), "
                  "comma-separated: what `bench nodes` waits to see in the graph"),
    ("altered", "why the run is no plain success so far (hand-overs, state-changing calls); absent if none"),
) + _NODE_KEYS + _REALTIME)
#: The keys of the plant's results file (docs/plant.md, generated from this table).
RESULTS_KEYS = KeyTable("plant_results.npz", keys(
    ("t", "(n+1,) t_k [s] (= k T_ns / 1e9)"),
    ("x", "(n+1, 12) the plant's relative state at t_k: [r (pb), σ, v (pb), ω (pb)]"),
    ("u", "(n, 6) wrench applied over [t_k, t_k+1) (after the actuators' limits): [f, τ] in pb"),
    ("h", "(n,) switching value from the controller's step status of stamp t_k (NaN where none)"),
    ("compute_time_s", "(n,) the controller's compute time from its step status (NaN where none)"),
    ("cycle_s", "(n,) wall time from publishing truth t_k to receiving its own wrench [s] (negative where none)"),
    ("command_state", "(n,) rvd.sim.arbiter.StepState: 1 answered; 2 held (lockstep timeout or realtime late); "
                      "3 zero, no answer possible yet (command lag); 4 zero by the watchdog"),
    ("command_received", "(n,) 1 if a wrench was taken during the step (what the watchdog counts)"),
    ("period_s", "(n,) realtime: wall interval of the timer tick that ended the step [s] (NaN in lockstep)"),
    ("steps", "n, the steps done"),
    ("steps_planned", "K"),
    ("complete", "all K steps done"),
    ("end_reason", "why it ended",
     ("completed", "diverged", "intrusion", "no controller", "controller lost", "interrupted")),
    ("last_answered_step", "the last step whose wrench was taken (-1: none)"),
    ("diverged", "the divergence reason (empty if none)"),
    ("diverged_at_s", "its time (NaN if none)"),
    ("timeout_policy", "`hold_last` or `zero`"),
    ("control_period_s", "T [s]"),
    ("mode", "`lockstep` or `realtime`"),
    ("speed_factor", "realtime: simulated seconds per wall second"),
    ("lockstep_timeout_s", "the lockstep timeout [s]"),
    ("loop_wall_s", "wall time from the first wrench to the last step [s]"),
    ("statuses_received", "controller step statuses taken (one per stamp)"),
    ("statuses_repeated", "the same step status of a stamp again"),
    ("intrusions_json", "the graph guard's findings (node, topic, gid, type, time, why, looks before)"),
    ("peers_json", "every counter the estimator and the controller last reported"),
    ("warnings_suppressed", "throttled warnings not printed (each kind at most every 5 s)"),
    ("scenario_yaml", "the scenario (ScenarioConfig.to_yaml())"),
    ("overruns", "realtime: timer slots missed"),
    ("jitter_rms_s", "realtime: period jitter RMS [s]"),
    ("jitter_max_s", "realtime: largest period jitter [s]"),
    ("tick_compute_max_s", "realtime: longest tick [s]"),
    ("commanded_by", "(n,) the node that commanded each step: its index in controllers_json (-1 unknown, -2 "
                     "none: no wrench taken; D70)"),
    ("commanded_by_source", "(n,) how it was learnt: 1 its step status of that stamp, 2 the graph, 0 unknown"),
    ("controllers_json", "every node that commanded steps: its steps, share, first and last step"),
    ("handovers_json", "each change of commander: step, time, from, to"),
    ("state_calls_json", "state-changing calls the controllers and the estimator reported while the loop ran"),
    ("lifecycle_json", "the controllers' lifecycle transitions heard while the loop ran (`late`: start-up, D89)"),
    ("peers_by_node_json", "every counter each controller and the estimator last reported, by node"),
    ("altered_json", "why the run is no plain success (exit 6): hand-overs, calls, transitions; [] if none"),
    ("other_source_statuses", "a second node's step status for a stamp another had answered"),
    ("disputed_from_step", "the first step two different wrenches answered (a second source): from it on no "
                           "step is credited to anyone (-1: none)"),
) + ARBITER_KEYS + _SESSION_COUNTERS + _REFUSED_STATUS + _NODE_KEYS)


class Log(Protocol):
    def info(self, text: str) -> None: ...
    def warning(self, text: str) -> None: ...
    def error(self, text: str) -> None: ...


class PlantSession:
    """One run of the plant as the node runs it. ``p``: the node's checked parameters."""

    def __init__(self, cfg, p: dict, log: Log, clock=time.monotonic, perf_ns=time.perf_counter_ns,
                 wrench_publishers=lambda: []):
        self.cfg, self.p, self._log = cfg, p, log
        self._wrench_publishers = wrench_publishers      # node names publishing /rvd/wrench_cmd (the graph)
        self._clock, self._perf_ns = clock, perf_ns
        self.mode = p["mode"]
        self.timeout_ns = seconds_to_ns(p["lockstep_timeout_s"])
        self.retransmit_ns = seconds_to_ns(p["retransmit_period_s"])
        self.lost_ns = seconds_to_ns(p["controller_lost_s"])
        self._t_command_ns = perf_ns()          # the last wrench taken (the start counts as one)
        self.last_answered_step = -1
        self.speed_factor = p["speed_factor"]
        self.run = PlantRun(cfg, mode=self.mode, command_lag_s=p["command_lag_s"],
                            timeout_policy=p["timeout_policy"], watchdog_periods=p["watchdog_periods"])
        self.arbiter, self.plant = self.run.arbiter, self.run.plant
        self.T, self.T_ns, self.K = self.run.T, self.run.T_ns, self.run.K
        self.phases = PlantPhases()
        self.provenance = Provenance(self.K, self.T_ns)
        self.stats = LoopStats(self.T / self.speed_factor)
        self.throttle = Throttle(WARN_PERIOD_S)
        # every message taken is counted once: taken_<input> (the node) = the sum of its outcomes
        self.counters = dict(handshake_publishes=0, retransmissions=0, commands_outside_run=0,
                             controller_counter_statuses=0, estimator_statuses=0)
        self.peers: dict[str, dict] = {}       # the latest counters of the estimator and the controller
        self.end_reason, self.code = "", exitcodes.OK
        self.intrusions: list[dict] = []       # the graph guard's, as the node hands them over
        self._sent_ns = 0                      # first publish of the current step (perf counter)
        self._step_bytes: tuple = ()
        self._retries = 0
        self._truth, self._target = RelativeStateEncoder(), TargetEncoder()
        now = clock()
        self.t_start, self.t_run, self.t_end = now, None, None
        self._t_handshake = 0.0
        self._next_progress = now + PROGRESS_PERIOD_S

    # --- state ------------------------------------------------------------------------------
    @property
    def k(self) -> int:
        return self.run.k

    @property
    def phase(self) -> Phase:
        return self.phases.phase

    def _warn(self, key: str, text: str, level: str = "warning") -> None:
        line = self.throttle(key, text)
        if line is not None:
            getattr(self._log, level)(line)

    # --- the bytes of a step ----------------------------------------------------------------------
    def new_step(self) -> tuple[bytes, bytes, bytes]:
        """/clock, target and truth of the current step k, stamped t_k (kept for a retransmission)."""
        ns = self.k * self.T_ns
        self._step_bytes = (encode_clock(ns), self._target.encode(ns, *self.plant.target_eci()),
                            self._truth.encode(ns, self.plant.x))
        self._retries = 0
        return self._step_bytes

    def step_bytes(self) -> tuple[bytes, bytes, bytes]:
        return self._step_bytes

    def truth_sent(self) -> None:
        """The truth of the step went out for the first time: the cycle time runs from here."""
        self._sent_ns = self._perf_ns()

    # --- start-up ---------------------------------------------------------------------------------
    def startup_tick(self, waiting: list[str]) -> list[str]:
        """The start-up timer (``waiting``: what the graph still lacks): what to do, in order:
        ``fast_forward`` (the lag steps), ``handshake`` (publish step k again), ``stop`` (the
        statuses are drained: write the results)."""
        now = self._clock()
        actions = []
        if self.phase is Phase.DISCOVERY and not waiting:
            self.phases.fire(Event.MATCHED)
            self._log.info(f"endpoints matched after {now - self.t_start:.2f} s")
            if self.arbiter.lag:
                actions.append("fast_forward")
        if self.phase is Phase.HANDSHAKE and now - self._t_handshake >= HANDSHAKE_PERIOD_S:
            self._t_handshake = now
            self.counters["handshake_publishes"] += 1
            actions.append("handshake")
        if self.phases.starting and now - self.t_start > self.p["startup_timeout_s"]:
            why = "; ".join(waiting) or "the wrench stamped 0"
            self._log.error(f"startup_timeout_s = {self.p['startup_timeout_s']} s passed in phase "
                            f"{self.phase.value}, waiting for {why}: is a controller running on this ROS_DOMAIN_ID?")
            self.end("no controller", exitcodes.NO_CONTROLLER)
            return []
        if self.phase is Phase.ENDING and (now - self.t_end > STATUS_WAIT_S or self.run.statuses_complete()):
            self.phases.fire(Event.DRAINED)
            actions.append("stop")
        return actions

    def lag_fill(self) -> bool:
        """One of the first D steps (the command lag): the zero wrench at once; False once it diverged."""
        self.advance(self.arbiter.lag_fill(self.k))
        return self.phase is Phase.HANDSHAKE

    def lag_filled(self) -> None:
        self._log.info(f"command lag {self.arbiter.lag} steps: steps 0..{self.arbiter.lag - 1} zero wrench; "
                       f"waiting for the answer to t = 0 at step {self.k}")

    def _start_running(self) -> None:
        self.phases.fire(Event.ANSWERED)
        self._t_command_ns = self._perf_ns()
        self.t_run = self._clock()
        self._log.info(f"loop closed after {self.t_run - self.t_start:.2f} s "
                       f"({self.counters['handshake_publishes']} publishes of step 0)")
        if self.mode == "realtime":
            self.stats.start(self._perf_ns())

    def timer_period_s(self) -> float:
        """The period of the running loop's timer: lockstep's watch of a late step, realtime's tick."""
        if self.mode == "lockstep":
            return max(min(self.timeout_ns, self.retransmit_ns or self.timeout_ns) / 4e9, 1e-3)
        return self.T / self.speed_factor

    # --- what the node takes ------------------------------------------------------------------------
    def take_wrench(self, data, t_recv_ns: int) -> tuple[bool, bool]:
        """A wrench's bytes taken at ``t_recv_ns`` (perf counter): (the handshake was answered and
        the loop runs now, the step was decided and the node publishes the next)."""
        if not self.phases.takes_commands:
            self.counters["commands_outside_run"] += 1      # before the start, or the final answer
            return False, False
        try:
            stamp, u = decode_wrench_command(data)
        except WireError as exc:
            self.arbiter.refusals.count(exc.reason)
            self._warn(f"wrench {exc.reason}", f"wrench refused ({exc.reason}): {exc}")
            return False, False
        k = self.k
        late = self.arbiter.counters["late_taken_commands"]
        verdict = self.arbiter.offer(k, stamp, u)
        if verdict is Verdict.REPEAT:
            return False, False                              # the answer to a repeated step: counted, benign
        if verdict is Verdict.REFUSED:
            reason, text = self.arbiter.last_reason, f"wrench stamped {ns_to_seconds(stamp)} s at step {k}"
            if reason == "conflict":
                self._warn("wrench conflict", f"{text}: a second, different wrench for a stamp already taken "
                                              "(a second source of /rvd/wrench_cmd; refused)", "error")
                self._second_source(stamp)
            else:
                self._warn(f"wrench {reason}", f"wrench refused ({reason}): {text}")
            return False, False
        if self.arbiter.is_own(k, stamp) and self.run.cycle_ns[k] < 0:
            self.run.cycle_ns[k] = t_recv_ns - self._sent_ns
        started = self.phase is Phase.HANDSHAKE
        if started:
            self._start_running()
        self._t_command_ns, self.last_answered_step = t_recv_ns, k
        self.provenance.decided(k, self._wrench_publishers())
        if verdict is Verdict.APPLY:
            self.advance(self.arbiter.wrench(k))
            return started, True
        if self.arbiter.counters["late_taken_commands"] > late:
            self._warn("late", f"wrench stamped {ns_to_seconds(stamp)} s arrived after its step ended (step {k}): "
                               "held from now on (late_taken_commands)")
        return started, False

    def take_controller_status(self, data) -> None:
        """A controller's step status (h and compute time of a stamp) or its counters status."""
        try:
            stamp, name, values = decode_diagnostic(data)
        except WireError as exc:
            self.run.status_refusals.count(exc.reason)
            self._warn(f"status {exc.reason}", f"controller status refused: {exc}")
            return
        if "h" not in values:
            self.counters["controller_counter_statuses"] += 1
            self.peers["controller"] = dict(values)
            self.provenance.counters(name, values, self.k, self.k * self.T_ns / 1e9, self._running())
            return
        reason = self.run.take_status(stamp, values)
        if reason is None:
            self.provenance.step_status(stamp, name)
        if reason in ("bad_value", "conflict"):
            self._warn(f"status {reason}", f"controller status of t = {ns_to_seconds(stamp)} s refused ({reason}): "
                                           f"h = {values['h']!r}")

    def take_estimator_status(self, data) -> None:
        try:
            _, name, values = decode_diagnostic(data)
        except WireError as exc:
            self.run.status_refusals.count(exc.reason)
            return
        self.counters["estimator_statuses"] += 1
        self.peers["estimator"] = dict(values)
        self.provenance.counters(name, values, self.k, self.k * self.T_ns / 1e9, self._running())

    def transition(self, node: str, start: str, goal: str) -> None:
        """A lifecycle transition event of a controller (its ``~/transition_event``)."""
        self.provenance.transition(node, start, goal, self.k, self.k * self.T_ns / 1e9, self._running())

    def _running(self) -> bool:
        return self.phase is Phase.RUNNING

    def controller_silent(self, quiet_s: float = 0.5) -> bool:
        """No wrench taken for ``quiet_s`` of wall time, or steps ended without one: a restarted
        controller is plausible (the graph guard's grace for two publishers of its name)."""
        return (self.arbiter.watchdog.streak > 0 or not self._running()
                or self._perf_ns() - self._t_command_ns > quiet_s * 1e9)

    def _second_source(self, stamp: int) -> None:
        """Two different wrenches for one stamp: a second source, an intrusion at once (D71); from
        that step on no step status can say who commanded (D70)."""
        self.provenance.dispute(stamp // self.T_ns)
        policy = self.p.get("graph_guard.policy", "stop")
        if policy == "off" or any(i.get("why", "").startswith("conflicting wrenches") for i in self.intrusions):
            return
        shown = ", ".join(n or "a node of no known name yet" for n in self._wrench_publishers()) or "no publisher yet"
        self.intruded({"topic": "/rvd/wrench_cmd", "node": "unknown (two sources)", "gid": "",
                       "type": "geometry_msgs/msg/WrenchStamped", "t_s": self.k * self.T_ns / 1e9,
                       "why": f"conflicting wrenches for the stamp t = {ns_to_seconds(stamp)} s: two sources "
                              f"(the graph's last look shows {shown})",
                       "looks_before": 0}, policy)

    # --- the running loop's timers --------------------------------------------------------------
    def lockstep_tick(self) -> str | None:
        """lockstep: ``retransmit`` the late step, or ``advance`` after the timeout policy decided it."""
        if self.phase is not Phase.RUNNING:
            return None
        now = self._perf_ns()
        waited = now - self._sent_ns
        if now - self._t_command_ns >= self.lost_ns:
            since = self.last_answered_step
            self._log.error(f"no wrench taken for {self.lost_ns / 1e9:g} s (controller_lost_s), since step "
                            f"{since if since >= 0 else 'none'}: controller lost; the run ends at step {self.k}")
            self.end("controller lost", exitcodes.NO_CONTROLLER)
            return "ended"
        if waited >= self.timeout_ns:
            zero = self.arbiter.watchdog.would_zero()
            self._warn("timeout", f"no wrench for t = {self.k * self.T:.3f} s within {self.timeout_ns / 1e9} s: "
                                  f"{'watchdog, zero wrench' if zero else self.arbiter.policy}")
            self.advance(self.arbiter.timeout(self.k))
            return "advance"
        if self.retransmit_ns and waited >= self.retransmit_ns * (self._retries + 1):
            self._retries += 1
            self.counters["retransmissions"] += 1
            return "retransmit"
        return None

    def realtime_tick(self) -> str | None:
        """realtime: the end of step k on the wall clock; the latest wrench is held over it."""
        if self.phase is not Phase.RUNNING:
            return None
        now = self._perf_ns()
        self.run.period_s[self.k] = self.stats.tick(now)
        self.advance(self.arbiter.tick(self.k))
        self.stats.done((self._perf_ns() - now) / 1e9)
        return "advance"

    # --- stepping and the end -----------------------------------------------------------------------
    def advance(self, u: np.ndarray) -> None:
        """Integrate [t_k, t_k+1) holding u (already clipped by the arbiter); the run may end here."""
        why = self.run.advance(u)
        if why:
            self._log.error(f"DIVERGED at t = {self.k * self.T:g} s: {why}; the run ends here")
            self.end("diverged", exitcodes.DIVERGED)
        elif self.k >= self.K:
            self.end("completed", exitcodes.OK)

    def publishable(self) -> bool:
        """The state may be shown (an exploding state is; a NaN never)."""
        return bool(np.isfinite(self.plant.x).all())

    def intruded(self, intrusion: dict, policy: str) -> bool:
        """The graph guard named an intruder; True when the run ends for it (policy ``stop``)."""
        self.intrusions.append(intrusion)
        if policy == "stop" and not self.phases.over:
            self._log.error(f"graph_guard.policy stop: the zero wrench from now on and the run ends at "
                            f"t = {self.k * self.T:g} s")
            self.end("intrusion", exitcodes.INTRUDED)
            return True
        return False

    def end(self, reason: str, code: int) -> None:
        """The run is over: drain the statuses (the node switches its timer to ENDING_TICK_S)."""
        if self.phases.over:
            return
        self.end_reason, self.code = reason, code
        self.t_end = self._clock()
        self.phases.fire(Event.END)
        self._next_progress = 0.0

    def interrupted(self) -> bool:
        """SIGINT or SIGTERM: True when there are results of steps to write."""
        if self.phase is Phase.ENDED:
            return False
        self.phases.fire(Event.INTERRUPTED)
        return self.t_run is not None

    def exit_code(self) -> int:
        if self.code != exitcodes.OK:
            return self.code
        if self.intrusions:
            return exitcodes.INTRUDED
        return exitcodes.ALTERED if self.altered() else exitcodes.OK

    def commanders(self):
        return self.provenance.commanders(self.k, self.arbiter.received[:self.k].astype(bool))

    def altered(self) -> list[str]:
        """Why the run is no plain success (hand-overs, state-changing calls while it ran), or []."""
        return self.provenance.altered(self.commanders()[0])

    # --- status, progress, summary, results -------------------------------------------------------
    def refused_total(self) -> int:
        return self.arbiter.refusals.total + self.run.status_refusals.total

    def status(self, waiting: list[str], guard_values: dict, node_values: dict) -> tuple[int, str, dict]:
        """(level, message, values) of /rvd/plant/status (keys: docs/interfaces.md)."""
        wd = self.arbiter.watchdog
        values = {"mode": self.mode, "phase": self.phase.value, "step": self.k, "t_s": self.k * self.T_ns / 1e9}
        if self.phase is Phase.DISCOVERY:
            values["waiting_for"] = "; ".join(waiting)
        if self.phases.over:
            values["end_reason"] = self.end_reason
        values.update(self.arbiter.values())
        values.update(self.counters)
        values.update(self.run.status_refusals.values("refused_status_"))
        values.update(guard_values)
        if self.intrusions:      # the run's own list: the guard's findings and a second source's (D71)
            values.update(intrusion_values((i["node"], i["topic"]) for i in self.intrusions))
        values.update(self.provenance.status_values(self.k, self.arbiter.received[:self.k].astype(bool)))
        values.update(node_values)
        if self.mode == "realtime":
            values.update(self.stats.values(self._perf_ns()))
        if self.intrusions:
            i = self.intrusions[0]
            gid = f" (gid {i['gid'][:16]}…)" if i.get("gid") else ""
            return ERROR, f"intruded: {i['node']}{gid} on {i['topic']}: {i['why']}", values
        if self.run.diverged:
            return ERROR, f"diverged: {self.run.diverged}", values
        if wd.active:
            return WARN, f"watchdog: zero wrench (no command for {wd.streak} periods)", values
        if self.phases.starting:
            return OK, f"{self.phase.value}: waiting for {values.get('waiting_for') or 'the wrench stamped 0'}", values
        return OK, f"{self.mode}: step {self.k} of {self.K}", values

    def progress(self) -> str | None:
        """The progress record's log line, every PROGRESS_PERIOD_S of wall time (and once at the end)."""
        now = self._clock()
        if now < self._next_progress:
            return None
        self._next_progress = now + PROGRESS_PERIOD_S if not self.phases.over else math.inf
        a = self.arbiter
        return progress_record.line({
            "phase": self.phase.value, "t_s": self.k * self.T_ns / 1e9, "duration_s": self.K * self.T_ns / 1e9,
            "wall_s": now - (self.t_run or now), "timeouts": a.counters["timeouts"],
            "watchdog_trips": a.watchdog.trips, "watchdog_active": a.watchdog.active,
            "refused": self.refused_total(), "intrusions": len(self.intrusions)})

    def summary(self) -> str | None:
        """The run's closing line for the log (None when the loop never ran)."""
        if self.t_run is None:
            return None
        wall = (self.t_end or self._clock()) - self.t_run
        a = self.arbiter
        cyc = self.run.cycle_ns[self.run.cycle_ns >= 0] / 1e6
        sim = self.k * self.T
        suppressed = sum(self.throttle.suppressed.values())
        return (f"{self.end_reason}: {self.k} of {self.K} steps ({sim:.1f} s) in {wall:.2f} s wall "
                f"({sim / wall if wall > 0 else float('nan'):.1f}x real time); cycle median "
                f"{np.median(cyc) if cyc.size else float('nan'):.2f} ms; timeouts {a.counters['timeouts']}, "
                f"retransmissions {self.counters['retransmissions']}, wrenches refused {a.refusals.summary()}; "
                f"watchdog {a.watchdog.trips} trips, {a.watchdog.zero_steps} zero steps; overruns "
                f"{self.stats.overruns}; warnings suppressed {suppressed}"
                + (f" {dict(self.throttle.suppressed)}" if suppressed else ""))

    def results(self, node_values: dict) -> dict:
        """The results file: :meth:`rvd.sim.plant_run.PlantRun.results` and the node's time discipline,
        realtime statistics, the end, intrusions, the peers' counters (``node_values``: what the node
        counts itself, e.g. ``taken_<input>`` and ``callback_errors``)."""
        wall = (self.t_end or self._clock()) - self.t_run if self.t_run else float("nan")
        out = self.run.results()
        out.update(self.provenance.results(self.k, self.arbiter.received[:self.k].astype(bool)))
        out.update(overruns=self.stats.overruns, jitter_rms_s=self.stats.jitter_rms_s,
                   jitter_max_s=self.stats.jitter_max_s, tick_compute_max_s=self.stats.compute_max_s,
                   mode=self.mode, speed_factor=self.speed_factor, lockstep_timeout_s=self.timeout_ns / 1e9,
                   loop_wall_s=wall, end_reason=self.end_reason or "interrupted",
                   intrusions_json=json.dumps(self.intrusions), peers_json=json.dumps(self.peers),
                   warnings_suppressed=sum(self.throttle.suppressed.values()),
                   last_answered_step=self.last_answered_step, **self.counters, **node_values)
        return out

    def write_results(self, node_values: dict) -> None:
        """results_path, or (that disk refuses) the fallback directory; the log says where."""
        target = self.p["results_path"]
        if not target:
            return
        path, errors = write_results(self.results(node_values), target, self.p["results_fallback_dir"] or None)
        for e in errors:
            self._log.error(e)
        if path is None:
            self._log.error("the results could not be written anywhere")
            return
        self._log.info(f"results written to {path}")
        if errors:
            self._log.warning(f"the results are in {path}, not in {target}")
