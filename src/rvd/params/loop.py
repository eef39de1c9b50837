"""The node settings that change a run's result, in a parameter file beside the scenario (ROS-free).

A run over DDS is the scenario (``/**: scenario``) plus what ``state_estimator`` and ``plant_sim``
are told: the estimator's error model (``state_estimator: estimator.*``) and the lockstep rules
(``plant_sim: command_lag_s``, ``timeout_policy``, ``watchdog_periods``). :class:`LoopConfig` holds
them for the in-process loop, so that one parameter file means the same run to ``rvd-sim``,
``rvd-mc extract`` and ``demo.sh``. Every value is checked by the nodes' own rules
(:mod:`rvd.params.nodes`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any



from rvd.params.estimator import EstimatorConfig
from rvd.params.nodes import ESTIMATOR_PARAMETERS, PLANT_PARAMETERS, checked_value, estimator_config
from rvd.base.yamlio import dumps
from rvd.params.scenario import ConfigError, parameter_sections, unflatten

#: The plant parameters that change the in-process loop (their defaults and checks: PLANT_PARAMETERS).
PLANT_KEYS = ("command_lag_s", "timeout_policy", "watchdog_periods")


@dataclass
class LoopConfig:
    """Estimator errors and the plant's lockstep rules of a run (defaults: the nodes' defaults).

    ``command_lag_s`` None: the estimator delay (what the launcher sets).
    """
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    command_lag_s: float | None = None
    timeout_policy: str = "hold_last"
    watchdog_periods: int = 5

    def active(self) -> bool:
        """True when the run differs from the truth loop of ``run_closed_loop``."""
        return self.estimator.active() or bool(self.command_lag_s)

    def lag_s(self) -> float:
        return self.estimator.delay_s if self.command_lag_s is None else float(self.command_lag_s)

    def node_sections(self) -> dict:
        """The ``state_estimator`` and ``plant_sim`` sections of a parameter file for this loop."""
        est = {
            k: (list(v) if isinstance(v, list) else v) for k, v in dataclasses.asdict(self.estimator).items()
        }
        return {
            "state_estimator": {"ros__parameters": {"estimator": est}},
            "plant_sim": {
                "ros__parameters": {
                    "command_lag_s": self.lag_s(),
                    "timeout_policy": self.timeout_policy,
                    "watchdog_periods": self.watchdog_periods,
                }
            },
        }

    def to_yaml(self) -> str:
        return dumps(self.node_sections())


def _name(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _checked(table: dict, param: str, v, label: str):
    """``v`` checked by the node table's own rule for ``param`` (rvd.params.nodes: one validator)."""
    return checked_value(table[param], v, label)


def estimator_from_dict(d: dict, prefix: str = "estimator") -> EstimatorConfig:
    """Strict EstimatorConfig: unknown names, wrong types or ranges raise ConfigError naming the field."""
    if not isinstance(d, dict):
        raise ConfigError(f"{prefix}: expected a mapping, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(EstimatorConfig)}
    values = {n: spec.default for n, spec in ESTIMATOR_PARAMETERS.items() if n.startswith("estimator.")}
    for k, v in d.items():
        if k not in names:
            raise ConfigError(f"{_name(prefix, k)}: unknown key (known: {', '.join(sorted(names))})")
        values[f"estimator.{k}"] = _checked(ESTIMATOR_PARAMETERS, f"estimator.{k}", v, _name(prefix, k))
    return estimator_config(values)


def loop_from_dict(d: dict, prefix: str = "loop") -> LoopConfig:
    """LoopConfig from ``{estimator: {...}, command_lag_s, timeout_policy, watchdog_periods}`` (strict)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{prefix or 'loop'}: expected a mapping, got {type(d).__name__}")
    known = ("estimator",) + PLANT_KEYS
    for k in d:
        if k not in known:
            raise ConfigError(f"{_name(prefix, k)}: unknown key (known: {', '.join(known)})")
    plant = {k: _checked(PLANT_PARAMETERS, k, d[k], _name(prefix, k)) for k in PLANT_KEYS
             if d.get(k) is not None}
    est = estimator_from_dict(d.get("estimator") or {}, _name(prefix, "estimator"))
    return LoopConfig(est, plant.get("command_lag_s"), plant.get("timeout_policy", "hold_last"),
                      plant.get("watchdog_periods", 5))


def loop_from_parameter_file(doc: Any, path: str = "<yaml>") -> LoopConfig:
    """The LoopConfig of a parameter file's ``state_estimator`` and ``plant_sim`` sections (or defaults).

    Only the names above are read; the nodes check their other parameters themselves.
    """
    sections = parameter_sections(doc, path)
    d: dict = {}
    est_params = sections.get("state_estimator", {})
    est = unflatten({k: v for k, v in est_params.items() if k.startswith("estimator.")}, "estimator")
    nested = est_params.get("estimator")
    if nested is not None:
        if not isinstance(nested, dict):
            raise ConfigError(f"{path}: state_estimator.estimator: expected a mapping")
        est = {**nested, **est}
    if est:
        d["estimator"] = est
    plant = sections.get("plant_sim", {})
    for k in PLANT_KEYS:
        if k in plant:
            d[k] = plant[k]
    try:
        return loop_from_dict(d, "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_loop(path) -> LoopConfig:
    """The LoopConfig of a parameter file (None: the defaults, the truth loop)."""
    from rvd.params.scenario import read_parameter_file

    if path is None:
        return LoopConfig()
    return loop_from_parameter_file(read_parameter_file(path), str(path))
