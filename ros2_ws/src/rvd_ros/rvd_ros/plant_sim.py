"""Node ``plant_sim``: the true plant (rvd.dynamics.plant.Plant), the clock, and the loop's time
discipline.

For each control step k (t_k = k T, integer nanoseconds) it publishes ``/clock``,
``/rvd/target/odom`` and ``/rvd/relative/truth`` stamped t_k, then integrates [t_k, t_k+1)
with ``plant.step(u, T)`` holding the wrench u that :class:`rvd.sim.arbiter.CommandArbiter` decides
(the command rules: stamp window and lag, duplicates and conflicts, stale, future and late
stamps, timeout policy and watchdog, actuator limits — docs/interfaces.md, "Time and stepping"):

* ``lockstep``: the wrench stamped t_k (with a command lag: in [t_k − lag, t_k]). While it is
  late the step is published again every ``retransmit_period_s`` (a lost message costs a retry);
  after ``lockstep_timeout_s`` the timeout policy applies.
* ``realtime``: a steady wall-clock timer of period T / ``speed_factor``; the newest wrench is
  held over each step.

Start-up: the plant publishes ``/rvd/plant/status`` with its phase and what it waits for;
once its endpoints are matched (and the recorder's, ``wait_for_subscribers``) it publishes step
0 every 0.5 s until the wrench of stamp 0 arrives, then runs. A state that diverges
(``rvd.sim.safety.divergence_reason``) ends the run at once (exit 4; a non-finite state is never
published). :class:`rvd_ros.graph_guard.GraphGuard` watches who publishes on the loop; with
``graph_guard.policy: stop`` an intruder ends the run at once with the zero wrench (exit 5),
with ``flag`` the run goes on marked (exit 5 at its end). At the end the plant publishes the
final state, waits up to 1 s for the controller statuses, writes ``results_path`` (.npz; if
that disk refuses, ``results_fallback_dir``) and exits.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from rvd.base import exitcodes
from rvd.base.refusals import Refusals
from rvd.params.nodes import PLANT_PARAMETERS
from rvd.sim.arbiter import Verdict
from rvd.sim.plant_run import PlantRun, write_results
from rvd.wire import names as wire
from rvd.wire.codec import (
    RelativeStateEncoder,
    TargetEncoder,
    WireError,
    decode_diagnostic_values,
    decode_wrench_command,
    encode_clock,
)
from rvd.wire.names import (
    CLOCK_TOPIC,
    ESTIMATOR_STATUS_TOPIC,
    PLANT_STATUS_TOPIC,
    STATUS_TOPIC,
    TARGET_TOPIC,
    TRUTH_TOPIC,
    WRENCH_TOPIC,
    ns_to_seconds,
    seconds_to_ns,
)

from .graph_guard import GraphGuard
from .interfaces import CLOCK_QOS, LOOP_QOS, qos_profile
from .params import read_parameters
from .plant_monitor import LoopStats
from .runtime import callback_errors, guarded, log, run, taken
from .status import ERROR, OK, WARN, status_message

HANDSHAKE_PERIOD_S = 0.5
PROGRESS_PERIOD_S = (
    2.0  # wall time between the log's progress lines (what the launcher's display shows)
)
STATUS_IN_QOS = qos_profile({**wire.LOOP_QOS, "depth": 100})
STATUS_WAIT_S = 1.0


class PlantSim(Node):
    """The plant node; the maths is :class:`rvd.dynamics.plant.Plant`, the command rules
    :class:`rvd.sim.arbiter.CommandArbiter`."""

    def __init__(self):
        super().__init__('plant_sim')
        self.cfg, p = read_parameters(self, PLANT_PARAMETERS)
        self.exit_code = None
        self.p = p
        self.mode = p['mode']
        self.timeout_ns = seconds_to_ns(p['lockstep_timeout_s'])
        self.retransmit_ns = seconds_to_ns(p['retransmit_period_s'])
        self.speed_factor = p['speed_factor']
        self.extra_subscribers = p['wait_for_subscribers']  # recorders: see _waiting_for
        # the run without ROS: plant, command rules, state log, step records, the controller's
        # step statuses
        self.plant_run = PlantRun(
            self.cfg,
            mode=self.mode,
            command_lag_s=p['command_lag_s'],
            timeout_policy=p['timeout_policy'],
            watchdog_periods=p['watchdog_periods'],
        )
        self.plant, self.arbiter = self.plant_run.plant, self.plant_run.arbiter
        self.T, self.T_ns, self.K = self.plant_run.T, self.plant_run.T_ns, self.plant_run.K
        K = self.K
        self.cycle_ns, self.period_s = self.plant_run.cycle_ns, self.plant_run.period_s
        self._code = exitcodes.OK
        self._status_log = Refusals()  # rate limit of the status-refusal warnings
        # every message taken on an input is counted once: taken_<input> (runtime.guarded) = the
        # sum of its outcomes (docs/interfaces.md, "Counters")
        self.counters = dict(
            handshake_publishes=0,
            retransmissions=0,
            commands_outside_run=0,
            controller_counter_statuses=0,
            estimator_statuses=0,
        )
        self.peers: dict[str, dict] = {}  # the latest counters of the estimator and controller
        self.end_reason = ''
        self._sent_ns = 0  # first publish of the current step (wall, perf counter)
        self._step_bytes = ()  # what was published for the current step (to retransmit)
        self._retries = 0
        self._phase = 'discovery'
        self._t_start = time.monotonic()
        self._t_run = None
        self._t_end = None
        self._t_handshake = 0.0
        self._t_status = 0.0
        self._watchdog_reported = False
        self._next_progress = self._t_start + PROGRESS_PERIOD_S

        self._truth = RelativeStateEncoder()
        self._target = TargetEncoder()
        self._pub_clock = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self._pub_target = self.create_publisher(Odometry, TARGET_TOPIC, LOOP_QOS)
        self._pub_truth = self.create_publisher(Odometry, TRUTH_TOPIC, LOOP_QOS)
        self._pub_status = self.create_publisher(DiagnosticArray, PLANT_STATUS_TOPIC, LOOP_QOS)
        self.stats = LoopStats(self.T / self.speed_factor)
        self.guard = GraphGuard(
            self, p, self._on_intrusion, time_s=lambda: self.k * self.T_ns / 1e9
        )
        self._sub_wrench = self.create_subscription(
            WrenchStamped,
            WRENCH_TOPIC,
            guarded(self, self._on_wrench, 'wrench'),
            LOOP_QOS,
            raw=True,
        )
        # a deeper reader queue for the controller's statuses: a burst on the topic must not push
        # out the h of a step
        self.create_subscription(
            DiagnosticArray,
            STATUS_TOPIC,
            guarded(self, self._on_status, 'controller status'),
            STATUS_IN_QOS,
            raw=True,
        )
        self.create_subscription(
            DiagnosticArray,
            ESTIMATOR_STATUS_TOPIC,
            guarded(self, self._on_estimator_status, 'estimator status'),
            LOOP_QOS,
            raw=True,
        )
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._startup_timer = self.create_timer(0.05, self._on_startup_tick, clock=self._steady)
        self._run_timer = None
        self.get_logger().info(f'{self.mode}: {K} steps of {self.T} s; waiting for the controller')

    @property
    def k(self) -> int:
        """The current step (its stamp t_k = k T)."""
        return self.plant_run.k

    @property
    def diverged(self) -> str:
        return self.plant_run.diverged

    # --- publishing -----------------------------------------------------------
    def _publish_step(self) -> None:
        """/clock, target and truth of the current step k, stamped t_k (kept for a
        retransmission)."""
        ns = self.k * self.T_ns
        plant = self.plant
        self._step_bytes = (
            encode_clock(ns),
            self._target.encode(ns, *plant.target_eci()),
            self._truth.encode(ns, plant.x),
        )
        self._retries = 0
        self._send_step(first=True)

    def _send_step(self, first: bool = False) -> None:
        clock, target, truth = self._step_bytes
        self._pub_clock.publish(clock)
        self._pub_target.publish(target)
        if first:  # the cycle time runs from the truth's first publish (docs/interfaces.md)
            self._sent_ns = time.perf_counter_ns()
        self._pub_truth.publish(truth)

    # --- start-up ---------------------------------------------------------------
    def _waiting_for(self) -> list[str]:
        """What the start still lacks (empty: every peer the graph shows is matched, the
        recorder's too)."""
        missing = []
        n = self.extra_subscribers
        truth_subs = self._pub_truth.get_subscription_count()
        wrench_pubs = self._sub_wrench.get_publisher_count()
        # wait_for_subscribers = n: n more subscribers (recorders) on each of the three topics. A
        # bag_recorder subscribes to truth last, once it hears every other recorded topic from all
        # its publishers: so truth matched with 1 + n readers means the recorders miss nothing of
        # step 0.
        if truth_subs < 1 + n or truth_subs < self.count_subscribers(TRUTH_TOPIC):
            missing.append(
                f'subscribers of {TRUTH_TOPIC} ({truth_subs} matched of {max(1 + n, 1)}: '
                'the estimator'
                + (' and the recorder' if n else '')
                + ')'
            )
        if wrench_pubs < 1 or wrench_pubs < self.count_publishers(WRENCH_TOPIC):
            missing.append(f'a publisher of {WRENCH_TOPIC} (the controller)')
        if self._pub_target.get_subscription_count() < max(
            n, self.count_subscribers(TARGET_TOPIC)
        ):
            missing.append(f'subscribers of {TARGET_TOPIC}')
        if n and self._pub_clock.get_subscription_count() < max(
            n, self.count_subscribers(CLOCK_TOPIC)
        ):
            missing.append(f'subscribers of {CLOCK_TOPIC} (the recorder)')
        return missing

    def _on_startup_tick(self) -> None:
        now = time.monotonic()
        if self._phase == 'discovery':
            if not self._waiting_for():
                self._phase = 'handshake'
                self.get_logger().info(f'endpoints matched after {now - self._t_start:.2f} s')
                if self.arbiter.lag:
                    self._fast_forward()
        if self._phase == 'handshake' and now - self._t_handshake >= HANDSHAKE_PERIOD_S:
            self._t_handshake = now
            self.counters['handshake_publishes'] += 1
            self._publish_step()
        if self._phase in ('discovery', 'handshake'):
            self._publish_status()
            self._progress(now)
            if now - self._t_start > self.p['startup_timeout_s']:
                waiting = '; '.join(self._waiting_for()) or 'the wrench stamped 0'
                self.get_logger().error(
                    f'startup_timeout_s = {self.p["startup_timeout_s"]} s passed in phase '
                    f'{self._phase}, waiting for {waiting}: is a controller running on this '
                    'ROS_DOMAIN_ID?'
                )
                self._end('no controller', exitcodes.NO_CONTROLLER)
        if self._phase == 'draining':
            if now - self._t_end > STATUS_WAIT_S or self.plant_run.statuses_complete():
                self._stop()

    def _fast_forward(self) -> None:
        """command_lag_s: no answer can exist for the first D steps; they run with the zero
        wrench at once."""
        self._publish_step()
        for _ in range(self.arbiter.lag):
            self._advance(self.arbiter.lag_fill(self.k))
            if self._phase != 'handshake':
                return  # diverged during the lag fill
        self.get_logger().info(
            f'command lag {self.arbiter.lag} steps: steps 0..{self.arbiter.lag - 1} zero wrench; '
            f'waiting for the answer to t = 0 at step {self.k}'
        )

    def _start_running(self) -> None:
        self._phase = 'running'
        self._t_run = time.monotonic()
        # external: the one that answered the handshake is the controller
        self.guard.adopt_controller()
        self.get_logger().info(
            f'loop closed after {self._t_run - self._t_start:.2f} s '
            f'({self.counters["handshake_publishes"]} publishes of step 0)'
        )
        self._startup_timer.cancel()
        self._publish_status(force=True)  # the loop's phase, at once (live_view waits for it)
        if self.mode == 'lockstep':
            period = min(self.timeout_ns, self.retransmit_ns or self.timeout_ns) / 4e9
            self._run_timer = self.create_timer(
                max(period, 1e-3), self._on_lockstep_timer, clock=self._steady
            )
        else:
            self._run_timer = self.create_timer(
                self.T / self.speed_factor, self._on_tick, clock=self._steady
            )
            self.stats.start(time.perf_counter_ns())

    # --- the loop ---------------------------------------------------------------
    def _on_wrench(self, data) -> None:
        t_recv = time.perf_counter_ns()
        phase = self._phase
        if phase not in ('running', 'handshake'):
            self.counters['commands_outside_run'] += 1  # before the start, or the final answer
            return
        try:
            stamp, u = decode_wrench_command(data)
        except WireError as exc:
            self._refused(exc.reason, str(exc))
            return
        k = self.k
        late = self.arbiter.counters['late_taken_commands']
        verdict = self.arbiter.offer(k, stamp, u)
        if verdict is Verdict.REPEAT:
            return  # the answer to a repeated step: counted (repeated_commands), benign
        if verdict is Verdict.REFUSED:
            self._refused(
                self.arbiter.last_reason,
                f'wrench stamped {ns_to_seconds(stamp)} s at step {k}',
                counted=True,
            )
            return
        if self.arbiter.is_own(k, stamp) and self.cycle_ns[k] < 0:
            self.cycle_ns[k] = t_recv - self._sent_ns
        if phase == 'handshake':
            self._start_running()
        if verdict is Verdict.APPLY:
            self._advance(self.arbiter.wrench(k))
        elif self.arbiter.counters['late_taken_commands'] > late:
            self.get_logger().warning(
                f'wrench stamped {ns_to_seconds(stamp)} s arrived after its step ended (step '
                f'{k}): held from now on (late_taken_commands)',
                throttle_duration_sec=5.0,
            )

    def _refused(self, reason: str, text: str, counted: bool = False) -> None:
        if not counted:
            self.arbiter.refusals.count(reason)
        if reason == 'conflict':
            self.get_logger().error(
                f'{text}: a second, different wrench for a stamp already applied (evidence of a '
                'second source; refused)',
                throttle_duration_sec=5.0,
            )
        else:
            self.get_logger().warning(
                f'wrench refused ({reason}): {text}', throttle_duration_sec=5.0
            )

    def _on_status(self, data) -> None:
        """The controller's h and compute time of each stamp (kept as numbers, never as
        messages)."""
        try:
            stamp, values = decode_diagnostic_values(data)
        except WireError as exc:
            self._status_refused(exc.reason, f'controller status refused: {exc}')
            return
        if 'h' not in values:  # the controller's counters status
            self.counters['controller_counter_statuses'] += 1
            self._keep_peer('controller', values)
            return
        reason = self.plant_run.take_status(stamp, values)
        if reason in ('bad_value', 'conflict'):
            self._status_refused(
                None,
                f'controller status of t = {ns_to_seconds(stamp)} s refused ({reason}): '
                f'h = {values["h"]!r}',
                reason,
            )

    def _status_refused(self, reason: str | None, text: str, logged_as: str = '') -> None:
        """A refused controller status: counted (unless the run counted it already), warned at a
        limited rate."""
        if reason is not None:
            self.plant_run.status_refusals.count(reason)
        if self._status_log.count(reason or logged_as):
            self.get_logger().warning(text)

    def _on_estimator_status(self, data) -> None:
        try:
            _, values = decode_diagnostic_values(data)
        except WireError as exc:
            self.plant_run.status_refusals.count(exc.reason)
            return
        self.counters['estimator_statuses'] += 1
        self._keep_peer('estimator', values)

    def _keep_peer(self, role: str, values: dict) -> None:
        """The latest counters a peer reports, all of them (for the results and the run's
        summary: every message it took and what became of it)."""
        self.peers[role] = dict(values)

    def _on_lockstep_timer(self) -> None:
        """lockstep: retransmit the step while its wrench is late; the timeout policy once it is
        overdue."""
        if self._phase != 'running':
            return
        waited = time.perf_counter_ns() - self._sent_ns
        if waited >= self.timeout_ns:
            zero = self.arbiter.watchdog.streak + 1 >= self.arbiter.watchdog.periods
            self.get_logger().warning(
                f'no wrench for t = {self.k * self.T:.3f} s within {self.timeout_ns / 1e9} s: '
                f'{"watchdog, zero wrench" if zero else self.arbiter.policy}',
                throttle_duration_sec=5.0,
            )
            self._advance(self.arbiter.timeout(self.k))
        elif self.retransmit_ns and waited >= self.retransmit_ns * (self._retries + 1):
            self._retries += 1
            self.counters['retransmissions'] += 1
            self._send_step()

    def _on_tick(self) -> None:
        """realtime: end of step k on the wall clock; the latest wrench is held over it."""
        if self._phase != 'running':
            return
        now = time.perf_counter_ns()
        self.period_s[self.k] = self.stats.tick(now)
        self._advance(self.arbiter.tick(self.k))
        self.stats.done((time.perf_counter_ns() - now) / 1e9)

    def _advance(self, u: np.ndarray) -> None:
        """Integrate [t_k, t_k+1) holding u (already clipped by the arbiter), then publish step
        k+1."""
        why = self.plant_run.advance(u)
        if why:
            if np.isfinite(self.plant.x).all():
                self._publish_step()  # an exploding state is shown; a NaN never
            self.get_logger().error(
                f'DIVERGED at t = {self.k * self.T:g} s: {why}; the run ends here'
            )
            self._end('diverged', exitcodes.DIVERGED)
            return
        self._publish_step()
        self._publish_status(force=self.k >= self.K)
        self._progress(time.monotonic())
        if self.k >= self.K:
            self._end('completed', exitcodes.OK)

    # --- intrusions -----------------------------------------------------------------
    def _on_intrusion(self, intrusion) -> None:
        self._publish_status(force=True)
        if self.guard.policy == 'stop' and self._phase in ('discovery', 'handshake', 'running'):
            self.get_logger().error(
                f'graph_guard.policy stop: the zero wrench from now on and the run ends at '
                f't = {self.k * self.T:g} s'
            )
            self._end('intrusion', exitcodes.INTRUDED)

    # --- status -------------------------------------------------------------------
    def _publish_status(self, force: bool = False) -> None:
        """/rvd/plant/status every status_period_s of wall time, and at once on a watchdog change
        or an intrusion."""
        now = time.monotonic()
        wd = self.arbiter.watchdog
        if not (
            force
            or wd.active != self._watchdog_reported
            or now - self._t_status >= self.p['status_period_s']
        ):
            return
        self._t_status = now
        self._watchdog_reported = wd.active
        self._pub_status.publish(self.status())

    def _progress(self, now: float) -> None:
        """A compact progress line every PROGRESS_PERIOD_S of wall time (parsed by the launcher:
        key=value)."""
        if now < self._next_progress:
            return
        self._next_progress = now + PROGRESS_PERIOD_S
        a = self.arbiter
        refused = a.refusals.total + self.plant_run.status_refusals.total
        self.get_logger().info(
            f'progress: phase={self._phase} t_s={self.k * self.T_ns / 1e9:.3f} '
            f'duration_s={self.K * self.T_ns / 1e9:g} '
            f'wall_s={now - (self._t_run or now):.3f} timeouts={a.counters["timeouts"]} '
            f'watchdog_trips={a.watchdog.trips} watchdog_active={str(a.watchdog.active).lower()} '
            f'refused={refused} '
            f'intrusions={len(self.guard.intrusions)}'
        )

    def status(self):
        """The DiagnosticArray of /rvd/plant/status (stamp t_k, keys in docs/interfaces.md)."""
        wd = self.arbiter.watchdog
        values = {
            'mode': self.mode,
            'phase': self._phase,
            'step': self.k,
            't_s': self.k * self.T_ns / 1e9,
        }
        if self._phase == 'discovery':
            values['waiting_for'] = '; '.join(self._waiting_for())
        values.update(self.arbiter.values())
        values.update(self.counters)
        values.update(self.plant_run.status_refusals.values('refused_status_'))
        values.update(self.guard.status_values())
        values['callback_errors'] = callback_errors(self)
        values.update(taken(self))
        if self.mode == 'realtime':
            values.update(self.stats.values(time.perf_counter_ns()))
        if self.guard.intrusions:
            level, text = ERROR, f'intruded: {self.guard.intrusions[0].text()}'
        elif self.diverged:
            level, text = ERROR, f'diverged: {self.diverged}'
        elif wd.active:
            level, text = WARN, f'watchdog: zero wrench (no command for {wd.streak} periods)'
        elif self._phase in ('discovery', 'handshake'):
            level, text = (
                OK,
                f'{self._phase}: waiting for '
                f'{values.get("waiting_for") or "the wrench stamped 0"}',
            )
        else:
            level, text = OK, f'{self.mode}: step {self.k} of {self.K}'
        return status_message(self.k * self.T_ns, level, 'plant_sim', 'plant', text, values)

    # --- end ----------------------------------------------------------------------
    def _end(self, reason: str, code: int) -> None:
        """The run is over (completed, diverged, intruded, no controller): drain the statuses,
        then stop."""
        if self._phase in ('draining', 'done'):
            return
        self.end_reason = reason
        self._code = code
        self._t_end = time.monotonic()
        self._phase = 'draining'
        self._next_progress = 0.0
        self._progress(self._t_end)  # the last line: where the run ended
        if self._run_timer is not None:
            self._run_timer.cancel()
        self._startup_timer.cancel()
        self._publish_status(force=True)
        self._startup_timer = self.create_timer(0.02, self._on_startup_tick, clock=self._steady)

    def _stop(self) -> None:
        if self._t_run is not None:
            self._log_summary()
        self._phase = 'done'
        self._startup_timer.cancel()
        if self.p['results_path']:
            self._write_results()
        code = self._code
        if code == exitcodes.OK and self.guard.intrusions:
            code = exitcodes.INTRUDED  # flagged runs never end with 0
        self.exit_code = code

    def _log_summary(self) -> None:
        wall = (self._t_end or time.monotonic()) - self._t_run
        a = self.arbiter
        cyc = self.cycle_ns[self.cycle_ns >= 0] / 1e6
        sim = self.k * self.T
        self.get_logger().info(
            f'{self.end_reason}: {self.k} of {self.K} steps ({sim:.1f} s) in {wall:.2f} s wall '
            f'({sim / wall if wall > 0 else float("nan"):.1f}x real time); cycle median '
            f'{np.median(cyc) if cyc.size else float("nan"):.2f} ms; '
            f'timeouts {a.counters["timeouts"]}, '
            f'retransmissions {self.counters["retransmissions"]}, '
            f'wrenches refused {a.refusals.summary()}; '
            f'watchdog {a.watchdog.trips} trips, {a.watchdog.zero_steps} zero steps; '
            f'overruns {self.stats.overruns}'
        )

    def results(self) -> dict:
        """The run so far (:meth:`rvd.sim.plant_run.PlantRun.results`) and what the node adds: time
        discipline, realtime statistics, the end, intrusions, the peers' counters."""
        wall = (self._t_end or time.monotonic()) - self._t_run if self._t_run else float('nan')
        out = self.plant_run.results()
        out.update(
            overruns=self.stats.overruns,
            jitter_rms_s=self.stats.jitter_rms_s,
            jitter_max_s=self.stats.jitter_max_s,
            tick_compute_max_s=self.stats.compute_max_s,
            mode=self.mode,
            speed_factor=self.speed_factor,
            lockstep_timeout_s=self.timeout_ns / 1e9,
            loop_wall_s=wall,
            end_reason=self.end_reason or 'interrupted',
            intrusions_json=json.dumps([i.as_dict() for i in self.guard.intrusions]),
            peers_json=json.dumps(self.peers),
            callback_errors=callback_errors(self),
            **self.counters,
            **taken(self),
        )
        return out

    def _write_results(self) -> None:
        """results_path, or (that disk refuses) the fallback directory; the console says where."""
        target = Path(self.p['results_path'])
        path, errors = write_results(
            self.results(), target, self.p['results_fallback_dir'] or None
        )
        for e in errors:
            self.get_logger().error(e)
        if path is None:
            self.get_logger().error('the results could not be written anywhere')
            return
        log(self, f'results written to {path}')
        if errors:
            self.get_logger().warning(f'the results are in {path}, not in {target}')

    def close(self, interrupted: bool) -> None:
        if interrupted and self._phase != 'done':
            self._phase = 'done'
            if self.p['results_path'] and self._t_run is not None:
                self._write_results()


def main(args=None) -> int:
    sys.exit(run(PlantSim, 'plant_sim', args))


if __name__ == '__main__':
    main()
