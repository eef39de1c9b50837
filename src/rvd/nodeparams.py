"""The node settings that change a run's result, in a parameter file beside the scenario (ROS-free).

A run over DDS is the scenario (``/**: scenario``) plus what ``state_estimator`` and ``plant_sim``
are told: the estimator's error model (``state_estimator: estimator.*``) and the lockstep rules
(``plant_sim: command_lag_s``, ``timeout_policy``, ``watchdog_periods``). :class:`LoopConfig` holds
them for the in-process loop, so that one parameter file means the same run to ``rvd-sim``,
``rvd-mc extract`` and ``demo.sh``. The nodes check the same names and ranges (``rvd_ros.params``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import yaml

from .config import ConfigError, parameter_sections, unflatten
from .estimation import EstimatorConfig

TIMEOUT_POLICIES = ("hold_last", "zero")
_VECTORS = ("position_bias_m", "attitude_bias_rad", "velocity_bias_mps", "rate_bias_radps")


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
        return yaml.safe_dump(self.node_sections(), sort_keys=False)


def _name(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def estimator_from_dict(d: dict, prefix: str = "estimator") -> EstimatorConfig:
    """Strict EstimatorConfig: unknown names, wrong types or ranges raise ConfigError naming the field."""
    if not isinstance(d, dict):
        raise ConfigError(f"{prefix}: expected a mapping, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(EstimatorConfig)}
    kw: dict[str, Any] = {}
    for k, v in d.items():
        name = _name(prefix, k)
        if k not in names:
            raise ConfigError(f"{name}: unknown key (known: {', '.join(sorted(names))})")
        if k in _VECTORS:
            if (
                not isinstance(v, (list, tuple))
                or len(v) != 3
                or not all(_is_number(a) and math.isfinite(a) for a in v)
            ):
                raise ConfigError(f"{name}: must be a list of 3 finite numbers, got {v!r}")
            kw[k] = [float(a) for a in v]
        elif k == "seed":
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"{name}: must be an integer >= 0, got {v!r}")
            kw[k] = v
        elif k == "dropout_probability":
            if not _is_number(v) or not 0.0 <= v < 1.0:
                raise ConfigError(f"{name}: must be a probability in [0, 1), got {v!r}")
            kw[k] = float(v)
        else:
            if not _is_number(v) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"{name}: must be a number >= 0, got {v!r}")
            kw[k] = float(v)
    return EstimatorConfig(**kw)


def loop_from_dict(d: dict, prefix: str = "loop") -> LoopConfig:
    """LoopConfig from ``{estimator: {...}, command_lag_s, timeout_policy, watchdog_periods}`` (strict)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{prefix or 'loop'}: expected a mapping, got {type(d).__name__}")
    known = ("estimator", "command_lag_s", "timeout_policy", "watchdog_periods")
    for k in d:
        if k not in known:
            raise ConfigError(f"{_name(prefix, k)}: unknown key (known: {', '.join(known)})")
    lag = d.get("command_lag_s")
    if lag is not None and (not _is_number(lag) or not math.isfinite(lag) or lag < 0):
        raise ConfigError(f"{_name(prefix, 'command_lag_s')}: must be a number >= 0, got {lag!r}")
    policy = d.get("timeout_policy", "hold_last")
    if policy not in TIMEOUT_POLICIES:
        raise ConfigError(
            f"{_name(prefix, 'timeout_policy')}: must be one of {', '.join(TIMEOUT_POLICIES)}, got {policy!r}"
        )
    wd = d.get("watchdog_periods", 5)
    if isinstance(wd, bool) or not isinstance(wd, int) or wd < 1:
        raise ConfigError(f"{_name(prefix, 'watchdog_periods')}: must be an integer >= 1, got {wd!r}")
    est = estimator_from_dict(d.get("estimator") or {}, _name(prefix, "estimator"))
    return LoopConfig(est, None if lag is None else float(lag), policy, wd)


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
    for k in ("command_lag_s", "timeout_policy", "watchdog_periods"):
        if k in plant:
            d[k] = plant[k]
    try:
        return loop_from_dict(d, "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def load_loop(path) -> LoopConfig:
    """The LoopConfig of a parameter file (None: the defaults, the truth loop)."""
    from .config import read_parameter_file

    if path is None:
        return LoopConfig()
    return loop_from_parameter_file(read_parameter_file(path), str(path))
