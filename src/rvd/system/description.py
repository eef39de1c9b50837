"""The declarative description of a run: which processes, which nodes, their parameters (ROS-free).

One :class:`RunDescription` says everything a run is made of: the scenario, the time
discipline, the controller (a variant of ``adaptive_controller``, the example ``pd`` of
``rvd_example_pd``, or ``external``: none started), the recorder and where it runs
(``composed`` into the plant's process or ``standalone``), every node's parameters, and who may
publish each loop topic (the graph guard's roles). The launcher (:mod:`rvd.system.launcher`)
starts exactly :meth:`RunDescription.processes`; the launch file (``rendezvous.launch.py``)
builds the same description from its arguments; ``docker/compose.yaml`` is checked against it
(``tests/test_docker_files.py``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from rvd.params.guard import GuardConfig
from rvd.params.nodes import DEFAULT_ROLE_NODES, RECORDED_TOPICS, params_file_text, process_sim_time
from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.wire.names import STATUS_TOPIC

PACKAGE = "rvd_ros"
PD_PACKAGE = "rvd_example_pd"
PD_NODE = "pd_controller"
RECORDER = "bag_recorder"
SCENE = "scene_publisher"
VIEW = "live_view"
COMPOSE = "compose"
VARIANT_NODE = "adaptive_controller"
CONTROLLERS = ("adaptive", "pd", "external")     # what --controller names besides the variants
RECORDER_PLACEMENTS = ("composed", "standalone")
VIEW_PLACEMENTS = RECORDER_PLACEMENTS
EXTERNAL_STARTUP_TIMEOUT_S = 600.0               # controller external: how long the plant waits for one


@dataclass(frozen=True)
class ProcessSpec:
    """One OS process of a run: ``ros2 run <package> <executable> [args] --ros-args ...``."""
    name: str                    # the launcher's name for it (its log file: logs/<name>.log)
    package: str
    executable: str
    nodes: tuple                 # the ROS nodes it runs (compose: several)
    args: tuple = ()             # executable arguments before --ros-args
    own_params_file: bool = False   # reads the package's own parameter file (the example PD), not the run's

    @property
    def sim_time(self) -> bool:
        """``-p use_sim_time:=true`` on its command line (rvd.params.nodes.NODE_CLOCKS, one table)."""
        return process_sim_time(self.executable, self.nodes)


@dataclass
class RunDescription:
    """A run: the scenario and every choice that makes its processes and parameter file."""
    cfg: ScenarioConfig
    mode: str = "lockstep"
    speed_factor: float = 1.0
    controller: str = "adaptive"                 # adaptive | pd | external
    record: bool = True
    recorder_placement: str = "composed"
    scene: bool = True                           # scene_publisher in the plant's process (/rvd/scene)
    view: bool = False                           # live_view: the Foxglove WebSocket server
    view_placement: str = "standalone"           # its own process (measured: no cost without a client)
    view_params: dict = field(default_factory=dict)   # live_view's parameters (port, address, ...)
    guard_policy: str = "stop"
    controller_nodes: tuple | None = None        # who may publish /rvd/wrench_cmd (None: by the controller)
    rig_nodes: tuple = ()                        # graph_guard.rig: who may call the state-changing services
    plant: dict = field(default_factory=dict)
    estimator: dict = field(default_factory=dict)
    controller_params: dict = field(default_factory=dict)
    recorder: dict = field(default_factory=dict)
    base: dict = field(default_factory=dict)     # node -> flat values of a user's parameter file (lose to the run's)

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller {self.controller!r}: one of {', '.join(CONTROLLERS)}")
        if self.recorder_placement not in RECORDER_PLACEMENTS:
            raise ValueError(f"recorder placement {self.recorder_placement!r}: composed or standalone")
        if self.view_placement not in VIEW_PLACEMENTS:
            raise ValueError(f"view placement {self.view_placement!r}: composed or standalone")
        self.estimator = {k if k.startswith(("estimator.", "qos_overrides.")) else f"estimator.{k}": v
                          for k, v in self.estimator.items()}

    # --- the nodes ---------------------------------------------------------------------------
    @property
    def controller_node(self) -> str | None:
        return {"adaptive": VARIANT_NODE, "pd": PD_NODE}.get(self.controller)

    @property
    def composed(self) -> bool:
        return self.record and self.recorder_placement == "composed"

    def plant_process_nodes(self) -> tuple:
        """The nodes of the plant's process: plant_sim first (it ends the process), the recorder last (it closes
        after the nodes it records)."""
        return (("plant_sim",) + ((SCENE,) if self.scene else ())
                + ((VIEW,) if self.view and self.view_placement == "composed" else ())
                + ((RECORDER,) if self.composed else ()))

    def processes(self) -> list[ProcessSpec]:
        """The processes in start order: a standalone recorder first, the plant last (it starts the run)."""
        out = []
        if self.record and not self.composed:
            out.append(ProcessSpec(RECORDER, PACKAGE, RECORDER, (RECORDER,)))
        if self.view and self.view_placement == "standalone":
            out.append(ProcessSpec(VIEW, PACKAGE, VIEW, (VIEW,)))
        out.append(ProcessSpec("state_estimator", PACKAGE, "state_estimator", ("state_estimator",)))
        if self.controller == "adaptive":
            out.append(ProcessSpec(VARIANT_NODE, PACKAGE, VARIANT_NODE, (VARIANT_NODE,)))
        elif self.controller == "pd":
            out.append(ProcessSpec(PD_NODE, PD_PACKAGE, PD_NODE, (PD_NODE,), own_params_file=True))
        nodes = self.plant_process_nodes()
        if len(nodes) > 1:
            out.append(ProcessSpec("plant_sim", PACKAGE, COMPOSE, nodes, args=nodes))
        else:
            out.append(ProcessSpec("plant_sim", PACKAGE, "plant_sim", ("plant_sim",)))
        return out

    def role_nodes(self) -> dict[str, list[str]]:
        """Who may publish each role's topics (the ``graph_guard.<role>`` parameters)."""
        roles = {r: list(n) for r, n in DEFAULT_ROLE_NODES.items()}
        if self.controller_nodes is not None:
            roles["controller"] = list(self.controller_nodes)
        else:
            roles["controller"] = [self.controller_node] if self.controller_node else []
        return roles

    # --- the parameters ------------------------------------------------------------------------
    def estimator_values(self) -> dict:
        """state_estimator's parameters: a user's file, then what the caller gave."""
        return {**self.base.get("state_estimator", {}), **self.estimator}

    def plant_values(self) -> dict:
        """plant_sim's parameters: the run's choices, then what the caller gave."""
        p = dict(self.base.get("plant_sim", {}))
        p.update(mode=self.mode, speed_factor=float(self.speed_factor))
        extra = int(self.record) + int(self.scene)      # the recorder's and the scene publisher's readers
        if extra:
            p["wait_for_subscribers"] = extra
        delay = float(self.estimator_values().get("estimator.delay_s", 0.0))
        if delay > 0:
            p["command_lag_s"] = delay                    # lockstep needs the estimator's delay
        if self.controller == "external":
            p["startup_timeout_s"] = EXTERNAL_STARTUP_TIMEOUT_S
        p.update(self.plant)
        return p

    def controller_values(self) -> dict:
        c = dict(self.base.get(VARIANT_NODE, {}))
        delay = float(self.estimator_values().get("estimator.delay_s", 0.0))
        if delay > 0:                                     # a delayed estimate must not count as stale
            c["guard.max_age_s"] = max(GuardConfig().max_age_s, delay + 2 * self.cfg.timing.control_period_s)
        c.update(self.controller_params)
        return c

    def recorder_values(self) -> dict:
        r = dict(self.base.get(RECORDER, {}))
        if self.controller != "adaptive":    # no controller status to wait for (recorded all the same if published)
            r["topics"] = [t for t in RECORDED_TOPICS if t != STATUS_TOPIC]
        r.update(self.recorder)
        return r

    def params_text(self) -> str:
        """The run's parameter file (every node's section; the guard's roles in each)."""
        roles = self.role_nodes()
        common = {"graph_guard.policy": self.guard_policy, **{f"graph_guard.{r}": n for r, n in roles.items()}}
        if self.rig_nodes:
            common["graph_guard.rig"] = list(self.rig_nodes)
        nodes = {"plant_sim": self.plant_values(), "state_estimator": self.estimator_values(),
                 VARIANT_NODE: self.controller_values()}
        if self.record:
            nodes[RECORDER] = self.recorder_values()
        if self.view:
            nodes[VIEW] = dict(self.view_params)
        return params_file_text(self.cfg, nodes, common)

    def label(self) -> str:
        return {"pd": "rvd_example_pd PD", "external": "external controller"}.get(
            self.controller, f"{self.cfg.controller.variant}, gains ({self.cfg.controller.gains})")


def _truthy(text: str, name: str) -> bool:
    if str(text).lower() not in ("true", "false"):
        raise ConfigError(f"{name}: true or false, got {text!r}")
    return str(text).lower() == "true"


def node_sections(doc) -> dict:
    """{node: flat values} of a checked parameter file's node sections (their scenario names left out)."""
    from rvd.params.nodes import flatten_section
    return {node: {k: v for k, v in flatten_section(sec["ros__parameters"] or {}).items()
                   if not k.startswith("scenario")} for node, sec in doc.items() if node != "/**"}


def from_arguments(values: dict) -> RunDescription:
    """The run that ``rendezvous.launch.py`` describes: its launch arguments (strings) over its ``params_file``.

    ``params_file`` gives the scenario and the node sections; ``gains``, ``controller``, ``mode``,
    ``command_lag_s``, ``startup_timeout_s``, ``auto_activate``, ``record``, ``recorder``,
    ``output_dir``, ``bag_name``, ``intrusion_policy``, ``scene``, ``view``, ``view_port``,
    ``view_address``, ``view_placement`` win over what it says. ConfigError naming the argument
    for a bad value.
    """
    from rvd.params.nodes import check_parameter_file
    from rvd.params.scenario import read_parameter_file

    path = values["params_file"]
    doc = read_parameter_file(path)
    cfg = check_parameter_file(doc, path)
    base = node_sections(doc)
    choice = values.get("controller", "full")
    controller = choice if choice in CONTROLLERS else "adaptive"
    over = {"gains": values.get("gains", cfg.controller.gains)}
    if controller == "adaptive":
        over["variant"] = choice
    cfg = cfg.with_overrides(controller=over)
    plant, ctl, rec = {}, {}, {}
    for name, key in (("command_lag_s", "command_lag_s"), ("startup_timeout_s", "startup_timeout_s")):
        if values.get(name, "") != "":
            try:
                plant[key] = float(values[name])
            except ValueError:
                raise ConfigError(f"{name}: a number, got {values[name]!r}") from None
    if controller == "external" and "startup_timeout_s" in plant:
        plant["startup_timeout_s"] = max(plant["startup_timeout_s"], EXTERNAL_STARTUP_TIMEOUT_S)
    if "auto_activate" in values:
        ctl["auto_activate"] = _truthy(values["auto_activate"], "auto_activate")
    for name in ("output_dir", "bag_name"):
        if values.get(name, "") != "":
            rec[name] = values[name]
    view = dict(base.get(VIEW, {}))
    if values.get("view_port", "") != "":
        try:
            view["port"] = int(values["view_port"])
        except ValueError:
            raise ConfigError(f"view_port: an integer, got {values['view_port']!r}") from None
    if values.get("view_address", "") != "":
        view["address"] = values["view_address"]
    return RunDescription(cfg, mode=values.get("mode", "lockstep"), controller=controller,
                          record=_truthy(values.get("record", "true"), "record"),
                          scene=_truthy(values.get("scene", "true"), "scene"),
                          view=_truthy(values.get("view", "false"), "view"),
                          view_placement=values.get("view_placement", "standalone"), view_params=view,
                          recorder_placement=values.get("recorder", "composed"),
                          guard_policy=values.get("intrusion_policy", "stop"), plant=plant, controller_params=ctl,
                          recorder=rec, base=base)
