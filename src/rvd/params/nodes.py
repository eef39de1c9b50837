"""The nodes' parameters, without ROS: names, defaults, checks, and the parameter file of a run.

Every node of ``rvd_ros`` reads ``scenario.*`` (exactly ``ScenarioConfig().flat_parameters()``),
the ``graph_guard.*`` parameters every node of a run has (docs/interfaces.md, "Who may
publish"), and its own table below. The ``/**`` section of a parameter file holds the scenario
only; everything else belongs to a node's section. ``rvd_ros.params.read_parameters`` (the rclpy side)
validates a node's overrides against these tables; the launcher writes a run's parameter file
with :func:`params_file_text` and checks a user's file with :func:`check_parameter_file` before
anything starts, so a typo is one clear line, never a silent default.
"""
from __future__ import annotations

import difflib
from dataclasses import MISSING, dataclass, fields
from typing import Any

from rvd.base.yamlio import dumps
from rvd.params.estimator import EstimatorConfig
from rvd.params.guard import GuardConfig
from rvd.params.rules import (NON_NEGATIVE, POSITIVE, Boolean, Choice, Integer, Number, Numbers, Regex, Rule,
                              Text, Texts, rule_of)
from rvd.params.scenario import (
    ROS_PARAMETERS,
    ConfigError,
    ScenarioConfig,
    load_scenario,
    parameter_sections,
    read_parameter_file,
    scenario_section,
    unflatten,
)
from rvd.params.scene import SceneConfig
from rvd.wire.names import (
    CLOCK_TOPIC,
    ESTIMATE_TOPIC,
    ESTIMATOR_STATUS_TOPIC,
    LOOP_TOPICS,
    PLANT_STATUS_TOPIC,
    RECORDER_STATUS_TOPIC,
    SCENE_TOPIC,
    STATUS_TOPIC,
    TARGET_TOPIC,
    TOPIC_TYPES,
    TRUTH_TOPIC,
    WRENCH_TOPIC,
)


@dataclass(frozen=True)
class NodeParameter:
    """One node parameter: default, its rule (:mod:`rvd.params.rules`, the one validator), a description."""
    default: Any
    rule: Rule
    description: str


def field_parameter(f, prefix: str, description: str) -> NodeParameter:
    """A node parameter from a field of a config dataclass: its default and its rule (one source)."""
    default = f.default_factory() if f.default_factory is not MISSING else f.default
    hint = {"float": float, "int": int, "str": str, "list": list, "bool": bool}.get(f.type, f.type)
    return NodeParameter(default, rule_of(f, hint), description)


_NODE_NAMES = Texts(pattern=r"/?[A-Za-z_][A-Za-z0-9_/]*", what="ROS node names")
_KNOWN_TOPICS = Texts(known=tuple(TOPIC_TYPES), what="topics of rvd.wire")
_ADDRESS = Text(pattern=r"[A-Za-z0-9.:_-]+", what="an IP address or host name")
_PORT = Integer(lo=0, hi=65535)
_POSITIVE3 = Numbers(lengths=(3,), item=POSITIVE)
_AXIS = Numbers(lengths=(3,), nonzero=True)
_HALF_ANGLE = Number(lo=0.0, hi=90.0, lo_open=True, hi_open=True)
_COUNT, _POSITIVE_INT = Integer(lo=0), Integer(lo=1)


# --- the tables -----------------------------------------------------------------------------

#: Who may publish each loop topic, by role; every node of a run watches the graph for others
#: (rvd_ros.graph_guard). Role -> the topics its nodes publish.
ROLE_TOPICS = {
    "plant": (CLOCK_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, PLANT_STATUS_TOPIC),
    "estimator": (ESTIMATE_TOPIC, ESTIMATOR_STATUS_TOPIC),
    "controller": (WRENCH_TOPIC, STATUS_TOPIC),
    "recorder": (RECORDER_STATUS_TOPIC,),
    "scene": (SCENE_TOPIC,),
}
DEFAULT_ROLE_NODES = {"plant": ["plant_sim"], "estimator": ["state_estimator"],
                      "controller": ["adaptive_controller"], "recorder": ["bag_recorder"],
                      "scene": ["scene_publisher"]}
#: The clock each node runs on: ``sim`` (the plant's /clock, ``use_sim_time: true``) or ``wall``. One
#: table, read by the run's parameter file (:func:`params_file_text`), the run description's processes
#: (the launcher, the launch file, compose: :func:`process_sim_time`) and the tests. The plant is the
#: clock; the scene and the live view take their times from the stamps they show (a time source would
#: add a /clock reader to their process); the player republishes a bag on the wall clock.
NODE_CLOCKS = {
    "plant_sim": "wall",
    "state_estimator": "sim",
    "adaptive_controller": "sim",
    "bag_recorder": "sim",
    "scene_publisher": "wall",
    "live_view": "wall",
    "bag_player": "wall",
    "run_reset": "wall",
    "pd_controller": "sim",
}


def runs_on_sim_time(node: str) -> bool:
    """True for a node of :data:`NODE_CLOCKS` on simulated time (an unknown node: a third-party
    controller, on simulated time as docs/interfaces.md asks)."""
    return NODE_CLOCKS.get(node, "sim") == "sim"


def process_sim_time(executable: str, nodes: tuple = ()) -> bool:
    """Whether a process's command line sets ``use_sim_time:=true``: a one-node executable by its
    node's clock; ``compose`` never (each node it holds reads its own section of the parameter file)."""
    if executable == "compose":
        return False
    return runs_on_sim_time(nodes[0] if nodes else executable)
GUARD_POLICIES = ("stop", "flag", "off")
#: The services of a run's nodes that change the run: a client of one, held by a node outside the run's
#: roles and its rig, is an intrusion (rvd_ros.graph_guard). ``set_parameters*``: rclpy's own.
STATE_SERVICES = ("enable", "change_state", "reset", "set_parameters", "set_parameters_atomically")

COMMON_PARAMETERS = {
    "graph_guard.policy": NodeParameter(
        "stop", Choice(GUARD_POLICIES),
        "what a publisher outside the run's description on a loop topic causes: stop (the plant applies "
        "the zero wrench and ends the run, exit 5), flag (the run goes on, marked intruded, exit 5), "
        "off (not watched)"),
    "graph_guard.period_s": NodeParameter(0.25, POSITIVE, "wall time [s] between looks at the ROS graph"),
    **{f"graph_guard.{role}": NodeParameter(
        list(names), _NODE_NAMES,
        f"nodes that may publish {', '.join(ROLE_TOPICS[role])}"
        + (" (empty: the one that answers the plant's start-up handshake)" if role == "controller" else ""))
       for role, names in DEFAULT_ROLE_NODES.items()},
    "graph_guard.rig": NodeParameter(
        [], _NODE_NAMES,
        "nodes that may call the run's state-changing services (a hand-over rig, an operator's command line); "
        f"any other node holding a client of one ({', '.join('~/' + s for s in STATE_SERVICES)}) is an "
        "intruder"),
}

_ESTIMATOR_DOC = {
    "position_noise_m": "standard deviation of the position noise per axis [m] (pursuer_body)",
    "attitude_noise_rad": "standard deviation of the attitude noise per axis [rad] (a small rotation)",
    "velocity_noise_mps": "standard deviation of the velocity noise per axis [m/s]",
    "rate_noise_radps": "standard deviation of the body-rate noise per axis [rad/s]",
    "position_bias_m": "constant position bias [m] (3)",
    "attitude_bias_rad": "constant attitude bias, a rotation vector [rad] (3)",
    "velocity_bias_mps": "constant velocity bias [m/s] (3)",
    "rate_bias_radps": "constant body-rate bias [rad/s] (3)",
    "delay_s": "transport delay [s] on the stamps: the sample of t_k goes out with the truth of t_k + delay "
               "(rounded up to a period), keeping its stamp",
    "dropout_probability": "probability that a sample is dropped (never published)",
    "seed": "seed of the noise and dropout generator (~/reset restarts it)",
}
_GUARD_DOC = {
    "max_age_s": "refuse an estimate older than this [s] against the node's (sim) clock",
    "max_position_m": "refuse |r| above this [m]",
    "max_velocity_mps": "refuse |v| above this [m/s]",
    "max_rate_radps": "refuse |omega| above this [rad/s]",
    "quaternion_norm_tol": "refuse a quaternion whose norm differs from 1 by more than this",
    "expected_frame_id": "frame_id an estimate must carry",
    "expected_child_frame_id": "child_frame_id an estimate must carry",
}


def estimator_config(values: dict) -> EstimatorConfig:
    """EstimatorConfig from a node's ``estimator.*`` values (lists as floats)."""
    kw = {}
    for f in fields(EstimatorConfig):
        v = values[f"estimator.{f.name}"]
        kw[f.name] = [float(a) for a in v] if isinstance(v, (list, tuple)) else v
    return EstimatorConfig(**kw)


def guard_config(values: dict) -> GuardConfig:
    """GuardConfig from a node's ``guard.*`` values."""
    return GuardConfig(**{f.name: values[f"guard.{f.name}"] for f in fields(GuardConfig)})


PLANT_PARAMETERS = {
    "mode": NodeParameter("lockstep", Choice(("lockstep", "realtime")),
                          "lockstep: wait for the wrench of each step; realtime: wall-clock timer"),
    "lockstep_timeout_s": NodeParameter(1.0, POSITIVE,
                                        "lockstep: wall time [s] to wait for the wrench of a step"),
    "retransmit_period_s": NodeParameter(0.25, NON_NEGATIVE,
                                         "lockstep: publish the step again when its wrench is this late [s] "
                                         "(a lost message costs a retry, not a timeout; 0: never)"),
    "timeout_policy": NodeParameter("hold_last", Choice(("hold_last", "zero")),
                                    "lockstep: wrench applied after a timeout (last applied one, or zero)"),
    "speed_factor": NodeParameter(1.0, POSITIVE, "realtime: simulated seconds per wall-clock second"),
    "startup_timeout_s": NodeParameter(60.0, POSITIVE,
                                       "wall time [s] to wait for the other nodes and the first wrench"),
    "controller_lost_s": NodeParameter(10.0, POSITIVE,
                                       "lockstep: wall time [s] without a wrench taken after which the run ends "
                                       "(exit 3, `controller lost`): a controller that stopped answering (inactive, "
                                       "killed, hung) never makes the run crawl at one timeout per step"),
    "results_path": NodeParameter("", Text(), ".npz written at the end of the run (empty: none)"),
    "results_fallback_dir": NodeParameter("", Text(), "where the results go when results_path cannot be "
                                                       "written (full disk); empty: the system's temporary "
                                                       "directory"),
    "wait_for_subscribers": NodeParameter(0, _COUNT,
                                          "extra readers (recorders, the scene publisher) truth must be matched "
                                          "with beyond the estimator's, and target and /clock (at least one "
                                          "target reader: the controller's) before step 0 is published"),
    "watchdog_periods": NodeParameter(5, _POSITIVE_INT,
                                      "zero wrench from the N-th consecutive control step without a fresh valid "
                                      "command on, until commands return (flagged on /rvd/plant/status)"),
    "command_lag_s": NodeParameter(0.0, NON_NEGATIVE,
                                   "accept for step k the newest not-yet-applied wrench stamped in "
                                   "[t_k - lag, t_k] (lag rounded up to whole periods; = the estimator delay)"),
    "status_period_s": NodeParameter(0.5, POSITIVE, "wall time [s] between /rvd/plant/status messages"),
}
ESTIMATOR_PARAMETERS = {
    **{f"estimator.{f.name}": field_parameter(f, "estimator", _ESTIMATOR_DOC[f.name])
       for f in fields(EstimatorConfig)},
    "status_period_s": NodeParameter(0.5, POSITIVE, "wall time [s] between /rvd/estimator/status messages"),
}
CONTROLLER_PARAMETERS = {
    "publish_status": NodeParameter(True, Boolean(), "publish /rvd/controller/status after each wrench"),
    "auto_activate": NodeParameter(True, Boolean(), "lifecycle: configure and activate at start-up (false: stay "
                                                   "unconfigured until told by change_state or ~/enable)"),
    **{f"guard.{f.name}": field_parameter(f, "guard", _GUARD_DOC[f.name]) for f in fields(GuardConfig)},
}
#: The loop topics: what bag_recorder records by default (docs/interfaces.md).
RECORDED_TOPICS = list(LOOP_TOPICS)
RECORDER_PARAMETERS = {
    "topics": NodeParameter(list(RECORDED_TOPICS), Texts(),
                            "topics to record; each must have a publisher before last_topics are subscribed"),
    "topic_regex": NodeParameter("^/rvd/|/transition_event$", Regex(),
                                 "also record every topic whose name matches this (re.search; empty: none): "
                                 "by default the run's topics and every lifecycle node's transitions"),
    "output_dir": NodeParameter("runs", Text(), "directory of the bags (relative: to the working directory)"),
    "bag_name": NodeParameter("", Text(), "bag directory <output_dir>/<bag_name>, file <bag_name>_0.mcap "
                                           "(empty: rvd_<UTC start time>)"),
    "compression": NodeParameter("zstd", Choice(("zstd", "lz4", "none")), "MCAP chunk compression"),
    "max_chunk_interval_s": NodeParameter(1.0, POSITIVE, "wall time [s] after which the open chunk is written "
                                                          "out: the most a SIGKILL loses"),
    "queue_depth": NodeParameter(1000, _POSITIVE_INT, "history depth (keep_last) of every subscription"),
    "discovery_period_s": NodeParameter(0.1, POSITIVE, "wall time [s] between looks at the graph for new topics"),
    "batch_period_s": NodeParameter(0.005, POSITIVE, "wall time [s] between takes of what the subscriptions hold "
                                                      "(at most queue_depth messages per topic meanwhile)"),
    "last_topics": NodeParameter([TRUTH_TOPIC], Texts(),
                                 "subscribed only once every other topic of `topics` is subscribed and matched "
                                 "with all its publishers (so a plant waiting for the recorder on them starts "
                                 "with the recorder listening everywhere)"),
    "last_topics_timeout_s": NodeParameter(0.0, NON_NEGATIVE,
                                           "subscribe last_topics anyway after this wall time [s] (0: wait as long "
                                           "as it takes: the bag then holds every message from step 0)"),
    "launch_command": NodeParameter("", Text(), "command line of the launcher, recorded in the bag"),
    "status_period_s": NodeParameter(1.0, POSITIVE, "wall time [s] between /rvd/recorder/status messages "
                                                 "(and one at the first messages written)"),
    "nice": NodeParameter(0, _COUNT, "nice increment of the thread that writes the bag (DDS reception keeps its "
                                     "priority): > 0 lets the loop nodes go first when CPUs are short, at the risk "
                                     "of losing messages when the recorder then falls queue_depth behind"),
}
_SCENE = SceneConfig()
SCENE_PARAMETERS = {
    "period_s": NodeParameter(0.5, POSITIVE, "simulated time [s] between two scenes (the first at t = 0)"),
    "take_period_s": NodeParameter(0.05, POSITIVE, "wall time [s] between takes of the truth and wrench messages"),
    "trail_points": NodeParameter(_SCENE.trail_points, _POSITIVE_INT, "positions kept in the pursuer's trail "
                                                                      "(one per scene)"),
    "target_size_m": NodeParameter(list(_SCENE.target_size_m), _POSITIVE3, "the target's box [m] (target_lvlh)"),
    "pursuer_size_m": NodeParameter(list(_SCENE.pursuer_size_m), _POSITIVE3, "the pursuer's box [m] "
                                                                             "(pursuer_body)"),
    "docking_axis": NodeParameter(list(_SCENE.docking_axis), _AXIS, "docking axis in target_lvlh (a display "
                                                                    "convention: the goal is r = 0, sigma = 0)"),
    "cone_half_angle_deg": NodeParameter(_SCENE.cone_half_angle_deg, _HALF_ANGLE,
                                         "half-angle of the approach cone around the docking axis [deg]"),
    "cone_length_m": NodeParameter(_SCENE.cone_length_m, POSITIVE, "length of the axis and the cone [m]"),
    "force_scale_m_per_N": NodeParameter(_SCENE.force_scale_m_per_N, POSITIVE,
                                         "length of the force arrow per newton [m/N]"),
}
VIEW_PARAMETERS = {
    "port": NodeParameter(8765, _PORT, "TCP port of the Foxglove WebSocket server (Foxglove's default 8765)"),
    "address": NodeParameter("127.0.0.1", _ADDRESS, "address to listen on: 127.0.0.1 keeps the view on this "
                                                    "machine; 0.0.0.0 exposes it (unauthenticated) to the network"),
    "topics": NodeParameter(list(TOPIC_TYPES), _KNOWN_TOPICS, "topics offered to Foxglove (raw CDR, ros2msg "
                                                              "schemas); each is subscribed only while a "
                                                              "client subscribes to it"),
    "take_period_s": NodeParameter(0.05, POSITIVE, "wall time [s] between takes of the subscribed messages"),
    "queue_depth": NodeParameter(1000, _POSITIVE_INT, "history depth (keep_last, best effort) of each "
                                                      "subscription"),
}


def scene_config(values: dict) -> SceneConfig:
    """SceneConfig from scene_publisher's values."""
    return SceneConfig(**{k: tuple(float(a) for a in v) if isinstance(v, list) else v
                          for k, v in values.items() if k in SceneConfig.__dataclass_fields__})


NODE_PARAMETERS = {
    "plant_sim": PLANT_PARAMETERS,
    "state_estimator": ESTIMATOR_PARAMETERS,
    "adaptive_controller": CONTROLLER_PARAMETERS,
    "bag_recorder": RECORDER_PARAMETERS,
    "scene_publisher": SCENE_PARAMETERS,
    "live_view": VIEW_PARAMETERS,
}


# --- validation -----------------------------------------------------------------------------

def check_values(node: str, own: dict[str, NodeParameter], given: dict[str, Any]) -> tuple[ScenarioConfig, dict]:
    """(scenario, {parameter: value}) of ``node`` from its flat overrides; ConfigError naming the first bad one.

    ``given``: every override the node received (the parameter files and ``-p``), flattened
    (``scenario.orbit.eccentricity``). Unknown names are errors. Values of own and common
    parameters are checked; defaults fill the rest.
    """
    table = {**COMMON_PARAMETERS, **own}
    flat, values = {}, {}
    for name, v in given.items():
        if name.startswith("scenario."):
            flat[name] = v
        elif name in table:
            values[name] = v
        elif name not in ROS_PARAMETERS and not name.startswith("qos_overrides."):
            hint = difflib.get_close_matches(name, list(table) + ["scenario"], n=1)
            known = ", ".join(sorted(own)) or "none besides scenario.* and graph_guard.*"
            raise ConfigError(f"{name}: unknown parameter of node {node}"
                              + (f" (did you mean {hint[0]!r}?)" if hint else f" (its own: {known})"))
    cfg = ScenarioConfig.from_dict(unflatten(flat))
    for name, spec in table.items():
        values[name] = checked_value(spec, values.get(name, spec.default), name)
    return cfg, values


def checked_value(spec: NodeParameter, v, label: str):
    """``v`` by ``spec``'s rule (:mod:`rvd.params.rules`; an integer is taken as the float a number
    rule wants); ConfigError ``label: why`` otherwise."""
    return spec.rule.check(v, label)


def flatten_section(params: dict, prefix: str = "") -> dict[str, Any]:
    """A ``ros__parameters`` mapping as dotted names (how rcl hands them to a node)."""
    out = {}
    for k, v in params.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_section(v, name + "."))
        else:
            out[name] = v
    return out


def check_parameter_file(doc: Any, path: str = "<yaml>", nodes=None) -> ScenarioConfig:
    """The scenario of a user's parameter file, after checking every node section it has.

    ``nodes``: the node names the run will start (default: this package's); a section for
    another name is allowed (it is not ours to judge) unless it is a near-miss of one of ours.
    """
    cfg = ScenarioConfig.from_dict(scenario_section(doc, path))
    sections = parameter_sections(doc, path)
    ours = dict(NODE_PARAMETERS) if nodes is None else {n: NODE_PARAMETERS.get(n, {}) for n in nodes}
    for node, params in sections.items():
        if node == "/**":
            continue                                   # the scenario: checked by scenario_section
        if node not in ours:
            near = difflib.get_close_matches(node, list(ours), n=1, cutoff=0.8)
            if near:
                raise ConfigError(f"{path}: section {node!r}: no such node (did you mean {near[0]!r}?)")
            continue
        try:
            check_values(node, ours[node], flatten_section(params))
        except ConfigError as exc:
            raise ConfigError(f"{path}: {node}: {exc}") from None
    return cfg


def load_scenario_checked(path, **overrides) -> ScenarioConfig:
    """``rvd.params.scenario.load_scenario`` after checking every node section of the file too.

    The commands that take a ``--config`` (``rvd-sim``, ``rvd-replay``, ``demo.sh``) read the
    same files, so each refuses a typo in any section, even one only another command uses.
    """
    if path is not None:
        check_parameter_file(read_parameter_file(path), str(path))
    return load_scenario(path, **overrides)


# --- the parameter file of a run ------------------------------------------------------------

def params_file_text(cfg: ScenarioConfig | None = None, node_values: dict[str, dict] | None = None,
                     common: dict | None = None) -> str:
    """A parameter file: ``/**`` = the scenario, then one section per node.

    ``node_values`` overrides the nodes' defaults, e.g. ``{'plant_sim': {'mode': 'realtime'}}``;
    ``common`` the ``graph_guard.*`` values, written into every node's section.
    """
    cfg = cfg or ScenarioConfig()
    node_values = node_values or {}
    shared = {name: p.default for name, p in COMMON_PARAMETERS.items()}
    shared.update(common or {})
    head = {"/**": {"ros__parameters": {"scenario": cfg.to_dict()}}}
    sections = {}
    for node, spec in NODE_PARAMETERS.items():
        vals = {name: p.default for name, p in spec.items()}
        vals.update(shared)
        vals.update(node_values.get(node, {}))
        if runs_on_sim_time(node):
            vals = {"use_sim_time": True, **vals}
        sections[node] = {"ros__parameters": nest(vals)}
    for node, vals in node_values.items():          # nodes of other packages (e.g. a PD controller)
        if node not in sections:
            sections[node] = {"ros__parameters": nest(vals)}
    return dumps(head) + dumps(sections)


def nest(flat: dict) -> dict:
    """``{'guard.max_age_s': 0.5}`` -> ``{'guard': {'max_age_s': 0.5}}`` (how parameter files spell dotted names)."""
    out: dict = {}
    for name, v in flat.items():
        cur = out
        parts = name.split(".")
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[parts[-1]] = v
    return out


SHIPPED_HEADER = ("# Generated by `python -m rvd.params.nodes` from rvd.params.scenario.ScenarioConfig (the paper\n"
                  "# scenario) and the nodes' defaults in rvd/params/nodes.py; do not edit by hand.\n")

if __name__ == "__main__":  # regenerate: python -m rvd.params.nodes > ros2_ws/src/rvd_ros/config/scenario.yaml
    print(SHIPPED_HEADER + params_file_text(), end="")
