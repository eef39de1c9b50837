"""Node ``bag_recorder``: records topics as serialized messages into a rosbag2 (Jazzy) MCAP bag.

Subscribes with ``raw=True`` (no deserialization) to every topic of ``topics`` and every topic
matching ``topic_regex`` (``^/rvd/`` by default) as soon as the graph shows a publisher of it,
and writes ``<output_dir>/<bag_name>/<bag_name>_0.mcap`` plus ``metadata.yaml`` with
:class:`rvd.recording.BagWriter`:

* schemas: the ``ros2msg`` text of the installed ``.msg`` files; channel metadata
  ``offered_qos_profiles`` from the publishers' actual QoS (``get_publishers_info_by_topic``;
  DDS does not carry history and depth, so they read ``unknown`` and 0, as rosbag2 records them)
  and ``topic_type_hash`` (the publishers' RIHS01 hash);
* log_time = reception time on the node's clock: with ``use_sim_time`` the simulated time, i.e.
  the last ``/clock`` received before the message, else the DDS reception time; publish_time =
  the message's header stamp (first field a std_msgs/Header or a builtin_interfaces/Time, plain
  CDR), else the log time; the MCAP sequence is the DDS publication sequence number;
* MCAP metadata, written before the first message: ``scenario`` (key ``yaml``: the node's
  scenario parameters as ``ScenarioConfig.to_yaml()``, what :func:`rvd.recording.runs.load_run`
  reads), ``params_file_<i>`` (path and text of each ``--params-file``), ``command_line`` (argv,
  working directory, the launcher's command line, DDS settings), ``software`` (rvd version, git
  commit, Python, rclpy) and ``recorder`` (this node's parameters): a run can be reproduced from
  its bag alone.

Subscriptions are reliable when every publisher is (else best effort), volatile unless every
publisher is transient-local, keep_last ``queue_depth``. A topic seen with subscribers only is
not subscribed until it has a publisher (its QoS is unknown until then).

Completeness at start-up: the topics of ``last_topics`` (``/rvd/relative/truth``) are subscribed
only once every other topic of ``topics`` is subscribed and matched with all its publishers
(checked on two consecutive graph looks), or after ``last_topics_timeout_s``. ``plant_sim`` with
``wait_for_subscribers: 1`` publishes step 0 only when its truth publisher is matched with the
recorder too, i.e. once the recorder hears the estimator and the controller as well.

End: on SIGINT/SIGTERM the messages already received are taken and written, then the bag is
closed (summary, indexes, ``rosbag2`` record, ``metadata.yaml``). The open chunk is written out
at least every ``max_chunk_interval_s`` of wall time, so a SIGKILL loses at most that much;
``rvd-bag repair`` finalizes such a bag.

A failing disk (ENOSPC, EIO) stops the recording, never the process the recorder runs in (with
``compose`` that is the plant's): the subscriptions go, the console and ``/rvd/recorder/status``
(every ``status_period_s``: state, messages, path, error) say the recording stopped, where, and
after how many messages; the bag is left as it is for ``rvd-bag repair``. A publisher on a loop
topic outside the run's description (``rvd_ros.graph_guard``) is written into the bag as an MCAP
metadata record ``intrusion_<n>``.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import resource
import socket
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rvd.params.nodes import RECORDER_PARAMETERS
from rvd.params.scenario import ConfigError
from rvd.recording import BagWriter
from rvd.recording.run_info import (
    leading_stamp_ns,
    params_files,
    qos_from_names,
    software_info,
    starts_with_stamp,
)
from rvd.recording.schemas import message_schema
from rvd.wire.names import CLOCK_TOPIC, RECORDER_STATUS_TOPIC

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .params import read_parameters
from .rclpy_private import parameter_overrides, take
from .runtime import callback_errors, guarded, log, run
from .status import ERROR, OK, WARN, status_message

READY_LOOKS = 2  # consecutive graph looks with everything matched before last_topics


# --- helpers ------------------------------------------------------------------------------------


def import_message_type(type_name: str):
    """The rclpy message class of ``pkg/msg/Type``."""
    package, _, name = type_name.partition('/msg/')
    if not name:
        raise ValueError(f'not a message type: {type_name!r}')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def offered_qos(profile) -> dict:
    """An rclpy QoSProfile (from get_publishers_info_by_topic) in rosbag2 metadata-9 form."""
    return qos_from_names(
        history=profile.history.name,
        depth=profile.depth,
        reliability=profile.reliability.name,
        durability=profile.durability.name,
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name,
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def subscription_qos(infos, depth: int) -> QoSProfile:
    """Reliable unless a publisher is best effort; transient-local only if every publisher is."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def renice_process(increment: int) -> None:
    """Lower the priority of every thread of this process (DDS's included; Linux nice is per
    thread)."""
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.setpriority(
                os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment)
            )
        except OSError:
            pass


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
        self._topics = list(dict.fromkeys(p['topics']))
        self._regex = re.compile(p['topic_regex']) if p['topic_regex'] else None
        self._last = set(p['last_topics'])
        self._depth = p['queue_depth']
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._sim_ns = 0  # simulated time: the last /clock received
        if self._sim_time:
            # The log time comes from the /clock messages this node takes itself, each at its
            # reception; rclpy's TimeSource subscription (a Python callback per /clock, i.e. per
            # step) is not needed: turning use_sim_time off destroys it (the bag records
            # use_sim_time as given).
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        name = p['bag_name'] or datetime.now(timezone.utc).strftime('rvd_%Y%m%d_%H%M%S')
        self.bag_dir = Path(p['output_dir']).expanduser().absolute() / name
        self._subs: dict[str, object] = {}  # recorded topic -> subscription (on the io node)
        self._stamped: dict[str, bool] = {}
        self._clock_sub = None  # /clock for the log time when it is not recorded
        self._skipped: set[str] = set()
        self._gate_open = not self._last
        self._ready_looks = 0
        self._ready_logged = False
        self._gate_since = None
        if p['nice'] and shared_process:
            self.get_logger().warning('nice ignored: this process runs other nodes too (compose)')
        elif p['nice']:
            renice_process(p['nice'])
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.state = 'recording'
        self.error = ''
        self.written = 0
        try:
            self.writer = BagWriter(
                self.bag_dir,
                file_name=f'{name}_0.mcap',
                allow_other_files=True,
                compression=p['compression'],
                max_chunk_interval_s=p['max_chunk_interval_s'],
                metadata=self._run_metadata(scenario_given),
            )
        except FileExistsError:
            raise ConfigError(
                f'bag_name: {self.bag_dir} already holds a bag (choose another bag_name or '
                'output_dir)'
            ) from None
        except OSError as exc:
            raise ConfigError(
                f'output_dir: cannot create the bag in {self.bag_dir}: {exc.strerror or exc}'
            ) from None
        self._io = rclpy.create_node(
            f'{self.get_name()}_io',
            namespace=self.get_namespace(),
            context=self.context,
            start_parameter_services=False,
            enable_rosout=False,
        )
        self.get_logger().info(
            f'recording {", ".join(self._topics) or "-"}'
            f'{f" and /{self._regex.pattern}/" if self._regex else ""} into {self.writer.path}'
            f' (log time: {"simulated, from /clock" if self._sim_time else "reception"})'
        )
        self._pub_status = self.create_publisher(DiagnosticArray, RECORDER_STATUS_TOPIC, LOOP_QOS)
        self.guard = GraphGuard(self, p, self._on_intrusion)
        self._discover()
        self._timers = [
            self.create_timer(
                p['discovery_period_s'],
                guarded(self, self._discover, 'discovery'),
                clock=self._steady,
            ),
            self.create_timer(p['batch_period_s'], self._drain, clock=self._steady),
        ]
        self.create_timer(p['status_period_s'], self._publish_status, clock=self._steady)

    # --- metadata -----------------------------------------------------------------------------
    def _run_metadata(self, scenario_given: bool) -> dict[str, dict[str, str]]:
        argv = list(sys.argv)
        started = datetime.now(timezone.utc).isoformat(timespec='seconds')
        meta = {
            'scenario': {
                'yaml': self.cfg.to_yaml(),
                'source': 'parameters'
                if scenario_given
                else 'defaults (no scenario.* parameter given)',
            },
            'software': software_info(),
            'command_line': {
                'argv': json.dumps(argv),
                'cwd': os.getcwd(),
                'launch_command': self.p['launch_command'],
                'node': self.get_fully_qualified_name(),
                'start_time_utc': started,
                'hostname': socket.gethostname(),
                'use_sim_time': json.dumps(self._sim_time),
                'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', ''),
                'ros_automatic_discovery_range': os.environ.get(
                    'ROS_AUTOMATIC_DISCOVERY_RANGE', ''
                ),
                'rmw_implementation': rclpy.get_rmw_implementation_identifier(),
            },
            'recorder': {k: json.dumps(v) for k, v in self.p.items()},
        }
        for i, f in enumerate(params_files(argv)):
            path = Path(f).expanduser().absolute()
            try:
                meta[f'params_file_{i}'] = {'path': str(path), 'yaml': path.read_text()}
            except OSError as exc:
                meta[f'params_file_{i}'] = {'path': str(path), 'error': str(exc)}
        return meta

    # --- subscriptions ---------------------------------------------------------------------------
    def _wanted(self, topic: str) -> bool:
        return topic in self._topics or (
            self._regex is not None and self._regex.search(topic) is not None
        )

    def _others_matched(self) -> list[str]:
        """The topics of ``topics`` (other than last_topics) not yet subscribed and matched with
        every publisher."""
        missing = []
        for t in self._topics:
            if t in self._last:
                continue
            sub = self._subs.get(t)
            if sub is None or sub.get_publisher_count() < max(1, self.count_publishers(t)):
                missing.append(t)
        return missing

    def _update_gate(self, now: float, waiting: bool) -> None:
        """Open the gate of last_topics once the others are matched (READY_LOOKS looks in a row)
        or on timeout."""
        missing = self._others_matched()
        self._ready_looks = 0 if missing else self._ready_looks + 1
        if waiting and self._gate_since is None:
            self._gate_since = now
        last = ', '.join(sorted(self._last))
        if self._ready_looks >= READY_LOOKS:
            self._gate_open = True
            self.get_logger().info(f'every other topic of `topics` matched: subscribing {last}')
        elif (
            self._gate_since is not None
            and self.p['last_topics_timeout_s'] > 0
            and now - self._gate_since > self.p['last_topics_timeout_s']
        ):
            self._gate_open = True
            self.get_logger().warning(
                f'{", ".join(missing)}: not matched with a publisher within '
                f'last_topics_timeout_s = {self.p["last_topics_timeout_s"]} s; subscribing '
                f'{last} anyway (the start of the run may be missing from the bag)'
            )

    def _discover(self) -> None:
        """Subscribe every wanted topic that has publishers now; last_topics once the gate is
        open."""
        found = []
        for topic, _types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self._wanted(topic):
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
                            _no_callback,
                            subscription_qos(infos, self._depth),
                            raw=True,
                        )
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if infos:  # subscribers only: QoS and type unknown until a publisher shows
                found.append((topic, infos))
        for topic, infos in found:
            if topic not in self._last:
                self._subscribe(topic, infos)
        if not self._gate_open:
            self._update_gate(time.monotonic(), waiting=any(t in self._last for t, _ in found))
        if self._gate_open:
            for topic, infos in found:
                if topic in self._last:
                    self._subscribe(topic, infos)
        if (
            not self._ready_logged
            and self._gate_open
            and not self._others_matched()
            and all(t in self._subs for t in self._topics)
        ):
            self._ready_logged = True
            self.get_logger().info(
                f'all {len(self._topics)} topics of `topics` subscribed and matched'
            )

    def _subscribe(self, topic: str, infos) -> None:
        type_name = infos[0].topic_type
        if len({i.topic_type for i in infos}) > 1:
            self.get_logger().warning(
                f'{topic}: publishers of several types {sorted({i.topic_type for i in infos})}; '
                f'recording {type_name}'
            )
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
        self.writer.add_topic(
            topic,
            type_name,
            [offered_qos(i.qos_profile) for i in infos],
            schema_text=schema.text,
            type_hash=type_hash,
        )
        self._stamped[topic] = starts_with_stamp(schema.text, type_name)
        self._subs[topic] = self._io.create_subscription(
            msg_type, topic, _no_callback, subscription_qos(infos, self._depth), raw=True
        )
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
        try:
            return self._write_batch()
        except OSError as exc:
            self._stop_recording(exc)
            return 0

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
        self.get_logger().error(
            f'RECORDING STOPPED after {self.written} messages: cannot write {self.writer.path}: '
            f'{self.error}. The run goes on unrecorded; the bag holds what was written before '
            f'(finalize it with: rvd-bag repair {self.bag_dir})'
        )
        self._publish_status()

    def _write_batch(self) -> int:
        batch = []
        for topic, sub in self._subs.items():
            _take_all(sub, topic, batch)
        if self._clock_sub is not None:
            _take_all(self._clock_sub, None, batch)
        if not batch:
            return 0
        batch.sort(key=_reception)
        write, stamped, sim = self.writer.write, self._stamped, self._sim_time
        n = 0
        for received, topic, data, sequence in batch:
            if sim and (topic == CLOCK_TOPIC or topic is None):
                t = leading_stamp_ns(data)
                if t is not None:
                    self._sim_ns = t
            if topic is None:
                continue
            log_time = self._sim_ns if sim else received
            stamp = leading_stamp_ns(data) if stamped[topic] else None
            write(topic, data, log_time, log_time if stamp is None else stamp, sequence)
            n += 1
        self.written += n
        return n

    # --- status and intrusions -------------------------------------------------------------------
    def _on_intrusion(self, intrusion) -> None:
        if self.state == 'recording':
            try:
                self.writer.add_metadata(
                    f'intrusion_{len(self.guard.intrusions)}',
                    {k: str(v) for k, v in intrusion.as_dict().items()},
                )
            except OSError as exc:
                self._stop_recording(exc)
        self._publish_status()

    def _publish_status(self) -> None:
        values = {
            'state': self.state,
            'messages': self.written,
            'durable_messages': self.writer.durable_messages,  # safe from a SIGKILL from now on
            'topics': len(self._subs),
            'path': str(self.writer.path),
            'error': self.error,
            **self.guard.status_values(),
            'callback_errors': callback_errors(self),
        }
        level = ERROR if self.state == 'stopped' else (WARN if self.guard.intrusions else OK)
        text = (
            f'recording stopped: {self.error}'
            if self.state == 'stopped'
            else f'{self.state}: {self.written} messages'
        )
        stamp = self._sim_ns if self._sim_time else time.time_ns()
        self._pub_status.publish(
            status_message(stamp, level, self.get_name(), 'recorder', text, values)
        )

    # --- end -------------------------------------------------------------------------------------
    def close(self, interrupted: bool) -> None:
        if self.writer.closed or self.state == 'closed':
            return
        drained = self._drain()
        try:
            meta = self.writer.close()
        except OSError as exc:
            self.state = 'closed'
            log(
                self,
                f'the bag could not be finalized: {exc.strerror or exc}; '
                f'it holds {self.written} messages '
                f'up to its last complete chunk (finalize it with: rvd-bag repair {self.bag_dir})',
            )
            self._io.destroy_node()
            return
        self.state = 'closed'
        self._io.destroy_node()
        counts = ', '.join(
            f'{t["topic_metadata"]["name"]} {t["message_count"]}'
            for t in meta['topics_with_message_count']
        )
        usage = resource.getrusage(resource.RUSAGE_SELF)
        log(
            self,
            f'bag closed: {meta["message_count"]} messages ({drained} taken at shutdown) in '
            f'{self.writer.path}: {counts or "no topics"}; '
            f'cpu {usage.ru_utime + usage.ru_stime:.2f} s',
        )


def _no_callback(_data) -> None:
    """Subscriptions of the io node are never spun: their messages are taken by
    BagRecorder._drain."""


def _reception(item) -> int:
    return item[0]


def _take_all(sub, topic, batch: list) -> None:
    while True:
        try:
            taken = take(sub)
        except Exception:  # noqa: BLE001 - the subscription is gone (shutdown): nothing more to take
            return
        if taken is None:
            return
        data, info = taken
        seq = info.get('publication_sequence_number') or 0
        batch.append(
            (info.get('received_timestamp') or time.time_ns(), topic, data, seq & 0xFFFFFFFF)
        )


def main(args=None) -> int:
    sys.exit(run(BagRecorder, 'bag_recorder', args))


if __name__ == '__main__':
    main()
