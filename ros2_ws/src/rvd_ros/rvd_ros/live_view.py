"""Node ``live_view``: the run's topics served to Foxglove over its WebSocket protocol.

The viewer needs no ROS: open ``ws://127.0.0.1:8765`` in the Foxglove app (or its web link,
printed at start-up). As ``foxglove_bridge`` does, every topic of ``topics`` (default: all of
``rvd.wire.TOPIC_TYPES``: the loop topics, the statuses and ``/rvd/scene``) is one channel with
encoding ``cdr`` and the ``ros2msg`` schema of its type
(:func:`rvd.recording.schemas.message_schema`, the text rosbag2 writes; served with
``foxglove-sdk``), and the messages go out as the bytes they are on the wire, log time = their
header stamp (simulated time). The server advertises the ``time`` capability and sends
the newest stamp as the server time, so Foxglove's clock follows the simulation.

It must not slow the loop: a DDS reader costs the lockstep plant a delivery and a wake-up per
message, so a topic is subscribed only while at least one Foxglove client subscribes to its
channel (the SDK's server listener says when) and the subscriptions belong to a second node,
``live_view_io``, that no executor spins: a timer takes what they hold every
``take_period_s`` (best effort, keep_last ``queue_depth``: a slow view drops, it never holds the
loop back). Before the loop runs (``/rvd/plant/status`` phase past the handshake) it subscribes
nothing but that status, so that it never stands in for a reader the plant waits for.

Hostile input: a port already in use stops the node with exit code 2 and one line naming
``port``; what clients send that the protocol does not allow (garbage, failed handshakes) is
answered by the SDK and counted here (``refused``, logged at a limited rate); a client that
vanishes is an unsubscription; a DDS message larger than ``rvd.wire.MAX_MESSAGE_BYTES`` of its
type is dropped and counted.
"""

from __future__ import annotations

import logging
import sys
import threading

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rvd.base.refusals import Refusals
from rvd.params.nodes import VIEW_PARAMETERS
from rvd.params.scenario import ConfigError
from rvd.recording.run_info import leading_stamp_ns, starts_with_stamp
from rvd.recording.schemas import message_schema
from rvd.system.view import exposed, links
from rvd.wire.codec import WireError, decode_diagnostic_values
from rvd.wire.names import MAX_MESSAGE_BYTES, PLANT_STATUS_TOPIC, TOPIC_TYPES

from .io_node import import_message_type, io_node, never, take_all
from .params import read_parameters
from .runtime import guarded, log, run

BEFORE_THE_LOOP = (
    '',
    'discovery',
    'handshake',
)  # plant phases in which only the plant status is subscribed
MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'


def stamp_reader(type_name: str, schema_text: str):
    """bytes -> stamp [ns] or None: the leading Header/Time, or a MarkerArray's first marker's."""
    if type_name == MARKER_ARRAY:  # uint32 count, then the first Marker's header
        return lambda data: (
            leading_stamp_ns(bytes(data[:4]) + bytes(data[8:16])) if len(data) >= 16 else None
        )
    if starts_with_stamp(schema_text, type_name):
        return leading_stamp_ns
    return lambda data: None


class _Clients:
    """What the server's threads report: subscriptions per topic, clients, refused input."""

    def __init__(self):
        self.lock = threading.Lock()
        self.subscribed: dict[str, int] = {}
        self.refusals = Refusals()
        self.connected = 0

    # foxglove.websocket.ServerListener
    def on_subscribe(self, client, channel) -> None:
        with self.lock:
            self.subscribed[channel.topic] = self.subscribed.get(channel.topic, 0) + 1

    def on_unsubscribe(self, client, channel) -> None:
        with self.lock:
            self.subscribed[channel.topic] = max(0, self.subscribed.get(channel.topic, 0) - 1)

    def wanted(self) -> set[str]:
        with self.lock:
            return {t for t, n in self.subscribed.items() if n > 0}


class _SdkLog(logging.Handler):
    """The SDK's log records: clients registered/unregistered, and what it refused (counted)."""

    def __init__(self, clients: _Clients):
        super().__init__(logging.INFO)
        self.viewers = clients

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        c = self.viewers
        with c.lock:
            if text.startswith('Registered client'):
                c.connected += 1
            elif text.startswith('Unregistered client'):
                c.connected = max(0, c.connected - 1)
            elif record.levelno >= logging.ERROR:
                reason = (
                    'invalid_message'
                    if 'Invalid message' in text
                    else 'handshake_failed'
                    if 'handshake' in text
                    else 'client_error'
                )
                c.refusals.count(reason, text)


class LiveView(Node):
    """A Foxglove WebSocket server fed with raw DDS messages, subscribed on demand."""

    def __init__(self):
        super().__init__('live_view')
        self.cfg, p = read_parameters(self, VIEW_PARAMETERS)
        self.exit_code = None
        import foxglove
        from foxglove import Capability, Channel, Schema

        self.viewers = _Clients()
        self._sdk_log = _SdkLog(self.viewers)
        sdk = logging.getLogger('foxglove')
        sdk.setLevel(logging.INFO)
        sdk.propagate = False
        sdk.addHandler(self._sdk_log)
        logging.getLogger('tungstenite').setLevel(logging.WARNING)
        self._ctx = foxglove.Context()
        self.channels, self._stamp = {}, {}
        for topic in dict.fromkeys(p['topics']):
            s = message_schema(TOPIC_TYPES[topic])
            self._stamp[topic] = stamp_reader(s.name, s.text)
            self.channels[topic] = Channel(
                topic,
                message_encoding='cdr',
                context=self._ctx,
                schema=Schema(name=s.name, encoding=s.encoding, data=s.text.encode()),
            )
        try:
            self.server = foxglove.start_server(
                name='rvd live_view',
                host=p['address'],
                port=p['port'],
                server_listener=self.viewers,
                capabilities=[Capability.Time],
                supported_encodings=['cdr'],
                context=self._ctx,
            )
        except RuntimeError as exc:
            sdk.removeHandler(self._sdk_log)
            raise ConfigError(
                f'port: cannot listen on {p["address"]}:{p["port"]}: {exc} (another live view? '
                'choose another port: demo.sh --view-port N)'
            ) from None
        self.url, self.app_url = links(p['address'], self.server.port)
        log(
            self,
            f'Foxglove live view on {self.url} (open it in the Foxglove app: {self.app_url})'
            + (
                f'; listening on {p["address"]}: reachable from the network, unauthenticated'
                if exposed(p['address'])
                else ''
            ),
        )
        self._qos = QoSProfile(
            reliability=ReliabilityPolicy.BEST_EFFORT,
            history=HistoryPolicy.KEEP_LAST,
            depth=p['queue_depth'],
            durability=DurabilityPolicy.VOLATILE,
        )
        self._io = io_node(self)
        self.subs: dict[str, object] = {}
        self.forwarded = 0
        self.dropped = Refusals()
        self.plant_phase = ''
        self._sim_ns = 0
        self._time_sent = -1
        self._reported = (0, 0)
        self._subscribe(PLANT_STATUS_TOPIC)  # the loop's phase, always (one status per 0.5 s)
        self.create_timer(
            p['take_period_s'],
            guarded(self, self.step, 'live view'),
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )

    # --- subscriptions ----------------------------------------------------------------------
    def _subscribe(self, topic: str) -> None:
        self.subs[topic] = self._io.create_subscription(
            import_message_type(TOPIC_TYPES[topic]), topic, never, self._qos, raw=True
        )

    def _sync(self) -> None:
        """Subscribe what clients want (once the loop runs), drop what no client wants any more."""
        wanted = {t for t in self.viewers.wanted() if t in self.channels}
        if self.plant_phase in BEFORE_THE_LOOP:
            wanted &= {PLANT_STATUS_TOPIC}
        wanted.add(PLANT_STATUS_TOPIC)
        for topic in list(self.subs):
            if topic not in wanted:
                self._io.destroy_subscription(self.subs.pop(topic))
        for topic in wanted - set(self.subs):
            self._subscribe(topic)

    # --- forwarding -------------------------------------------------------------------------
    def step(self) -> int:
        """Take every subscribed message, forward it to the clients; how many were forwarded."""
        self._sync()
        n = 0
        for topic, sub in self.subs.items():
            channel = self.channels.get(topic)
            limit = MAX_MESSAGE_BYTES[TOPIC_TYPES[topic]]
            stamp_of = self._stamp.get(topic, leading_stamp_ns)
            for data in take_all(sub):
                if len(data) > limit:
                    self.dropped.count('oversized', f'{topic}: {len(data)} bytes')
                    continue
                stamp = stamp_of(data)
                if stamp is not None and stamp > self._sim_ns:
                    self._sim_ns = stamp
                if topic == PLANT_STATUS_TOPIC:
                    self._phase_of(data)
                if channel is not None and channel.has_sinks():
                    channel.log(data, log_time=self._sim_ns if stamp is None else stamp)
                    n += 1
        if self._sim_ns != self._time_sent:
            self._time_sent = self._sim_ns
            self.server.broadcast_time(self._sim_ns)
        self.forwarded += n
        self._report()
        return n

    def _phase_of(self, data) -> None:
        try:
            _, values = decode_diagnostic_values(data)
        except WireError as exc:
            self.dropped.count(exc.reason, 'plant status')
            return
        self.plant_phase = values.get('phase', 'running')

    def _report(self) -> None:
        """A line when the clients or the refusals change (the SDK's lines are only counted)."""
        c = self.viewers
        with c.lock:
            now = (c.connected, c.refusals.total)
        if now != self._reported:
            self._reported = now
            log(
                self,
                f'{now[0]} Foxglove client(s) connected; subscribed topics: '
                f'{", ".join(sorted(self.viewers.wanted())) or "none"}'
                + (f'; refused from clients: {c.refusals.summary()}' if now[1] else ''),
            )

    def close(self, interrupted: bool) -> None:
        self.server.stop()
        logging.getLogger('foxglove').removeHandler(self._sdk_log)
        log(
            self,
            f'live view closed: {self.forwarded} messages forwarded'
            + (
                f'; refused from clients: {self.viewers.refusals.summary()}'
                if self.viewers.refusals.total
                else ''
            )
            + (f'; dropped: {self.dropped.summary()}' if self.dropped.total else ''),
        )
        self._io.destroy_node()


def main(args=None) -> int:
    sys.exit(run(LiveView, 'live_view', args))


if __name__ == '__main__':
    main()
