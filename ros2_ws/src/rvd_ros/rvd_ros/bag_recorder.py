"""Node ``bag_recorder``: records topics as serialized messages into a rosbag2 (Jazzy) MCAP bag.

Raw subscriptions (no deserialization) to every topic of ``topics`` and every topic matching
``topic_regex`` once the graph shows a publisher of it (which topics, and the gate of
``last_topics``: :class:`rvd.recording.topic_plan.TopicPlan`), taken in batches, written with
:class:`rvd.recording.BagWriter` into ``<output_dir>/<bag_name>/<bag_name>_0.mcap`` and
``metadata.yaml``: ``ros2msg`` schemas, the publishers' offered QoS and type hashes, log time =
reception (simulated: the last ``/clock`` before it), publish time = the header stamp, and the
run's metadata records (:func:`rvd.recording.run_info.run_metadata`). The open chunk goes out at
least every ``max_chunk_interval_s`` (what a SIGKILL can lose; ``rvd-bag repair`` finalizes);
SIGINT/SIGTERM write what was taken and close the bag. A failing disk stops the recording, never
the process (the console and ``/rvd/recorder/status`` say so); an intruder is written into the
bag as a metadata record ``intrusion_<n>``. docs/recordings.md is the whole story.
"""

from __future__ import annotations

import resource
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rvd.params.nodes import RECORDER_PARAMETERS
from rvd.params.scenario import ConfigError
from rvd.recording import BagWriter
from rvd.recording.run_info import BatchLogger, renice_process, run_metadata
from rvd.recording.schemas import message_schema
from rvd.recording.topic_plan import TopicPlan
from rvd.wire.names import CLOCK_TOPIC, RECORDER_STATUS_TOPIC

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .io_node import (import_message_type, io_node, never, offered_qos, subscription_qos,
                      take_received)
from .params import read_parameters
from .rclpy_private import parameter_overrides
from .runtime import callback_errors, guarded, log, run
from .status import ERROR, OK, WARN, status_message


# --- the node ------------------------------------------------------------------------------------


class BagRecorder(Node):
    """Raw subscriptions into a BagWriter, taken in batches; the topic list grows as publishers
    appear.

    The subscriptions belong to a second node, ``<name>_io``, that no executor spins: a timer
    of this node takes what they hold every ``batch_period_s`` (no wake-up per message). Each
    message keeps its DDS reception time and publication sequence number; in simulated time its
    log time is the ``/clock`` value last received before it.

    ``shared_process``: the node runs beside others in one process (``compose``); ``nice``,
    which would lower the priority of the whole process, is then ignored.
    """

    def __init__(self, shared_process: bool = False):
        super().__init__('bag_recorder')
        scenario_given = any(n.startswith('scenario.') for n in parameter_overrides(self))
        self.cfg, p = read_parameters(self, RECORDER_PARAMETERS)
        self.exit_code = None
        self.p = p
        self.plan = TopicPlan(p['topics'], p['topic_regex'], p['last_topics'],
                              p['last_topics_timeout_s'])
        self._depth = p['queue_depth']
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        if self._sim_time:
            # The log time comes from the /clock messages this node takes itself, each at its
            # reception; rclpy's TimeSource subscription (a Python callback per /clock, i.e. per
            # step) is not needed: turning use_sim_time off destroys it (the bag records
            # use_sim_time as given).
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        name = p['bag_name'] or datetime.now(timezone.utc).strftime('rvd_%Y%m%d_%H%M%S')
        self.bag_dir = Path(p['output_dir']).expanduser().absolute() / name
        self._subs: dict[str, object] = {}  # recorded topic -> subscription (on the io node)
        self._clock_sub = None  # /clock for the log time when it is not recorded
        self._skipped: set[str] = set()
        if p['nice'] and shared_process:
            self.get_logger().warning('nice ignored: this process runs other nodes too (compose)')
        elif p['nice']:
            renice_process(p['nice'])
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.state = 'recording'
        self.error = ''
        meta = run_metadata(scenario_yaml=self.cfg.to_yaml(), scenario_given=scenario_given,
                            argv=sys.argv, launch_command=p['launch_command'],
                            node=self.get_fully_qualified_name(), use_sim_time=self._sim_time,
                            rmw=rclpy.get_rmw_implementation_identifier(), recorder=p)
        try:
            self.writer = BagWriter(self.bag_dir, file_name=f'{name}_0.mcap',
                                    allow_other_files=True, compression=p['compression'],
                                    max_chunk_interval_s=p['max_chunk_interval_s'], metadata=meta)
        except FileExistsError:
            raise ConfigError(f'bag_name: {self.bag_dir} already holds a bag (choose another '
                              'bag_name or output_dir)') from None
        except OSError as exc:
            raise ConfigError(f'output_dir: cannot create the bag in {self.bag_dir}: '
                              f'{exc.strerror or exc}') from None
        self._log_times = BatchLogger(self.writer, self._sim_time, CLOCK_TOPIC)
        self._io = io_node(self)
        self.get_logger().info(
            f'recording {self.plan.describe()} into {self.writer.path}'
            f' (log time: {"simulated, from /clock" if self._sim_time else "reception"})')
        self._pub_status = self.create_publisher(DiagnosticArray, RECORDER_STATUS_TOPIC, LOOP_QOS)
        self.guard = GraphGuard(self, p, self._on_intrusion)
        self._discover()
        self._timers = [
            self.create_timer(p['discovery_period_s'], guarded(self, self._discover, 'discovery'),
                              clock=self._steady),
            self.create_timer(p['batch_period_s'], self._drain, clock=self._steady),
        ]
        self.create_timer(p['status_period_s'], self._publish_status, clock=self._steady)

    # --- subscriptions ---------------------------------------------------------------------------
    def _missing(self) -> list[str]:
        """The other topics of ``topics`` not yet subscribed and matched with every publisher."""
        return [t for t in self.plan.others() if (sub := self._subs.get(t)) is None
                or sub.get_publisher_count() < max(1, self.count_publishers(t))]

    def _discover(self) -> None:
        """Subscribe every wanted topic that has publishers now; last_topics once the gate is
        open."""
        found = []
        for topic, _types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self.plan.wanted(topic):
                if (
                    topic == CLOCK_TOPIC
                    and self._sim_time
                    and self._clock_sub is None
                    and topic not in self._subs
                ):
                    infos = self.get_publishers_info_by_topic(topic)
                    if infos:
                        self._clock_sub = self._io.create_subscription(
                            import_message_type(infos[0].topic_type),
                            topic,
                            never,
                            subscription_qos(infos, self._depth),
                            raw=True,
                        )
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if infos:  # subscribers only: QoS and type unknown until a publisher shows
                found.append((topic, infos))
        for topic, infos in found:
            if topic not in self.plan.last:
                self._subscribe(topic, infos)
        missing = self._missing()
        opened = self.plan.look(time.monotonic(), missing,
                                waiting=any(t in self.plan.last for t, _ in found))
        last = ', '.join(sorted(self.plan.last))
        if opened == 'opened':
            self.get_logger().info(f'every other topic of `topics` matched: subscribing {last}')
        elif opened:
            self.get_logger().warning(
                f'{", ".join(missing)}: not matched with a publisher within last_topics_timeout_s'
                f' = {self.plan.timeout_s} s; subscribing {last} anyway (the start of the run may'
                ' be missing from the bag)')
        if self.plan.gate_open:
            for topic, infos in found:
                if topic in self.plan.last:
                    self._subscribe(topic, infos)
        if (not self.plan.ready_logged and self.plan.gate_open and not self._missing()
                and all(t in self._subs for t in self.plan.topics)):
            self.plan.ready_logged = True
            self.get_logger().info(
                f'all {len(self.plan.topics)} topics of `topics` subscribed and matched')

    def _subscribe(self, topic: str, infos) -> None:
        type_name = infos[0].topic_type
        if len({i.topic_type for i in infos}) > 1:
            types = sorted({i.topic_type for i in infos})
            self.get_logger().warning(f'{topic}: publishers of several types {types}; recording '
                                      f'{type_name}')
        try:
            msg_type = import_message_type(type_name)
            schema = message_schema(type_name)
        except (ImportError, AttributeError, LookupError, ValueError) as exc:
            self._skipped.add(topic)
            self.get_logger().error(f'{topic}: cannot record type {type_name}: {exc}')
            return
        type_hash = str(infos[0].topic_type_hash)
        if not type_hash.startswith('RIHS01_'):
            type_hash = schema.type_hash
        self.writer.add_topic(topic, type_name, [offered_qos(i.qos_profile) for i in infos],
                              schema_text=schema.text, type_hash=type_hash)
        self._log_times.add_topic(topic, type_name, schema.text)
        self._subs[topic] = self._io.create_subscription(
            msg_type, topic, never, subscription_qos(infos, self._depth), raw=True)
        if topic == CLOCK_TOPIC and self._clock_sub is not None:
            self._io.destroy_subscription(self._clock_sub)
            self._clock_sub = None
        self.get_logger().info(f'recording {topic} ({type_name}, {len(infos)} publisher(s))')

    # --- writing ---------------------------------------------------------------------------------
    def _drain(self) -> int:
        """Take and write what the subscriptions hold; a write error stops the recording (never
        the process)."""
        if self.state != 'recording':
            return 0
        first = self.written == 0
        try:
            n = self._write_batch()
        except OSError as exc:
            self._stop_recording(exc)
            return 0
        if first and n:   # at once when the run's messages begin (a run can be shorter than
            self._publish_status()          # status_period_s), then every status_period_s
        return n

    def _stop_recording(self, exc: OSError) -> None:
        """The disk refused: drop the subscriptions, say so on the console and the status, keep
        the process."""
        self.state = 'stopped'
        self.error = f'{exc.strerror or exc} ({type(exc).__name__}, errno {exc.errno})'
        for timer in self._timers:
            timer.cancel()
        for sub in list(self._subs.values()) + ([self._clock_sub] if self._clock_sub else []):
            self._io.destroy_subscription(sub)
        self._subs.clear()
        self._clock_sub = None
        log(self, f'RECORDING STOPPED after {self.written} messages: cannot write '
                  f'{self.writer.path}: {self.error}. The run goes on unrecorded; the bag holds '
                  f'what was written before (finalize it with: rvd-bag repair {self.bag_dir})',
            'error')
        self._publish_status()

    def _write_batch(self) -> int:
        batch = []
        for topic, sub in self._subs.items():
            take_received(sub, topic, batch)
        if self._clock_sub is not None:
            take_received(self._clock_sub, None, batch)
        return self._log_times.write(batch) if batch else 0

    @property
    def written(self) -> int:
        return self._log_times.written

    # --- status and intrusions -------------------------------------------------------------------
    def _on_intrusion(self, intrusion) -> None:
        if self.state == 'recording':
            try:
                self.writer.add_metadata(f'intrusion_{len(self.guard.intrusions)}',
                                         {k: str(v) for k, v in intrusion.as_dict().items()})
            except OSError as exc:
                self._stop_recording(exc)
        self._publish_status()

    def _publish_status(self) -> None:
        values = {'state': self.state, 'messages': self.written,
                  'durable_messages': self.writer.durable_messages,  # safe from a SIGKILL from now
                  'topics': len(self._subs), 'path': str(self.writer.path), 'error': self.error,
                  **self.guard.status_values(), 'callback_errors': callback_errors(self)}
        level = ERROR if self.state == 'stopped' else (WARN if self.guard.intrusions else OK)
        text = (f'recording stopped: {self.error}' if self.state == 'stopped'
                else f'{self.state}: {self.written} messages')
        stamp = self._log_times.sim_ns if self._sim_time else time.time_ns()
        self._pub_status.publish(
            status_message(stamp, level, self.get_name(), 'recorder', text, values))

    # --- end -------------------------------------------------------------------------------------
    def close(self, interrupted: bool) -> None:
        if self.writer.closed or self.state == 'closed':
            return
        drained = self._drain()
        try:
            meta = self.writer.close()
        except OSError as exc:
            self.state = 'closed'
            log(self, f'RECORDING STOPPED at its end: the bag could not be finalized: '
                      f'{exc.strerror or exc}; it holds {self.written} messages up to its last '
                      f'complete chunk (finalize it with: rvd-bag repair {self.bag_dir})', 'error')
            self._io.destroy_node()
            return
        self.state = 'closed'
        self._io.destroy_node()
        counts = ', '.join(f'{t["topic_metadata"]["name"]} {t["message_count"]}'
                           for t in meta['topics_with_message_count'])
        usage = resource.getrusage(resource.RUSAGE_SELF)
        log(self, f'bag closed: {meta["message_count"]} messages ({drained} taken at shutdown) in '
                  f'{self.writer.path}: {counts or "no topics"}; '
                  f'cpu {usage.ru_utime + usage.ru_stime:.2f} s')


def main(args=None) -> int:
    sys.exit(run(BagRecorder, 'bag_recorder', args))


if __name__ == '__main__':
    main()
