"""Scenario configuration: typed dataclasses whose defaults are the paper's §5 scenario.

One source of truth for every number. YAML files use the ROS parameter shape::

    /**:
      ros__parameters:
        scenario:
          orbit: {eccentricity: 0.3, ...}

so the same file configures ``rvd-sim`` and every ROS node. Bad values raise
:class:`ConfigError` naming the field, e.g. ``scenario.spacecraft.mass_kg``.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

import numpy as np

from rvd.base.yamlio import YamlError, dumps
from rvd.params.rules import ConfigError, number, numbers, rule_of  # noqa: F401 (ConfigError: part of this module's face)
from rvd.base.yamlio import load as load_yaml


#: Controller gain presets of the paper, eq. (29) and (30): (K1 diagonal, K2 diagonal).
GAIN_PRESETS = {
    "29": ([0.1, 0.1, 0.1, 5.0, 5.0, 5.0], [1.25, 1.25, 1.25, 5.0, 5.0, 5.0]),
    "30": ([0.2, 0.2, 0.2, 10.0, 10.0, 10.0], [2.5, 2.5, 2.5, 10.0, 10.0, 10.0]),
}
#: The paper's controller and its baselines (frozen by the reference of tests/test_kernel.py) ...
PAPER_VARIANTS = ("full", "robust", "nn", "nominal")
#: ... and every variant: ``anywhere`` docks at any true anomaly (D75-D79).
VARIANTS = PAPER_VARIANTS + ("anywhere",)


@dataclass
class OrbitConfig:
    """Target orbit (§5, D1-D2). Angles [rad]."""
    mu_m3ps2: float = number(3.986e14, positive=True)
    earth_radius_m: float = number(6378137.0, positive=True)
    perigee_altitude_m: float = number(400e3, nonneg=True)
    eccentricity: float = number(0.3, lo=0.0, hi=0.99)
    true_anomaly0_rad: float = 0.0
    raan_rad: float = 0.0
    inclination_rad: float = 0.0
    arg_perigee_rad: float = 0.0


@dataclass
class SpacecraftConfig:
    """Pursuer mass [kg] and inertia [kg m^2] about its CoM in pb: diagonal (3) or row-major (9)."""
    mass_kg: float = number(60.0, positive=True)
    inertia_kgm2: list = numbers([4.350, 4.337, 3.664], lengths=(3, 9))

    def inertia_matrix(self) -> np.ndarray:
        J = np.asarray(self.inertia_kgm2, dtype=float)
        return np.diag(J) if J.size == 3 else J.reshape(3, 3)

    def validate(self, prefix: str) -> None:
        J = self.inertia_matrix()
        if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())) or np.linalg.eigvalsh(J).min() <= 0:
            raise ConfigError(f"{prefix}.inertia_kgm2: must be symmetric positive definite, got {self.inertia_kgm2}")


def _estimate_default():
    return SpacecraftConfig(mass_kg=52.0, inertia_kgm2=[3.0, 6.0, 3.0])


@dataclass
class DisturbanceConfig:
    """§5 disturbances (1 + sin(k n t) + cos(k n t)) * amplitude, pb components (D15)."""
    force_amplitude_N: list = numbers([0.1, 0.2, 0.15], 3)
    torque_amplitude_Nm: list = numbers([0.1, 0.2, 0.15], 3)
    frequency_scale: float = number(1.0, nonneg=True)  # k: multiples of the target's mean motion n


@dataclass
class InitialStateConfig:
    """Relative state at t = 0 (§5; omega in rad/s, D13), pb components."""
    r_m: list = numbers([20.0, 10.0, -10.0], 3)
    v_mps: list = numbers([0.5, -0.5, 0.1], 3)
    sigma: list = numbers([-0.3, -0.4, 0.2], 3)
    omega_radps: list = numbers([0.0, 0.0, 0.0], 3)


@dataclass
class ControllerConfig:
    """Variant (full, robust, nn, nominal, anywhere) and gains: a preset of eq. (29)/(30), or explicit diagonals."""
    variant: str = "full"
    gains: str = "29"
    K1: list = numbers([], lengths=(0, 6), positive=True)  # empty: take the preset
    K2: list = numbers([], lengths=(0, 6), positive=True)

    def validate(self, prefix: str) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(f"{prefix}.variant: must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if self.gains not in GAIN_PRESETS and not (self.K1 and self.K2):
            raise ConfigError(f"{prefix}.gains: unknown preset {self.gains!r} (known: {', '.join(GAIN_PRESETS)})")

    def gain_diagonals(self):
        """(K1, K2) diagonals (6,), explicit values overriding the preset."""
        K1p, K2p = GAIN_PRESETS.get(self.gains, (None, None))
        return (np.array(self.K1 or K1p, dtype=float), np.array(self.K2 or K2p, dtype=float))


@dataclass
class NetworkConfig:
    """RBF network (§2.2, §5; D4-D7).

    Centres: ``nodes`` points uniform on the sphere |y| = iota in R^13 (seeded).
    Spread eta = spread_factor x the median nearest-neighbour distance of the
    centres (the default comes from ``scripts/rbf_sweep.py``, see README).
    gamma1: per-node gains given as k values for k equal blocks of nodes
    (D5). gamma2: one value (times I_12) or 12. The ``anywhere`` variant's centres: the last
    ``phase_nodes`` on the orbit-phase circle, the rest on the sphere in R^14 (D76), adapting with the
    blocks of ``anywhere_gamma1`` in place of ``gamma1`` (D78).
    """
    nodes: int = number(200, positive=True)
    iota: float = number(30.0, positive=True)
    spread_factor: float = number(3.0, positive=True)
    seed: int = number(20190601, nonneg=True)
    gamma1: list = numbers([0.01, 0.1], positive=True)
    gamma2: list = numbers([0.2], lengths=(1, 12), positive=True)
    vartheta: float = number(0.01, nonneg=True)
    varpi: float = number(0.01, positive=True)
    chi_epsilon: float = number(1e-12, positive=True)  # guard of chi/|chi| at chi = 0 (D21)
    phase_nodes: int = number(50, nonneg=True)  # anywhere: centres on the orbit-phase circle (D76)
    phase_spread_factor: float = number(3.0, positive=True)  # anywhere: their spread / their spacing
    anywhere_gamma1: list = numbers([0.01, 0.3], positive=True)  # anywhere: its gamma1 (D78)

    def validate(self, prefix: str) -> None:
        for name in ("gamma1", "anywhere_gamma1"):
            if self.nodes % len(getattr(self, name)):
                raise ConfigError(f"{prefix}.{name}: {len(getattr(self, name))} blocks do not divide "
                                  f"{self.nodes} nodes")

    def gamma1_per_node(self, variant: str = "full") -> np.ndarray:
        """Gamma_1 per node (D5): ``gamma1`` in blocks, ``anywhere_gamma1`` for the anywhere variant (D78)."""
        g = self.anywhere_gamma1 if variant == "anywhere" else self.gamma1
        return np.repeat(np.asarray(g, float), self.nodes // len(g))

    def gamma2_diag(self) -> np.ndarray:
        g = np.asarray(self.gamma2, float)
        return np.full(12, g[0]) if g.size == 1 else g


@dataclass
class SwitchingConfig:
    """Switching function h (Definition 1, D3).

    mode ``region``: one h~(inner, outer, n) per group (|r|, |v|, |sigma|, |omega|, |nu|),
    each bound pair [Omega_n2 bound, Omega_n1 bound], combined as h = 1 - prod(1 - h_g).
    mode ``literal``: the paper's h~(a, b, n) of |y| (identically 1 with iota >= b).
    """
    mode: str = "region"
    order: int = number(2, positive=True)
    r_m: list = numbers([5.0, 15.0], 2, positive=True)
    v_mps: list = numbers([0.5, 1.5], 2, positive=True)
    sigma: list = numbers([0.1, 0.2], 2, positive=True)
    omega_radps: list = numbers([0.1, 0.15], 2, positive=True)
    nu_rad: list = numbers([0.3 * math.pi, 0.8 * math.pi], 2, positive=True)
    literal_ab: list = numbers([5.0, 28.0], 2, positive=True)

    def validate(self, prefix: str) -> None:
        if self.mode not in ("region", "literal"):
            raise ConfigError(f"{prefix}.mode: must be 'region' or 'literal', got {self.mode!r}")
        for name in ("r_m", "v_mps", "sigma", "omega_radps", "nu_rad", "literal_ab"):
            a, b = getattr(self, name)
            if not a < b:
                raise ConfigError(f"{prefix}.{name}: need inner < outer bound, got {[a, b]}")

    def bounds(self) -> np.ndarray:
        """(2, 5) array: row 0 inner (Omega_n2) bounds, row 1 outer (Omega_n1) bounds."""
        return np.array([self.r_m, self.v_mps, self.sigma, self.omega_radps, self.nu_rad], dtype=float).T


@dataclass
class ActuatorConfig:
    """Per-axis actuator limits in pursuer_body: |f_i| <= max_force_N[i] [N], |tau_i| <= max_torque_Nm[i] [N m].

    The defaults never bind in the paper scenario (its peaks are below 90 N and 4 N m); the
    wrench applied is the clipped one, in the in-process loop and in the controller node alike.
    """
    max_force_N: list = numbers([1000.0, 1000.0, 1000.0], 3, positive=True)
    max_torque_Nm: list = numbers([100.0, 100.0, 100.0], 3, positive=True)

    def limits(self) -> np.ndarray:
        return np.array(self.max_force_N + self.max_torque_Nm, dtype=float)


@dataclass
class TimingConfig:
    """Control period and plant step [s] (docs/decisions.md, D19); duration of a run [s]."""
    control_period_s: float = number(0.1, positive=True)
    plant_step_s: float = number(0.01, positive=True)
    duration_s: float = number(200.0, positive=True)

    def validate(self, prefix: str) -> None:
        n = self.control_period_s / self.plant_step_s
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ConfigError(f"{prefix}.control_period_s: must be a whole multiple of plant_step_s "
                              f"({self.control_period_s} / {self.plant_step_s})")
        k = self.duration_s / self.control_period_s
        if k < 1.0 - 1e-9:
            raise ConfigError(f"{prefix}.duration_s: {self.duration_s:g} s is shorter than one control period "
                              f"({self.control_period_s:g} s)")
        if abs(k - round(k)) > 1e-6 * max(1.0, k):
            raise ConfigError(f"{prefix}.duration_s: {self.duration_s:g} s is not a whole number of control "
                              f"periods of {self.control_period_s:g} s")

    @property
    def steps(self) -> int:
        """Control steps K of a run."""
        return int(round(self.duration_s / self.control_period_s))


@dataclass
class DivergenceConfig:
    """When a run has diverged (``rvd.sim.safety.divergence_reason``): the state is not finite, or beyond these.

    Far outside anything a docking approach reaches (the paper's starts 24.5 m away at 0.7 m/s),
    and below where RK4 at 0.01 s stops meaning anything (rates of tens of rad/s).
    """
    max_position_m: float = number(1.0e5, positive=True)
    max_velocity_mps: float = number(1.0e3, positive=True)
    max_rate_radps: float = number(20.0, positive=True)


@dataclass
class ScenarioConfig:
    """The whole scenario; defaults reproduce the paper's §5 with gains (29)."""
    orbit: OrbitConfig = field(default_factory=OrbitConfig)
    spacecraft: SpacecraftConfig = field(default_factory=SpacecraftConfig)
    estimate: SpacecraftConfig = field(default_factory=_estimate_default)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    initial_state: InitialStateConfig = field(default_factory=InitialStateConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    switching: SwitchingConfig = field(default_factory=SwitchingConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    divergence: DivergenceConfig = field(default_factory=DivergenceConfig)

    def validate(self, prefix: str) -> None:
        nc = self.network
        if self.controller.variant == "anywhere" and nc.phase_nodes > nc.nodes:
            raise ConfigError(f"{prefix}.network.phase_nodes: {nc.phase_nodes} is more than the {nc.nodes} nodes "
                              "(controller variant anywhere)")

    # --- dict / YAML ---------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict | None, prefix: str = "scenario") -> "ScenarioConfig":
        """Strict: unknown keys, wrong types, lengths or values raise ConfigError naming the field."""
        return _build(cls, d or {}, prefix)

    def with_overrides(self, **sections) -> "ScenarioConfig":
        """Copy with some fields replaced, e.g. ``with_overrides(controller={"variant": "nn"})``."""
        d = self.to_dict()
        for sec, vals in sections.items():
            if sec not in d:
                raise ConfigError(f"scenario.{sec}: unknown section")
            d[sec].update(vals)
        return ScenarioConfig.from_dict(d)

    def to_yaml(self, node: str = "/**") -> str:
        """YAML in the ROS parameter-file shape."""
        return dumps({node: {"ros__parameters": {"scenario": self.to_dict()}}})

    def flat_parameters(self, prefix: str = "scenario") -> dict[str, Any]:
        """Dotted ROS parameter names -> values, e.g. ``scenario.orbit.eccentricity``."""
        return _flatten(self.to_dict(), prefix)


def _flatten(d: dict, prefix: str) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}.{k}"))
        else:
            out[f"{prefix}.{k}"] = v
    return out


def unflatten(flat: dict[str, Any], prefix: str = "scenario") -> dict:
    """Inverse of flat_parameters for the names under ``prefix.``.

    ConfigError when a name is both a value and a section (``scenario.orbit: 1`` beside
    ``scenario.orbit.eccentricity: 0.1``).
    """
    out: dict = {}
    for name, v in flat.items():
        if not name.startswith(prefix + "."):
            continue
        cur = out
        parts = name[len(prefix) + 1:].split(".")
        for i, p in enumerate(parts[:-1]):
            cur = cur.setdefault(p, {})
            if not isinstance(cur, dict):
                raise ConfigError(f"{prefix}.{'.'.join(parts[:i + 1])}: given both as a value and as a section")
        if isinstance(cur.get(parts[-1]), dict) and not isinstance(v, dict):
            raise ConfigError(f"{name}: given both as a value and as a section")
        cur[parts[-1]] = v
    return out


#: A dataclass's resolved field types, resolved once: resolving them was more than half of a
#: configuration's build (``with_overrides`` 11.1 ms -> 5.0 ms median, docs/benchmarks.md), which a
#: campaign pays for every run.
_hints = functools.cache(get_type_hints)


def _build(cls, d, prefix):
    if not isinstance(d, dict):
        raise ConfigError(f"{prefix}: expected a mapping, got {type(d).__name__}")
    hints = _hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ConfigError(f"{prefix}.{unknown[0]}: unknown key (known: {', '.join(names)})")
    kwargs = {}
    for name, f in names.items():
        if name not in d:
            continue
        if dataclasses.is_dataclass(hints[name]):
            kwargs[name] = _build(hints[name], d[name], f"{prefix}.{name}")
        else:
            kwargs[name] = rule_of(f, hints[name]).check(d[name], f"{prefix}.{name}")
    obj = cls(**kwargs)
    for name, f in names.items():           # the defaults are checked too (a defect, if one fails)
        if name not in d and not dataclasses.is_dataclass(hints[name]):
            rule_of(f, hints[name]).check(getattr(obj, name), f"{prefix}.{name}")
    if hasattr(obj, "validate"):
        obj.validate(prefix)
    return obj


#: Parameters rclpy itself declares or reads; allowed in every section of a parameter file.
ROS_PARAMETERS = ("use_sim_time", "start_type_description_service")


def _is_scenario_key(key: str) -> bool:
    return key == "scenario" or key.startswith("scenario.")


def _is_ros_key(key: str) -> bool:
    return key in ROS_PARAMETERS or key.startswith("qos_overrides.") or key == "qos_overrides"


def parameter_sections(doc: Any, path: str = "<yaml>") -> dict[str, dict]:
    """{node name: its ros__parameters mapping} of a ROS parameter file's document; ConfigError on any other shape."""
    if doc is None:
        raise ConfigError(f"{path}: empty file (expected node sections such as '/**: ros__parameters: ...')")
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(f"{path}: expected a mapping of node names to ros__parameters, got {type(doc).__name__}")
    out = {}
    for node, sec in doc.items():
        if not isinstance(node, str):
            raise ConfigError(f"{path}: section name {node!r} is not a string")
        if not isinstance(sec, dict) or "ros__parameters" not in sec:
            raise ConfigError(f"{path}: section {node!r} has no ros__parameters")
        extra = sorted(set(sec) - {"ros__parameters"})
        if extra:
            raise ConfigError(f"{path}: {node}.{extra[0]}: unknown key beside ros__parameters")
        params = sec["ros__parameters"]
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise ConfigError(f"{path}: {node}.ros__parameters: expected a mapping, got {type(params).__name__}")
        for k in params:
            if not isinstance(k, str):
                raise ConfigError(f"{path}: {node}.ros__parameters: parameter name {k!r} is not a string")
        out[node] = params
    return out


def scenario_section(doc: Any, path: str = "<yaml>") -> dict:
    """Merge the ``scenario`` mappings of every node section of a ROS parameter file (``/**`` first).

    In the ``/**`` section only ``scenario`` (nested or dotted) and ROS's own parameters may
    appear: anything else (``scenaro:``) is an error, never silently the defaults. Node
    sections may hold their node's parameters besides (checked against the node's list by
    ``rvd.params.nodes.check_parameter_file`` and by the node itself).
    """
    sections = parameter_sections(doc, path)
    merged: dict = {}
    for node in sorted(sections, key=lambda n: n != "/**"):
        params = sections[node]
        if node == "/**":
            for k in params:
                if not (_is_scenario_key(k) or _is_ros_key(k)):
                    hint = difflib.get_close_matches(k, ["scenario"], n=1)
                    raise ConfigError(f"{path}: /**.{k}: unknown key in the '/**' section"
                                      f"{f' (did you mean {hint[0]!r}?)' if hint else ''}")
        scen = params.get("scenario", {})
        if scen is None:
            scen = {}
        if not isinstance(scen, dict):
            raise ConfigError(f"{path}: {node}.scenario: expected a mapping, got {type(scen).__name__}")
        # dotted names (scenario.orbit.x: 1) are allowed too, as ROS allows them
        dotted = unflatten({k: v for k, v in params.items() if k.startswith("scenario.")})
        try:
            scen = _deep_merge(scen, dotted, "scenario", twice=f"given twice in section {node!r}")
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        merged = _deep_merge(merged, scen, "scenario")      # a node's section overrides /**
    return merged


def _deep_merge(a: dict, b: dict, prefix: str, twice: str = "") -> dict:
    """``a`` updated by ``b`` recursively; ``twice``: a key both give with different values is that error."""
    out = dict(a)
    for k, v in b.items():
        here = out.get(k)
        if isinstance(v, dict) and isinstance(here, dict):
            out[k] = _deep_merge(here, v, f"{prefix}.{k}", twice)
        elif (isinstance(v, dict)) != (isinstance(here, dict)) and k in out:
            raise ConfigError(f"{prefix}.{k}: given both as a value and as a section")
        elif twice and k in out and here != v:
            raise ConfigError(f"{prefix}.{k}: {twice} with different values ({here!r} and {v!r})")
        else:
            out[k] = v
    return out


def read_parameter_file(path: str | Path) -> Any:
    """The document of a parameter/scenario file (ConfigError naming the file for anything unreadable)."""
    try:
        return load_yaml(path)
    except YamlError as exc:
        raise ConfigError(str(exc)) from None


def load_scenario(path: str | Path | None = None, **overrides) -> ScenarioConfig:
    """Load a scenario from a ROS-parameter YAML file (None: the paper defaults), then apply overrides."""
    d: dict = {}
    if path is not None:
        d = scenario_section(read_parameter_file(path), str(path))
    for sec, vals in overrides.items():
        if not isinstance(d.setdefault(sec, {}), dict):
            raise ConfigError(f"scenario.{sec}: expected a mapping, got {type(d[sec]).__name__}")
        d[sec].update(vals)
    return ScenarioConfig.from_dict(d)
