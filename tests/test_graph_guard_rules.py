"""The graph guard's restart rule (D71) on scripted graphs: what the plant's guard concludes from a
sequence of looks at the command topic, including the looks at which discovery has not yet told
a new endpoint's node name (``_NODE_NAME_UNKNOWN_``). The end-to-end case is
test_ros_faults' SIGKILL restart; this one pins the order of events that made it flag its own
restarted controller under load."""
from dataclasses import dataclass

from rvd.params.nodes import ROLE_TOPICS
from rvd.wire.names import TOPIC_TYPES, WRENCH_TOPIC
from rvd_ros.graph_guard import GraphGuard

UNKNOWN = "_NODE_NAME_UNKNOWN_"


@dataclass
class Info:
    node_name: str
    endpoint_gid: bytes
    node_namespace: str = "/"
    topic_type: str = TOPIC_TYPES[WRENCH_TOPIC]


class _Logger:
    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(text)

    info = warning = error


class ScriptedGraph:
    """The three graph queries the guard makes, answered from the current look's script."""

    def __init__(self):
        self.wrench = []
        self.logger = _Logger()

    def get_publishers_info_by_topic(self, topic):
        return list(self.wrench) if topic == WRENCH_TOPIC else []

    def get_node_names_and_namespaces(self):
        return []

    def get_fully_qualified_name(self):
        return "/plant_sim"

    def get_logger(self):
        return self.logger


def _guard(graph, silent):
    values = {"graph_guard.policy": "off", "graph_guard.period_s": 0.25}
    values.update({f"graph_guard.{role}": [] for role in ROLE_TOPICS})
    values["graph_guard.controller"] = ["adaptive_controller"]
    return GraphGuard(graph, values, time_s=lambda: 0.0, restart_plausible=lambda: silent[0])


OLD = Info("adaptive_controller", b"\x01" * 16)
NEW = Info("adaptive_controller", b"\x02" * 16)
NEW_UNNAMED = Info(UNKNOWN, b"\x02" * 16)


def _run(script):
    """script: (publishers on the command topic, the plant's controller silent) per look."""
    graph, silent = ScriptedGraph(), [False]
    guard = _guard(graph, silent)
    named = []
    for publishers, is_silent in script:
        graph.wrench, silent[0] = publishers, is_silent
        named += guard.look()
    return named


def test_a_restart_that_answers_before_the_graph_names_it_is_not_an_impostor():
    # killed, silent; the new process answers while its endpoint is still unnamed; then named
    # beside the old endpoint (whose lease has not ended); then the old one leaves
    script = [([OLD], False), ([OLD], True), ([OLD, NEW_UNNAMED], True), ([OLD, NEW_UNNAMED], False),
              ([OLD, NEW], False), ([OLD, NEW], False), ([NEW], False)]
    assert _run(script) == []


def test_a_restart_whose_old_endpoint_left_first_is_not_an_impostor():
    script = [([OLD], False), ([OLD], True), ([], True), ([NEW_UNNAMED], False), ([NEW], False)]
    assert _run(script) == []


def test_a_second_publisher_of_the_controllers_name_while_it_answers_is_named_at_once():
    named = _run([([OLD], False), ([OLD], False), ([OLD, NEW], False)])
    assert len(named) == 1 and "impostor" in named[0].why and named[0].gid == NEW.endpoint_gid.hex()


def test_an_impostor_first_seen_unnamed_is_named_once_its_name_is_known():
    named = _run([([OLD], False), ([OLD, NEW_UNNAMED], False), ([OLD, NEW_UNNAMED], False),
                  ([OLD, NEW], False)])
    assert len(named) == 1 and "impostor" in named[0].why


def test_silence_long_after_the_impostor_came_does_not_excuse_it():
    # the impostor is there while the controller answers; the controller then falls silent: the
    # second publisher was not a restart (it came first), and is named at the first named look
    named = _run([([OLD], False), ([OLD, NEW], False), ([OLD, NEW], True)])
    assert len(named) == 1
