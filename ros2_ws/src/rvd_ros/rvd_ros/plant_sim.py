"""Node ``plant_sim``: the true plant and the clock of the run, an adapter around
:class:`rvd.sim.plant_session.PlantSession` (docs/plant.md: phases, stepping, watchdog, lag,
results).

For each control step k it publishes ``/clock``, ``/rvd/target/odom`` and
``/rvd/relative/truth`` stamped t_k = k T, then integrates [t_k, t_k+1) with the wrench the
command rules decide. ``lockstep`` waits for the wrench of each step (retransmitting the step
while it is late, the timeout policy after ``lockstep_timeout_s``); ``realtime`` steps on a
steady wall-clock timer. Start-up: ``discovery`` until the run's endpoints are matched, then
``handshake`` (step 0 every 0.5 s until its wrench arrives), then ``running``; at the end
``ending`` (the controller's last statuses) and ``ended`` (results written, exit code).
:class:`rvd_ros.graph_guard.GraphGuard` watches who publishes; ``graph_guard.policy: stop``
ends the run on an intruder (exit 5).

This module holds the wire, the timers and the status; the decisions are the session's.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import TransitionEvent
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from rvd.params.nodes import PLANT_PARAMETERS
from rvd.sim.plant_phases import Phase
from rvd.sim.plant_session import ENDING_TICK_S, STARTUP_TICK_S, PlantSession
from rvd.wire import names as wire
from rvd.wire.names import (CLOCK_TOPIC, ESTIMATOR_STATUS_TOPIC, PLANT_STATUS_TOPIC, STATUS_TOPIC,
                            TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC)

from .graph_guard import GraphGuard
from .interfaces import CLOCK_QOS, LOOP_QOS, qos_profile
from .params import read_parameters
from .runtime import callback_errors, guarded, log, run, taken
from .status import status_message

# a deeper reader queue for the controller's statuses: a burst must not push out the h of a step
STATUS_IN_QOS = qos_profile({**wire.LOOP_QOS, 'depth': 100})


class _Log:
    """The session's log on the node's logger (info also after a Ctrl-C: runtime.log)."""

    def __init__(self, node):
        self._node = node

    def info(self, text):
        log(self._node, text)

    def warning(self, text):
        self._node.get_logger().warning(text)

    def error(self, text):
        self._node.get_logger().error(text)


class PlantSim(Node):
    """The plant node; what it decides is :class:`rvd.sim.plant_session.PlantSession`'s."""

    def __init__(self):
        super().__init__('plant_sim')
        self.cfg, p = read_parameters(self, PLANT_PARAMETERS)
        self.exit_code = None
        self.p = p
        self.s = PlantSession(self.cfg, p, _Log(self), wrench_publishers=self._wrench_publishers)
        self.extra_subscribers = p['wait_for_subscribers']  # recorders: see _waiting_for
        self._t_status = 0.0
        self._watchdog_reported = False
        self._pub_clock = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self._pub_target = self.create_publisher(Odometry, TARGET_TOPIC, LOOP_QOS)
        self._pub_truth = self.create_publisher(Odometry, TRUTH_TOPIC, LOOP_QOS)
        self._pub_status = self.create_publisher(DiagnosticArray, PLANT_STATUS_TOPIC, LOOP_QOS)
        self.guard = GraphGuard(self, p, self._on_intrusion,
                                time_s=lambda: self.s.k * self.s.T_ns / 1e9,
                                restart_plausible=self.s.controller_silent)
        self._transitions = {}  # controller -> its ~/transition_event subscription
        self._watch_transitions(self.guard.roles['controller'])
        self._sub_wrench = self.create_subscription(
            WrenchStamped, WRENCH_TOPIC, guarded(self, self._on_wrench, 'wrench'), LOOP_QOS,
            raw=True)
        self.create_subscription(
            DiagnosticArray, STATUS_TOPIC,
            guarded(self, self.s.take_controller_status, 'controller status'), STATUS_IN_QOS,
            raw=True)
        self.create_subscription(
            DiagnosticArray, ESTIMATOR_STATUS_TOPIC,
            guarded(self, self.s.take_estimator_status, 'estimator status'), LOOP_QOS, raw=True)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._startup_timer = self.create_timer(STARTUP_TICK_S, self._on_startup_tick,
                                                clock=self._steady)
        self._run_timer = None
        self._ending = False
        self.get_logger().info(
            f'{self.s.mode}: {self.s.K} steps of {self.s.T} s; waiting for the controller')

    def _wrench_publishers(self) -> list[str]:
        """The nodes publishing the command topic at the guard's last look."""
        return self.guard.publishers.get(WRENCH_TOPIC, [])

    # --- publishing -----------------------------------------------------------------------
    def _publish_step(self, new: bool = True) -> None:
        """/clock, target and truth of the current step (``new``: encoded now, else again)."""
        clock, target, truth = self.s.new_step() if new else self.s.step_bytes()
        self._pub_clock.publish(clock)
        self._pub_target.publish(target)
        if new:  # the cycle time runs from the truth's first publish (docs/interfaces.md)
            self.s.truth_sent()
        self._pub_truth.publish(truth)

    def _node_values(self) -> dict:
        return {'callback_errors': callback_errors(self), **taken(self)}

    def _publish_status(self, force: bool = False) -> None:
        """/rvd/plant/status every status_period_s of wall time, and at once on a watchdog change,
        an intrusion or the end."""
        now = time.monotonic()
        active = self.s.arbiter.watchdog.active
        if not (force or active != self._watchdog_reported
                or now - self._t_status >= self.p['status_period_s']):
            return
        self._t_status, self._watchdog_reported = now, active
        self._watch_transitions(self.guard.roles['controller'])  # one adopted since
        waiting = self._waiting_for() if self.s.phase is Phase.DISCOVERY else []
        level, text, values = self.s.status(waiting, self.guard.status_values(),
                                            dict(self._node_values(),
                                                 run_nodes=','.join(self.guard.run_nodes())))
        self._pub_status.publish(
            status_message(self.s.k * self.s.T_ns, level, 'plant_sim', 'plant', text, values))

    def _progress(self) -> None:
        line = self.s.progress()
        if line is not None:
            self.get_logger().info(line)

    # --- start-up -----------------------------------------------------------------------------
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
            missing.append(f'subscribers of {TRUTH_TOPIC} ({truth_subs} matched of {1 + n}: the '
                           'estimator' + (' and the recorder' if n else '') + ')')
        if wrench_pubs < 1 or wrench_pubs < self.count_publishers(WRENCH_TOPIC):
            missing.append(f'a publisher of {WRENCH_TOPIC} (the controller)')
        # at least one target reader (the controller's, docs/interfaces.md rule 1; the scene
        # publisher has none): with a command lag the targets of steps 0..D-1 go out once
        if self._pub_target.get_subscription_count() < max(
                1, n, self.count_subscribers(TARGET_TOPIC)):
            missing.append(f'subscribers of {TARGET_TOPIC} (the controller)')
        if n and self._pub_clock.get_subscription_count() < max(
                n, self.count_subscribers(CLOCK_TOPIC)):
            missing.append(f'subscribers of {CLOCK_TOPIC} (the recorder)')
        return missing

    def _on_startup_tick(self) -> None:
        starting = self.s.phases.starting
        for action in self.s.startup_tick(self._waiting_for() if starting else []):
            if action == 'fast_forward':  # command lag: the first D steps get the zero wrench
                self._publish_step()
                for _ in range(self.s.arbiter.lag):
                    alive = self.s.lag_fill()
                    self._after_step()
                    if not alive:
                        return
                self.s.lag_filled()
            elif action == 'handshake':
                if self.guard.policy != 'off':  # the wrench's publisher named before step 0:
                    self.guard.look()           # evidence the controller was active (D89)
                if not self.s.phases.over:      # (an intrusion that look found may end the run)
                    self._publish_step()
            elif action == 'stop':
                self._stop()
                return
        if self.s.phases.starting:
            self._publish_status()
            self._progress()
        if self.s.phases.over:
            self._end()

    def _watch_transitions(self, names) -> None:
        """Each controller's lifecycle transitions, for the record of the run (provenance)."""
        for name in names:
            if name not in self._transitions:
                def seen(m, n=name):
                    self.s.transition(n, m.start_state.label, m.goal_state.label)
                self._transitions[name] = self.create_subscription(
                    TransitionEvent, f'/{name.lstrip("/")}/transition_event', seen, 10)

    def _start_running(self) -> None:
        self.guard.adopt_controller()  # external: the one that answered the handshake
        self._watch_transitions(self.guard.roles['controller'])
        self._startup_timer.cancel()
        self._publish_status(force=True)  # the loop's phase, at once (live_view waits for it)
        tick = self._on_lockstep_timer if self.s.mode == 'lockstep' else self._on_tick
        self._run_timer = self.create_timer(self.s.timer_period_s(), tick, clock=self._steady)

    # --- the loop -------------------------------------------------------------------------
    def _on_wrench(self, data) -> None:
        intruded = len(self.s.intrusions)
        started, advanced = self.s.take_wrench(data, time.perf_counter_ns())
        if started:
            self._start_running()
        if advanced:
            self._after_step()
        elif len(self.s.intrusions) > intruded:  # two sources of one stamp: named at once
            self._publish_status(force=True)
            if self.s.phases.over:
                self._end()

    def _on_lockstep_timer(self) -> None:
        action = self.s.lockstep_tick()
        if action == 'retransmit':
            self._publish_step(new=False)
        elif action == 'advance':
            self._after_step()
        elif action == 'ended':  # the controller was lost
            self._publish_status(force=True)
            self._end()

    def _on_tick(self) -> None:
        if self.s.realtime_tick() == 'advance':
            self._after_step()

    def _after_step(self) -> None:
        """A step was decided and integrated: publish the next one (never a non-finite state)."""
        if self.s.publishable():
            self._publish_step()
        self._publish_status(force=self.s.phases.over)
        self._progress()
        if self.s.phases.over:
            self._end()

    def _on_intrusion(self, intrusion) -> None:
        self.s.intruded(intrusion.as_dict(), self.guard.policy)
        self._publish_status(force=True)
        if self.s.phases.over:
            self._end()

    # --- end ------------------------------------------------------------------------------
    def _end(self) -> None:
        """The run is over: the loop's timers stop; the statuses drain (ENDING_TICK_S)."""
        if self._ending:
            return
        self._ending = True
        self._progress()  # the last line: where the run ended
        if self._run_timer is not None:
            self._run_timer.cancel()
        self._startup_timer.cancel()
        self._publish_status(force=True)
        self._startup_timer = self.create_timer(ENDING_TICK_S, self._on_startup_tick,
                                                clock=self._steady)

    def _stop(self) -> None:
        self._startup_timer.cancel()
        summary = self.s.summary()
        if summary:
            log(self, summary)
        self.s.write_results(self._node_values())
        self.exit_code = self.s.exit_code()

    def close(self, interrupted: bool) -> None:
        if interrupted and self.s.interrupted():
            self.s.write_results(self._node_values())


def main(args=None) -> int:
    sys.exit(run(PlantSim, 'plant_sim', args))


if __name__ == '__main__':
    main()
