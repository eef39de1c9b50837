"""Who is talking: every publisher of a loop topic that the run's description does not name is
an intruder.

rclpy 7.1.6's message info carries no publisher GID, so a message cannot be attributed to its
sender. What ROS 2 does offer is the graph: ``get_publishers_info_by_topic`` names each
publisher's node and GID. Every node of a run builds one :class:`GraphGuard` from its
``graph_guard.*`` parameters (the roles of ``rvd.params.nodes.ROLE_TOPICS``: plant, estimator,
controller, recorder, each a list of node names) and looks at the graph every
``graph_guard.period_s`` (0.25 s): any other publisher of a loop topic — a second ``/clock``, a
rogue ``/rvd/wrench_cmd``, a spoofed estimate, a second node of an allowed name — is named
once on the console (ERROR) and on the node's status, with its GID, and reported to the node
(``on_intrusion``), which applies ``graph_guard.policy``. A controller role given as an empty
list means "the one that answers the start-up handshake": until the plant names it with
:meth:`adopt_controller`, at most one node may publish the controller's topics.

During discovery the graph may know an endpoint before the name of its node
(``_NODE_NAME_UNKNOWN_``); such a publisher is judged once its name is known, or named an
intruder of unknown name if it stays unknown for ``UNKNOWN_GRACE_S`` (a bare DDS participant
publishing on a ROS topic has no ROS node name at all). A second publisher of an allowed node
name is an impostor once both have been there ``DUPLICATE_GRACE_S`` (a node killed and started
again is in the graph twice until its old participant's lease ends), on the command topic at
once unless the plant's controller had fallen silent at a look since the last one that showed
one named publisher per name there (a restart: the new process may answer before the graph
names it, so a look with an endpoint not yet named never ends the restart's grace).
Services are part of the guard: a node outside the run's roles and its rig (``graph_guard.rig``)
that holds a client of a state-changing service of a node of the run
(``rvd.params.nodes.STATE_SERVICES``) is an intruder too
(``get_client_names_and_types_by_node``; the request of a call names no caller in rclpy).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from rvd.params.nodes import ROLE_TOPICS, STATE_SERVICES
from rvd.sim.provenance import intrusion_values
from rvd.wire.names import TOPIC_TYPES, WRENCH_TOPIC

_TOPIC_ROLE = {topic: role for role, topics in ROLE_TOPICS.items() for topic in topics}
_UNKNOWN = "_NODE_NAME_UNKNOWN_"
UNKNOWN_GRACE_S = 5.0  # a loaded machine can take seconds to tell a new node's name
#: Two publishers of one node name on a loop topic are an impostor only if both last longer than
#: a killed process stays in the graph (the participant lease of config/fastdds_discovery.xml, 4 s,
#: and a margin) ...
DUPLICATE_GRACE_S = 6.0
#: ... except on the command topic, watched by the plant: there a second publisher of the
#: controller's name is an impostor at once, unless the plant says a restart is plausible (its
#: controller fell silent before the second one appeared: D71).


@dataclass(frozen=True)
class Intrusion:
    """A publisher the run's description does not name."""

    topic: str
    node: str  # fully qualified node name of the publisher
    gid: str  # hex
    topic_type: str
    t_s: float  # the node's clock [s] when it was named
    why: str
    looks_before: int = 0  # looks that showed it (named) before the one that named it


    def as_dict(self) -> dict:
        return {
            "topic": self.topic,
            "node": self.node,
            "gid": self.gid,
            "type": self.topic_type,
            "t_s": self.t_s,
            "why": self.why,
            "looks_before": self.looks_before,
        }

    def text(self) -> str:
        gid = f" (gid {self.gid[:16]}…)" if self.gid else ""
        return f"{self.node}{gid} on {self.topic}: {self.why}"


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def _matches(fqn: str, allowed: list[str]) -> bool:
    short = fqn.rsplit("/", 1)[-1]
    return any((a == fqn) if a.startswith("/") else (a == short) for a in allowed)


class GraphGuard:
    """Looks at the publishers of every loop topic; reports those outside the roles (once each)."""

    def __init__(self, node, values: dict, on_intrusion=None, time_s=None, restart_plausible=None):
        self.node = node
        self._time_s = time_s or (lambda: node.get_clock().now().nanoseconds / 1e9)
        self._restart_plausible = restart_plausible  # the plant's: its controller fell silent
        self.policy = values["graph_guard.policy"]
        self.roles = {role: list(values[f"graph_guard.{role}"]) for role in ROLE_TOPICS}
        self.rig = list(values.get("graph_guard.rig", []))
        self.publishers: dict[str, list[str]] = {}  # topic -> its publishers' nodes, last look
        self.intrusions: list[Intrusion] = []
        self._seen: set[tuple[str, str]] = set()
        self._looks = 0  # looks done
        self._first_look: dict[str, int] = {}  # gid -> the first look that showed it, named
        self._node_first_look: dict[str, int] = {}  # node outside the run -> first look of it
        # gid -> wall time its node name was first unknown / it was first a second one of its name
        self._unknown_since: dict[str, float] = {}
        self._duplicate_since: dict[str, float] = {}
        self._adopt = False  # the plant waits to learn its controller's name
        # the plant's controller fell silent at a look since the last one that showed one publisher
        # of its name on the command topic: a second one then is plausibly its restart (D71)
        self._silent_since_single = True
        self._on_intrusion = on_intrusion
        if self.policy != "off":
            self._timer = node.create_timer(
                values["graph_guard.period_s"], self.look, clock=_steady()
            )

    def adopt_controller(self) -> str | None:
        """The plant's handshake was answered: the one node publishing the controller's topic is
        the controller.

        Returns its name once the graph knows it (until then the at-most-one rule stands and a
        later look adopts it); None when the role was named already or several publish.
        """
        self._adopt = not self.roles["controller"]
        return self._try_adopt()

    def _try_adopt(self) -> str | None:
        if not self._adopt:
            return None
        topic = ROLE_TOPICS["controller"][0]
        infos = self.node.get_publishers_info_by_topic(topic)
        names = {_fqn(i.node_namespace, i.node_name) for i in infos}
        if len(names) != 1 or any(i.node_name == _UNKNOWN for i in infos):
            return None  # not yet known, or not one: the guard's rules decide
        self._adopt = False
        self.roles["controller"] = [names.pop()]
        self.node.get_logger().info(f"the controller of this run: {self.roles['controller'][0]}")
        return self.roles["controller"][0]

    def look(self) -> list[Intrusion]:
        """One look at the graph; the new intrusions (also reported to ``on_intrusion``)."""
        self._try_adopt()
        new = []
        now = self._time_s()
        wall = time.monotonic()
        look = self._looks
        self._looks += 1
        silent = self._restart_plausible is not None and self._restart_plausible()
        self._silent_since_single = self._silent_since_single or silent
        for topic, role in _TOPIC_ROLE.items():
            allowed = self.roles[role]
            infos = self.node.get_publishers_info_by_topic(topic)
            per_node: dict[str, int] = {}
            for info in infos:
                fqn = _fqn(info.node_namespace, info.node_name)
                gid = bytes(info.endpoint_gid).hex()
                why = None
                if info.node_name == _UNKNOWN:
                    first = self._unknown_since.setdefault(gid, wall)
                    if wall - first < UNKNOWN_GRACE_S:
                        continue  # discovery has not told its node's name yet
                    why = f"a publisher of no known ROS node for {UNKNOWN_GRACE_S:g} s"
                first_look = self._first_look.setdefault(gid, look)  # shown with a name, or none
                per_node[fqn] = per_node.get(fqn, 0) + 1
                if why:
                    pass
                elif info.topic_type != TOPIC_TYPES[topic]:
                    why = f"type {info.topic_type}, the interface is {TOPIC_TYPES[topic]}"
                elif allowed and not _matches(fqn, allowed):
                    why = f"not a {role} of this run ({', '.join(allowed)})"
                elif per_node[fqn] > 1:
                    first = self._duplicate_since.setdefault(gid, wall)
                    quick = topic == WRENCH_TOPIC and self._restart_plausible is not None
                    if quick and not self._silent_since_single:
                        why = f"a second publisher of {fqn}, the first answering (an impostor)"
                    elif wall - first < DUPLICATE_GRACE_S:
                        continue  # maybe a restarted node whose old self has not left yet
                    else:
                        why = (f"a second publisher of node {fqn} for {DUPLICATE_GRACE_S:g} s "
                               "(two nodes of one name)")
                elif not allowed and len(per_node) > 1:
                    why = f"a second {role} (this run has one: {next(iter(per_node))})"
                if why and (topic, gid) not in self._seen:
                    self._seen.add((topic, gid))
                    new.append(
                        Intrusion(topic, fqn, gid, info.topic_type, now, why, look - first_look)
                    )
            # an endpoint whose node the graph cannot name yet is "" (it tells no one's provenance)
            self.publishers[topic] = [
                "" if i.node_name == _UNKNOWN else _fqn(i.node_namespace, i.node_name)
                for i in infos
            ]
            named = self.publishers[topic]
            if (topic == WRENCH_TOPIC and named and all(named) and len(set(named)) == len(named)
                    and not silent):
                # one endpoint per name (a rig's two controllers too), every one named: an
                # endpoint not yet named may be the restart that is answering already
                self._silent_since_single = False
        new += self._service_clients(now, look)
        for i in new:
            self.intrusions.append(i)
            self.node.get_logger().error(
                f"INTRUDER on the loop: {i.text()} (graph_guard.policy: {self.policy})"
            )
            if self._on_intrusion is not None:
                self._on_intrusion(i)
        return new

    def _service_clients(self, now: float, look: int) -> list:
        """Nodes outside the run's roles and its rig holding a client of a state-changing service
        of a node of the run (``~/enable``, ``~/change_state``, ``~/reset``, ...)."""
        ours = self.run_nodes()
        if not ours:
            return []
        wanted = {f'/{n.lstrip("/")}/{s}' for n in ours for s in STATE_SERVICES}
        me = self.node.get_fully_qualified_name()
        new = []
        for name, namespace in self.node.get_node_names_and_namespaces():
            fqn = _fqn(namespace, name)
            if fqn == me or _matches(fqn, ours) or _matches(fqn, self.rig):
                continue
            first = self._node_first_look.setdefault(fqn, look)  # the node in the graph since
            try:
                clients = self.node.get_client_names_and_types_by_node(name, namespace)
            except Exception:  # noqa: BLE001 - the node left between the two graph queries
                continue
            for service, types in clients:
                if service in wanted and (service, fqn) not in self._seen:
                    self._seen.add((service, fqn))
                    why = (f"holds a client of {service}, a state-changing service of the run "
                           "(not a node of the run or of its rig: graph_guard.rig)")
                    new.append(Intrusion(service, fqn, "", ",".join(types), now, why,
                                         look - first))
        return new

    def run_nodes(self) -> list[str]:
        """The nodes of the run's roles as named so far (the controller once adopted)."""
        return [n for names in self.roles.values() for n in names]

    def status_values(self) -> dict:
        """For the node's status: how many, and the first few by name."""
        return intrusion_values((i.node, i.topic) for i in self.intrusions)


def _steady():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
