"""The campaign file: base scenario, runs, seed, dispersions by parameter path, criteria, retained series.

A campaign file (YAML, read by :func:`rvd.base.yamlio.load`)::

    runs: 1000                       # run indices 0 .. runs-1
    seed: 20261215                   # campaign seed: run i's draw depends on (seed, i) only
    base: paper.yaml                 # an rvd-sim --config file (path relative to this file), or inline:
    # base: {/**: {ros__parameters: {scenario: {...}}},
    #        state_estimator: {ros__parameters: {estimator: {...}}}}
    dispersions:                     # parameter path -> distribution (drawn in this order)
      scenario.initial_state.r_m: {dist: box, half_width: 5.0, mode: offset}
      scenario.spacecraft.mass_kg: {dist: uniform, low: 0.9, high: 1.1, mode: scale}
    criteria:                        # column -> bounds; a run meets all of them (default below)
      final_position_error_m: {lt: 0.01}
    retain: {series: [r_norm, sigma_norm, f_norm, tau_norm, h], period_s: 1.0}
    wall_limit_s: 60                 # per run; a run computing longer is recorded as an error
    csv: false                       # also write runs.csv

Parameter paths: ``scenario.<section>.<field>`` (:class:`rvd.params.scenario.ScenarioConfig`),
``estimator.<field>`` (:class:`rvd.params.estimator.EstimatorConfig`) and ``plant_sim.<field>``
(``command_lag_s``, ``timeout_policy``, ``watchdog_periods``): the names of a parameter file.
Every problem is a :class:`rvd.params.scenario.ConfigError` naming it, raised before any run starts.
"""

from __future__ import annotations

import copy
import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvd.base.yamlio import YamlError
from rvd.base.yamlio import load as load_yaml
from rvd.campaign.dists import Distribution, parse_distribution
from rvd.params.loop import LoopConfig, loop_from_parameter_file
from rvd.params.nodes import check_parameter_file
from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.params.rules import POSITIVE, Integer, Number
from rvd.sim.metrics import METRIC_KEYS

#: retain.bags: which runs of a DDS campaign keep their bag (every run is recorded unless none).
RETAIN_BAGS = ("none", "failed", "all")
KEYS = ("runs", "seed", "base", "dispersions", "criteria", "retain", "wall_limit_s", "csv", "name")
DEFAULT_CRITERIA = {
    "final_position_error_m": {"lt": 0.01},
    "final_attitude_error_mrp": {"lt": 1e-3},
    "settle_time_position_0p1m_s": {"le": 120.0},
}
SERIES = ("r_norm", "sigma_norm", "v_norm", "omega_norm", "f_norm", "tau_norm", "h")
DEFAULT_SERIES = ("r_norm", "sigma_norm", "f_norm", "tau_norm", "h")
LOOP_FIELDS = {"command_lag_s": float, "timeout_policy": str, "watchdog_periods": int}
MAX_RUNS = 10_000_000


def metric_columns() -> list[str]:
    """The table's metric columns: rvd-sim's keys, per-axis ones as <key>_0.._2, h_fraction per region."""
    out = []
    for k in METRIC_KEYS:
        if k in ("peak_force_N", "peak_torque_Nm"):
            out += [f"{k}_{i}" for i in range(3)]
        elif k == "h_fraction":
            out += [f"h_fraction_{r}" for r in ("nn_only", "blend", "robust_only")]
        else:
            out.append(k)
    return out


@dataclass(frozen=True)
class Criterion:
    """column OP bound, OP in lt, le, gt, ge; a missing (None) value never meets it."""

    column: str
    op: str
    bound: float

    def met(self, v) -> bool:
        if v is None or not math.isfinite(v):
            return False
        return {"lt": v < self.bound, "le": v <= self.bound, "gt": v > self.bound, "ge": v >= self.bound}[
            self.op
        ]

    def describe(self) -> str:
        return f"{self.column} {dict(lt='<', le='<=', gt='>', ge='>=')[self.op]} {self.bound:g}"


@dataclass(frozen=True)
class Dispersion:
    path: str  # parameter path
    dist: Distribution
    size: int | None  # vector length of the field, None for a scalar

    def columns(self) -> list[str]:
        return [self.path] if self.size is None else [f"{self.path}_{i}" for i in range(self.size)]


@dataclass
class Campaign:
    runs: int
    seed: int
    base_doc: dict  # the base parameter document (rvd-sim --config shape)
    scenario: dict  # ScenarioConfig.to_dict() of the base
    loop: LoopConfig  # estimator and lockstep settings of the base
    dispersions: list[Dispersion]
    criteria: list[Criterion]
    series: tuple[str, ...] = DEFAULT_SERIES
    retain_period_s: float = 1.0
    retain_bags: str = "none"  # over DDS: whose bags stay (none, failed, all; RETAIN_BAGS)
    wall_limit_s: float | None = None
    csv: bool = False
    name: str = "campaign"
    raw: dict = field(default_factory=dict)  # the campaign document as read (base inlined)

    def param_columns(self) -> list[str]:
        return [c for d in self.dispersions for c in d.columns()]

    def seeds_estimator(self) -> bool:
        """Each run gets its own estimator seed (drawn from (seed, i)) when the estimator is used."""
        return self.loop.estimator.active() or any(d.path.startswith("estimator.") for d in self.dispersions)


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file; ConfigError naming the problem."""
    p = Path(path)
    try:
        doc = load_yaml(p)
    except YamlError as exc:
        raise ConfigError(str(exc)) from None
    return parse_campaign(doc, p.parent, str(p))


def parse_campaign(doc: Any, root: Path, name: str = "<campaign>") -> Campaign:
    if not isinstance(doc, dict):
        raise ConfigError(f"{name}: expected a mapping with {', '.join(KEYS)}")
    for k in doc:
        if k not in KEYS:
            hint = difflib.get_close_matches(str(k), KEYS, n=1)
            raise ConfigError(
                f"{name}: {k}: unknown key{f' (did you mean {hint[0]!r}?)' if hint else ''} "
                f"(known: {', '.join(KEYS)})"
            )
    runs = _whole(doc.get("runs", 100), f"{name}: runs", 1, MAX_RUNS)
    seed = _whole(doc.get("seed", 0), f"{name}: seed", 0, 2**63 - 1)
    base_doc = _base_document(doc.get("base"), root, name)
    cfg = check_parameter_file(base_doc, f"{name}: base")      # every node section, by the nodes' own tables
    loop = loop_from_parameter_file(base_doc, f"{name}: base")
    scen = cfg.to_dict()
    disp_doc = doc.get("dispersions") or {}
    if not isinstance(disp_doc, dict):
        raise ConfigError(f"{name}: dispersions: expected a mapping of parameter paths to distributions")
    dispersions = [_dispersion(path, spec, scen, loop, name) for path, spec in disp_doc.items()]
    camp = Campaign(
        runs=runs,
        seed=seed,
        base_doc=base_doc,
        scenario=scen,
        loop=loop,
        dispersions=dispersions,
        criteria=_criteria(doc.get("criteria"), name),
        raw=dict(doc, base=base_doc),
    )
    _retain(doc.get("retain"), camp, name)
    wl = doc.get("wall_limit_s")
    camp.wall_limit_s = None if wl is None else POSITIVE.check(wl, f"{name}: wall_limit_s (seconds per run)")
    if not isinstance(doc.get("csv", False), bool):
        raise ConfigError(f"{name}: csv: expected true or false, got {doc['csv']!r}")
    camp.csv = doc.get("csv", False)
    camp.name = str(doc.get("name", Path(name).stem))
    for d in dispersions:
        _check_support(d, camp, name)
    return camp


# --- parts ------------------------------------------------------------------------------------


def _base_document(base, root: Path, name: str) -> dict:
    if base is None:
        return {"/**": {"ros__parameters": {"scenario": {}}}}
    if isinstance(base, str):
        try:
            doc = load_yaml(root / base)
        except YamlError as exc:
            raise ConfigError(f"{name}: base: {exc}") from None
        return doc
    if isinstance(base, dict):
        return base
    raise ConfigError(
        f"{name}: base: expected a scenario file path or an inline parameter file, got {base!r}"
    )


def resolve(path: str, scenario: dict, loop: LoopConfig, name: str = "<campaign>"):
    """The base value of a parameter path; ConfigError for an unknown path (with the closest names)."""
    parts = path.split(".")
    if parts[0] == "scenario" and len(parts) == 3:
        sec = scenario.get(parts[1])
        if isinstance(sec, dict) and parts[2] in sec:
            return sec[parts[2]]
    elif parts[0] == "estimator" and len(parts) == 2:
        est = loop.node_sections()["state_estimator"]["ros__parameters"]["estimator"]
        if parts[1] in est:
            return est[parts[1]]
    elif parts[0] == "plant_sim" and len(parts) == 2 and parts[1] in LOOP_FIELDS:
        return loop.node_sections()["plant_sim"]["ros__parameters"][parts[1]]
    known = (
        [f"scenario.{s}.{f}" for s, sec in scenario.items() for f in sec]
        + [f"estimator.{f}" for f in loop.node_sections()["state_estimator"]["ros__parameters"]["estimator"]]
        + [f"plant_sim.{f}" for f in LOOP_FIELDS]
    )
    hint = difflib.get_close_matches(path, known, n=1, cutoff=0.5)
    raise ConfigError(
        f"{name}: dispersions: {path}: unknown parameter path"
        f"{f' (did you mean {hint[0]!r}?)' if hint else ''}"
    )


def _dispersion(path, spec, scenario, loop, name) -> Dispersion:
    if not isinstance(path, str):
        raise ConfigError(f"{name}: dispersions: {path!r}: a parameter path must be a string")
    base = resolve(path, scenario, loop, name)
    if path == "estimator.seed":
        raise ConfigError(f"{name}: dispersions: estimator.seed: drawn per run from (seed, run) already")
    size = len(base) if isinstance(base, list) else None
    kind = (
        "str"
        if isinstance(base, str)
        else "int"
        if isinstance(base, int) and not isinstance(base, bool)
        else "num"
    )
    dist = parse_distribution(spec, f"{name}: dispersions: {path}", size, kind)
    if path == "scenario.initial_state.sigma" and dist.kind != "attitude" and dist.mode != "value":
        raise ConfigError(
            f"{name}: dispersions: {path}: an attitude is dispersed with dist: attitude "
            "(a rotation about a random axis) or set with mode: value"
        )
    if dist.kind == "attitude" and path != "scenario.initial_state.sigma":
        raise ConfigError(
            f"{name}: dispersions: {path}: dist attitude applies to scenario.initial_state.sigma only"
        )
    return Dispersion(path, dist, size)


def _criteria(doc, name) -> list[Criterion]:
    doc = DEFAULT_CRITERIA if doc is None else doc
    if not isinstance(doc, dict):
        raise ConfigError(
            f"{name}: criteria: expected a mapping of metric columns to bounds, e.g. "
            "final_position_error_m: {lt: 0.01}"
        )
    cols = metric_columns()
    out = []
    for col, bounds in doc.items():
        if col not in cols:
            hint = difflib.get_close_matches(str(col), cols, n=1)
            raise ConfigError(
                f"{name}: criteria: {col}: not a metric column"
                f"{f' (did you mean {hint[0]!r}?)' if hint else ''} (known: {', '.join(cols)})"
            )
        if not isinstance(bounds, dict) or not bounds:
            raise ConfigError(
                f"{name}: criteria: {col}: expected bounds such as {{lt: 0.01}} (lt, le, gt, ge)"
            )
        for op, b in bounds.items():
            if op not in ("lt", "le", "gt", "ge"):
                raise ConfigError(f"{name}: criteria: {col}.{op}: unknown comparison (lt, le, gt, ge)")
            out.append(Criterion(col, op, Number().check(b, f"{name}: criteria: {col}.{op}")))
    return out


def _retain(doc, camp: Campaign, name) -> None:
    if doc is None:
        return
    if not isinstance(doc, dict) or set(doc) - {"series", "period_s", "bags"}:
        raise ConfigError(f"{name}: retain: expected {{series: [...], period_s: 1.0, bags: none}}")
    bags = doc.get("bags", "none")
    if bags not in RETAIN_BAGS:
        raise ConfigError(f"{name}: retain.bags: one of {', '.join(RETAIN_BAGS)}, got {bags!r}")
    series = doc.get("series", list(DEFAULT_SERIES))
    if (
        not isinstance(series, list)
        or any(s not in SERIES for s in series)
        or len(set(series)) != len(series)
    ):
        raise ConfigError(
            f"{name}: retain.series: a list of distinct names out of {', '.join(SERIES)}, got {series!r}"
        )
    period = POSITIVE.check(doc.get("period_s", 1.0), f"{name}: retain.period_s")
    T = camp.scenario["timing"]["control_period_s"]
    n = period / T
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ConfigError(
            f"{name}: retain.period_s: {period:g} s is not a whole number of control periods of {T:g} s"
        )
    camp.series, camp.retain_period_s, camp.retain_bags = tuple(series), float(period), bags


def _check_support(d: Dispersion, camp: Campaign, name: str) -> None:
    """Every value the distribution can give must be a valid parameter: checked at its support's ends."""
    base = resolve(d.path, camp.scenario, camp.loop)
    for label, value in d.dist.extremes(base):
        try:
            with_values(camp, {d.path: value})
        except ConfigError as exc:
            raise ConfigError(
                f"{name}: dispersions: {d.path}: the distribution can leave the valid range ({label}: {exc})"
            ) from None


def with_values(camp: Campaign, values: dict[str, Any]) -> tuple[ScenarioConfig, LoopConfig]:
    """The base with the parameter paths set to ``values``: (scenario, loop), both validated."""
    from rvd.params.loop import loop_from_dict

    scen = copy.deepcopy(camp.scenario)
    loop = {
        "estimator": loop_estimator_dict(camp.loop),
        "command_lag_s": camp.loop.command_lag_s,
        "timeout_policy": camp.loop.timeout_policy,
        "watchdog_periods": camp.loop.watchdog_periods,
    }
    for path, v in values.items():
        parts = path.split(".")
        if parts[0] == "scenario":
            scen[parts[1]][parts[2]] = v
        elif parts[0] == "estimator":
            loop["estimator"][parts[1]] = v
        else:
            loop[parts[1]] = v
    return ScenarioConfig.from_dict(scen), loop_from_dict(loop, "")


def loop_estimator_dict(loop: LoopConfig) -> dict:
    return dict(loop.node_sections()["state_estimator"]["ros__parameters"]["estimator"])


def _whole(v, name, lo, hi) -> int:
    """An integer of the campaign file in [lo, hi] (a float is not taken: a run count is counted)."""
    if isinstance(v, float):
        raise ConfigError(f"{name}: expected an integer, got {v!r}")
    return Integer(lo=lo, hi=hi).check(v, name)
