"""ROS parameters of the nodes: the scenario (``scenario.*``) plus each node's own.

Every node reads a parameter file (``--ros-args --params-file F``) of the shape
``node_name: ros__parameters: ...`` (``/**`` applies to all nodes). The names
under ``scenario.`` are exactly ``ScenarioConfig().flat_parameters()``; they are
rebuilt with ``ScenarioConfig.from_dict(unflatten(...))``, which is strict. Any
unknown name or bad value raises :class:`rvd.config.ConfigError` naming the
parameter; the node's ``main`` turns that into a message and a non-zero exit.

All parameters are declared read-only (they are read once at start-up) with
dynamic typing, so ``400000`` and ``400000.0`` are both accepted where the
scenario wants a number. ROS parameter files cannot type an empty list
(``K1: []`` arrives as "not set"): it is read as the empty list.

rclpy is imported only inside :func:`read_parameters`, so the launcher can use
:func:`params_file_text` without ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import yaml

from rvd.config import ConfigError, ScenarioConfig, unflatten

#: Parameters rclpy itself declares or reads; allowed on every node.
ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service')


@dataclass(frozen=True)
class NodeParameter:
    """One node parameter: default, a check returning an error text (or None), a description."""
    default: Any
    check: Callable[[Any], str | None]
    description: str


def _choice(*options):
    return lambda v: None if v in options else f"must be one of {', '.join(options)}, got {v!r}"


def _positive(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        return f'must be a number > 0, got {v!r}'
    return None


def _string(v):
    return None if isinstance(v, str) else f'must be a string, got {v!r}'


def _boolean(v):
    return None if isinstance(v, bool) else f'must be true or false, got {v!r}'


PLANT_PARAMETERS = {
    'mode': NodeParameter('lockstep', _choice('lockstep', 'realtime'),
                          'lockstep: wait for the wrench of each step; realtime: wall-clock timer'),
    'lockstep_timeout_s': NodeParameter(1.0, _positive,
                                        'lockstep: wall time [s] to wait for the wrench of a step'),
    'timeout_policy': NodeParameter('hold_last', _choice('hold_last', 'zero'),
                                    'lockstep: wrench applied after a timeout (last applied one, or zero)'),
    'speed_factor': NodeParameter(1.0, _positive, 'realtime: simulated seconds per wall-clock second'),
    'startup_timeout_s': NodeParameter(60.0, _positive,
                                       'wall time [s] to wait for the other nodes and the first wrench'),
    'results_path': NodeParameter('', _string, '.npz written at the end of the run (empty: none)'),
}
ESTIMATOR_PARAMETERS: dict[str, NodeParameter] = {}
CONTROLLER_PARAMETERS = {
    'publish_status': NodeParameter(True, _boolean, 'publish /rvd/controller/status after each wrench'),
}


def read_parameters(node, own: dict[str, NodeParameter]) -> tuple[ScenarioConfig, dict[str, Any]]:
    """(scenario, {own parameter: value}) of ``node``; declares them all; ConfigError on any bad one.

    The overrides come from rclpy's ``Node._parameter_overrides`` (the parsed
    parameter files and ``-p`` arguments): reading them before declaring is what
    lets an unknown name be reported instead of silently ignored.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    def override_value(p):
        return [] if p.type_ == Parameter.Type.NOT_SET else p.value

    overrides = dict(getattr(node, '_parameter_overrides', {}))
    flat, values = {}, {}
    for name, p in overrides.items():
        if name.startswith('scenario.'):
            flat[name] = override_value(p)
        elif name in own:
            values[name] = override_value(p)
        elif name not in ROS_PARAMETERS and not name.startswith('qos_overrides.'):
            known = ', '.join(sorted(own)) or 'none besides scenario.*'
            raise ConfigError(f'{name}: unknown parameter of node {node.get_name()} (its own: {known})')
    cfg = ScenarioConfig.from_dict(unflatten(flat))
    for name, spec in own.items():
        v = values.get(name, spec.default)
        if isinstance(spec.default, float) and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        err = spec.check(v)
        if err:
            raise ConfigError(f'{name}: {err}')
        values[name] = v
    ro = ParameterDescriptor(read_only=True, dynamic_typing=True)
    for name, v in cfg.flat_parameters().items():
        if v == []:   # an empty list has no ROS type: declared as an unset double array
            node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY, ParameterDescriptor(read_only=True),
                                   ignore_override=True)
        else:
            node.declare_parameter(name, v, ro, ignore_override=True)
    for name, spec in own.items():
        node.declare_parameter(name, values[name],
                               ParameterDescriptor(read_only=True, description=spec.description),
                               ignore_override=True)
    return cfg, values


# --- the shipped parameter file ------------------------------------------------------

NODE_PARAMETERS = {
    'plant_sim': PLANT_PARAMETERS,
    'state_estimator': ESTIMATOR_PARAMETERS,
    'adaptive_controller': CONTROLLER_PARAMETERS,
}


def params_file_text(cfg: ScenarioConfig | None = None, node_values: dict[str, dict] | None = None) -> str:
    """A parameter file: ``/**`` = cfg.to_yaml() (the scenario), then one section per node.

    ``node_values`` overrides the nodes' defaults, e.g. ``{'plant_sim': {'mode': 'realtime'}}``.
    """
    cfg = cfg or ScenarioConfig()
    node_values = node_values or {}
    text = cfg.to_yaml()
    sections = {}
    for node, spec in NODE_PARAMETERS.items():
        vals = {name: p.default for name, p in spec.items()}
        vals.update(node_values.get(node, {}))
        if node != 'plant_sim':
            vals = {'use_sim_time': True, **vals}
        sections[node] = {'ros__parameters': vals}
    return text + yaml.safe_dump(sections, sort_keys=False)


if __name__ == '__main__':  # regenerate config/scenario.yaml: python -m rvd_ros.params > config/scenario.yaml
    print('# Generated by `python -m rvd_ros.params` from rvd.config.ScenarioConfig (the paper scenario)\n'
          '# and the nodes\' defaults in rvd_ros/params.py; do not edit by hand.')
    print(params_file_text(), end='')
