"""Node ``plant_sim``: the true plant (rvd.plant.Plant), the clock and the time discipline.

For each control step k (t_k = k T, integer nanoseconds) it publishes ``/clock``,
``/rvd/target/odom`` and ``/rvd/relative/truth`` stamped t_k, then integrates
[t_k, t_k+1) with ``plant.step(u, T)`` holding the wrench u:

* ``lockstep``: u is the ``/rvd/wrench_cmd`` stamped t_k. If none arrives within
  ``lockstep_timeout_s`` of wall time, ``timeout_policy`` applies (``hold_last``:
  the wrench applied over the previous step, zero at k = 0; ``zero``) and the
  timeout counter grows. Wrenches with any other stamp are ignored (counted stale).
* ``realtime``: a steady wall-clock timer of period T / ``speed_factor``; u is the
  latest wrench received (zero-order hold, a late one included); a step whose own
  wrench had not arrived by its end counts as late.

Both modes: ``command_lag_s`` (the estimator's transport delay) lets the wrench stamped
anywhere in [t_k - lag, t_k] (the newest not yet applied) serve step k; the first
lag / T steps run with the zero wrench at once (no answer can exist yet). The watchdog
(:class:`rvd.safety.CommandWatchdog`) applies the zero wrench from the
``watchdog_periods``-th consecutive step without a fresh valid command on, until one
arrives (in lockstep the first N - 1 timeouts follow ``timeout_policy``). Every applied
wrench is clipped to ``scenario.actuator`` (the actuators' limits). Loop statistics and
the watchdog go out on ``/rvd/plant/status`` every ``status_period_s`` (rvd_ros.plant_monitor).

Start-up: once its endpoints are matched, the plant publishes step 0 every 0.5 s
until the wrench of stamp 0 arrives (so no message of the first step is lost to
discovery), then runs. After step K = duration / T it publishes the final state,
waits up to 1 s for the controller statuses, writes ``results_path`` (.npz) and exits.
The switching value h of each step is taken from ``/rvd/controller/status``
(key ``h``, NaN where none arrived or the controller has none).
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from rvd.config import ConfigError
from rvd.plant import Plant
from rvd.safety import CommandWatchdog, lag_steps, saturate

from . import cdr
from .conversions import (FrameError, RelativeStateEncoder, TargetEncoder, ns_to_seconds, seconds_to_ns,
                          wrench_from_cdr)
from .interfaces import CLOCK_QOS, CLOCK_TOPIC, LOOP_QOS, STATUS_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC
from .interfaces import PLANT_STATUS_TOPIC
from .params import PLANT_PARAMETERS, read_parameters
from .plant_monitor import OK, WARN, LoopStats, status_message
from .runtime import log, run

HANDSHAKE_PERIOD_S = 0.5
STATUS_WAIT_S = 1.0
# command_state values per step
NONE, ON_TIME, LATE = 0, 1, 2
LAG_FILL, WATCHDOG = 3, 4      # zero wrench: no answer can exist yet (command_lag_s) / the watchdog


class PlantSim(Node):
    """The plant node; all maths in :class:`rvd.plant.Plant`."""

    def __init__(self):
        super().__init__('plant_sim')
        self.cfg, p = read_parameters(self, PLANT_PARAMETERS)
        self.exit_code = None
        self.mode = p['mode']
        self.policy = p['timeout_policy']
        self.timeout_ns = seconds_to_ns(p['lockstep_timeout_s'])
        self.speed_factor = p['speed_factor']
        self.startup_timeout_s = p['startup_timeout_s']
        self.results_path = p['results_path']
        self.extra_subscribers = p['wait_for_subscribers']     # recorders: see _matched
        self.watchdog = CommandWatchdog(p['watchdog_periods'])
        self.status_period_s = p['status_period_s']
        cfg = self.cfg
        self.plant = Plant(cfg)
        self.T = cfg.timing.control_period_s
        self.plant.substeps(self.T)
        self.T_ns = seconds_to_ns(self.T)
        self.K = K = int(round(cfg.timing.duration_s / self.T))
        self.lag = lag_steps(p['command_lag_s'], self.T)      # D: wrenches stamped t_k - D T .. t_k serve step k
        if self.lag >= K:
            raise ConfigError(f'command_lag_s: {p["command_lag_s"]} s is {self.lag} control periods, '
                              f'not fewer than the {K} steps of the run')
        self.limits = cfg.actuator.limits()
        self.plant.step(np.zeros(6), self.T)      # compile / load the numba kernels now
        self.plant.reset()

        self.k = 0
        self.x_log = np.full((K + 1, 12), np.nan)
        self.x_log[0] = self.plant.x
        self.u_log = np.full((K, 6), np.nan)
        self.cycle_ns = np.full(K, -1, dtype=np.int64)
        self.command_state = np.zeros(K, dtype=np.int8)
        self.command_received = np.zeros(K, dtype=np.int8)   # 1: a fresh valid command arrived during the step
        self.period_s = np.full(K, np.nan)                    # realtime: wall interval of the tick ending the step
        self._stamp_used = np.zeros(K + 1, dtype=bool)        # stamps whose wrench was taken
        self._latest_index = -1                               # stamp index of the newest wrench taken
        self.counters = dict(timeouts=0, late_commands=0, stale_commands=0, duplicate_commands=0,
                             rejected_commands=0, handshake_publishes=0, clipped_commands=0)
        self._status_raw: list[bytes] = []
        self._u_last = np.zeros(6)                 # wrench applied over the previous step
        self._u_latest = np.zeros(6)               # realtime: latest wrench received
        self._sent_ns = 0
        self._phase = 'discovery'
        self._t_start = time.monotonic()
        self._t_run = None
        self._t_end = None
        self._t_handshake = 0.0

        self._truth = RelativeStateEncoder()
        self._target = TargetEncoder()
        self._pub_clock = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self._pub_target = self.create_publisher(Odometry, TARGET_TOPIC, LOOP_QOS)
        self._pub_truth = self.create_publisher(Odometry, TRUTH_TOPIC, LOOP_QOS)
        self._pub_status = self.create_publisher(DiagnosticArray, PLANT_STATUS_TOPIC, LOOP_QOS)
        self.stats = LoopStats(self.T / self.speed_factor)
        self._t_status = 0.0
        self._watchdog_reported = False
        self._sub_wrench = self.create_subscription(WrenchStamped, WRENCH_TOPIC, self._on_wrench, LOOP_QOS,
                                                    raw=True)
        self.create_subscription(DiagnosticArray, STATUS_TOPIC, self._status_raw.append, LOOP_QOS, raw=True)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._startup_timer = self.create_timer(0.05, self._on_startup_tick, clock=self._steady)
        self._run_timer = None
        self.get_logger().info(f'{self.mode}: {K} steps of {self.T} s; waiting for the controller')

    # --- publishing -----------------------------------------------------------
    def _publish_step(self) -> None:
        """/clock, target and truth of the current step k, stamped t_k."""
        ns = self.k * self.T_ns
        plant = self.plant
        self._pub_clock.publish(cdr.encode_clock(ns))
        self._pub_target.publish(self._target.encode(ns, *plant.target_eci()))
        truth = self._truth.encode(ns, plant.x)
        self._sent_ns = time.perf_counter_ns()
        self._pub_truth.publish(truth)

    # --- start-up ---------------------------------------------------------------
    def _matched(self) -> bool:
        """Own endpoints matched with every peer the graph shows (and at least one each way)."""
        truth_subs = self._pub_truth.get_subscription_count()
        wrench_pubs = self._sub_wrench.get_publisher_count()
        # wait_for_subscribers = n: n more subscribers (recorders) on each of the three topics. A
        # bag_recorder subscribes to truth last, once it hears every other loop topic: so truth
        # matched with 1 + n readers means the recorders miss nothing of step 0.
        n = self.extra_subscribers
        return (truth_subs >= 1 + n and wrench_pubs >= 1
                and truth_subs >= self.count_subscribers(TRUTH_TOPIC)
                and self._pub_target.get_subscription_count() >= max(n, self.count_subscribers(TARGET_TOPIC))
                and (n == 0 or self._pub_clock.get_subscription_count()
                     >= max(n, self.count_subscribers(CLOCK_TOPIC)))
                and wrench_pubs >= self.count_publishers(WRENCH_TOPIC))

    def _on_startup_tick(self) -> None:
        now = time.monotonic()
        if self._phase == 'discovery':
            if self._matched():
                self._phase = 'handshake'
                self.get_logger().info(f'endpoints matched after {now - self._t_start:.2f} s')
                if self.lag:
                    self._fast_forward()
        if self._phase == 'handshake' and now - self._t_handshake >= HANDSHAKE_PERIOD_S:
            self._t_handshake = now
            self.counters['handshake_publishes'] += 1
            self._publish_step()
        if self._phase in ('discovery', 'handshake') and now - self._t_start > self.startup_timeout_s:
            self.get_logger().error(f'no wrench for step 0 within startup_timeout_s = {self.startup_timeout_s} s '
                                    f'({self._phase}): is a controller running on this ROS_DOMAIN_ID?')
            self._stop(3)
        if self._phase == 'draining' and (now - self._t_end > STATUS_WAIT_S or len(self._status_raw) >= self.K
                                          or not self._status_raw):
            self._stop(0)

    def _fast_forward(self) -> None:
        """command_lag_s: no answer can exist for the first D steps; they run with the zero wrench at once."""
        self._publish_step()
        for _ in range(self.lag):
            self.command_state[self.k] = LAG_FILL
            self._advance(np.zeros(6))
        self.get_logger().info(f'command lag {self.lag} steps: steps 0..{self.lag - 1} zero wrench; '
                               f'waiting for the answer to t = 0 at step {self.k}')

    def _start_running(self) -> None:
        self._phase = 'running'
        self._t_run = time.monotonic()
        self.get_logger().info(f'loop closed after {self._t_run - self._t_start:.2f} s '
                               f'({self.counters["handshake_publishes"]} publishes of step 0)')
        self._startup_timer.cancel()
        if self.mode == 'lockstep':
            self._run_timer = self.create_timer(max(self.timeout_ns / 4e9, 1e-3), self._on_watchdog,
                                                clock=self._steady)
        else:
            self._run_timer = self.create_timer(self.T / self.speed_factor, self._on_tick, clock=self._steady)
            self.stats.start(time.perf_counter_ns())

    # --- the loop ---------------------------------------------------------------
    def _on_wrench(self, data: bytes) -> None:
        t_recv = time.perf_counter_ns()
        try:
            stamp, u = wrench_from_cdr(data)
        except FrameError as exc:
            self.counters['rejected_commands'] += 1
            self.get_logger().error(str(exc), throttle_duration_sec=5.0)
            return
        phase = self._phase
        if phase not in ('running', 'handshake'):
            return
        if not np.isfinite(u).all():
            self.counters['rejected_commands'] += 1
            self.get_logger().error(f'non-finite wrench for t = {ns_to_seconds(stamp)} s ignored',
                                    throttle_duration_sec=5.0)
            return
        k = self.k
        i, rem = divmod(stamp, self.T_ns)
        if rem != 0 or not 0 <= i <= k:
            self.counters['stale_commands'] += 1              # a stamp of no step (or of a future one)
            return
        if self._stamp_used[i]:
            self.counters['duplicate_commands'] += 1          # e.g. answers to the repeated step 0
            return
        own = i >= k - self.lag and self.command_state[k] == NONE   # newest not yet applied, in the window
        if i <= self._latest_index or (self.mode == 'lockstep' and not own):
            self.counters['stale_commands'] += 1              # its step was over, or older than one taken
            return
        self._stamp_used[i] = True
        self._latest_index = i
        self.watchdog.command()                               # a fresh valid command
        self.command_received[k] = 1
        if self.mode == 'realtime':
            self._u_latest = u                                # the newest command: held from now on
            if i < k - self.lag:
                self.counters['stale_commands'] += 1          # its step was over
                return
            if not own:
                return                                        # a newer one for this step: replaces it
        self.cycle_ns[k] = t_recv - self._sent_ns
        self.command_state[k] = ON_TIME
        if phase == 'handshake':
            self._start_running()
        if self.mode == 'lockstep':
            self.watchdog.end_step()
            self._advance(u)

    def _on_watchdog(self) -> None:
        """lockstep: apply the timeout policy when the wrench of step k is overdue."""
        if self._phase != 'running' or time.perf_counter_ns() - self._sent_ns < self.timeout_ns:
            return
        self.counters['timeouts'] += 1
        zero = self.watchdog.end_step()
        self.command_state[self.k] = WATCHDOG if zero else LATE
        self.get_logger().warning(f'no wrench for t = {self.k * self.T:.3f} s within {self.timeout_ns / 1e9} s: '
                                  f'{"watchdog, zero wrench" if zero else self.policy}', throttle_duration_sec=5.0)
        self._advance(self._u_last if self.policy == 'hold_last' and not zero else np.zeros(6))

    def _on_tick(self) -> None:
        """realtime: end of step k on the wall clock; the latest wrench is held over it."""
        if self._phase != 'running':
            return
        now = time.perf_counter_ns()
        k = self.k
        self.period_s[k] = self.stats.tick(now)
        zero = self.watchdog.end_step()
        if zero:
            self.command_state[k] = WATCHDOG
        elif self.command_state[k] == NONE:
            self.command_state[k] = LATE
            self.counters['late_commands'] += 1
        self._advance(np.zeros(6) if zero else self._u_latest)
        self.stats.done((time.perf_counter_ns() - now) / 1e9)

    def _advance(self, u: np.ndarray) -> None:
        """Integrate [t_k, t_k+1) holding u, then publish step k+1 (the last one: state only)."""
        k = self.k
        u, clipped = saturate(u, self.limits)                 # the actuators' limits (scenario.actuator)
        if clipped.any():
            self.counters['clipped_commands'] += 1
        self.u_log[k] = u
        self._u_last = u
        self.plant.step(u, self.T)
        self.k = k + 1
        self.x_log[k + 1] = self.plant.x
        self._publish_step()
        self._publish_status(force=self.k >= self.K)
        if self.k >= self.K:
            self._t_end = time.monotonic()
            self._phase = 'draining'
            self._run_timer.cancel()
            self._startup_timer = self.create_timer(0.02, self._on_startup_tick, clock=self._steady)

    # --- status -------------------------------------------------------------------
    def _publish_status(self, force: bool = False) -> None:
        """/rvd/plant/status every status_period_s of wall time, and at once on a watchdog change."""
        now = time.monotonic()
        wd = self.watchdog
        if not (force or wd.active != self._watchdog_reported or now - self._t_status >= self.status_period_s):
            return
        self._t_status = now
        self._watchdog_reported = wd.active
        self._pub_status.publish(self.status())

    def status(self):
        """The DiagnosticArray of /rvd/plant/status (stamp t_k, keys in docs/interfaces.md)."""
        wd = self.watchdog
        values = {'mode': self.mode, 'step': self.k, 't_s': self.k * self.T_ns / 1e9,
                  'watchdog_active': wd.active, 'watchdog_periods': wd.periods,
                  'steps_without_command': wd.streak, 'watchdog_trips': wd.trips, 'watchdog_steps': wd.zero_steps,
                  'watchdog_releases': wd.releases, 'command_lag_steps': self.lag}
        values.update(self.counters)
        if self.mode == 'realtime':
            values.update(self.stats.values(time.perf_counter_ns()))
        if wd.active:
            level, text = WARN, f'watchdog: zero wrench (no command for {wd.streak} periods)'
        else:
            level, text = OK, f'{self.mode}: step {self.k} of {self.K}'
        return status_message(self.k * self.T_ns, level, text, values)

    # --- end ----------------------------------------------------------------------
    def _stop(self, code: int) -> None:
        if self._phase == 'draining':
            self._log_summary()
        self._phase = 'done'
        self._startup_timer.cancel()
        if self.results_path:
            self._write_results()
        self.exit_code = code

    def _log_summary(self) -> None:
        wall = self._t_end - self._t_run
        c = self.counters
        cyc = self.cycle_ns[self.cycle_ns >= 0] / 1e6
        self.get_logger().info(
            f'done: {self.K} steps ({self.K * self.T:.1f} s) in {wall:.2f} s wall '
            f'({self.K * self.T / wall:.1f}x real time); cycle median {np.median(cyc):.2f} ms; '
            f'timeouts {c["timeouts"]}, late {c["late_commands"]}, stale {c["stale_commands"]}, '
            f'rejected {c["rejected_commands"]}; watchdog {self.watchdog.trips} trips, '
            f'{self.watchdog.zero_steps} zero steps; overruns {self.stats.overruns}')

    def results(self) -> dict:
        """The run so far: t (n+1,), x (n+1, 12), u (n, 6), h (n,) for n completed steps, and counters."""
        n = self.k
        h = np.full(n, np.nan)
        compute = np.full(n, np.nan)
        for data in self._status_raw:
            try:
                stamp, values = cdr.decode_diagnostic_values(data)
            except (cdr.CdrError, ValueError):
                continue
            i, rem = divmod(stamp, self.T_ns)
            if rem == 0 and 0 <= i < n and 'h' in values:    # (a status without h: refusals only)
                h[i] = float(values.get('h', 'nan'))
                compute[i] = float(values.get('compute_time_s', 'nan'))
        wall = (self._t_end or time.monotonic()) - self._t_run if self._t_run else float('nan')
        out = dict(t=np.arange(n + 1) * self.T_ns / 1e9, x=self.x_log[:n + 1], u=self.u_log[:n], h=h,
                   compute_time_s=compute, cycle_s=self.cycle_ns[:n] / 1e9,
                   command_state=self.command_state[:n], steps=n, complete=n == self.K,
                   command_received=self.command_received[:n], period_s=self.period_s[:n],
                   watchdog_periods=self.watchdog.periods, watchdog_trips=self.watchdog.trips,
                   watchdog_steps=self.watchdog.zero_steps, command_lag_steps=self.lag,
                   overruns=self.stats.overruns, jitter_rms_s=self.stats.jitter_rms_s,
                   jitter_max_s=self.stats.jitter_max_s, tick_compute_max_s=self.stats.compute_max_s,
                   mode=self.mode, timeout_policy=self.policy, speed_factor=self.speed_factor,
                   lockstep_timeout_s=self.timeout_ns / 1e9, control_period_s=self.T, loop_wall_s=wall,
                   statuses_received=len(self._status_raw), scenario_yaml=self.cfg.to_yaml())
        out.update(self.counters)
        return out

    def _write_results(self) -> None:
        path = os.path.abspath(self.results_path)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix='.npz')
        with os.fdopen(fd, 'wb') as f:
            np.savez(f, **self.results())
        os.replace(tmp, path)
        log(self, f'results written to {path}')

    def close(self, interrupted: bool) -> None:
        if interrupted and self._phase != 'done':
            self._phase = 'done'
            if self.results_path and self._t_run is not None:
                self._write_results()


def main(args=None) -> int:
    sys.exit(run(PlantSim, 'plant_sim', args))


if __name__ == '__main__':
    main()
