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
from dataclasses import MISSING, dataclass, fields
from typing import Any, Callable

import yaml

from rvd.config import ConfigError, ScenarioConfig, unflatten
from rvd.estimation import EstimatorConfig
from rvd.safety import GuardConfig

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


def _count(v):
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        return f'must be an integer >= 0, got {v!r}'
    return None


def _positive_int(v):
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        return f'must be an integer >= 1, got {v!r}'
    return None


def _string_list(v):
    if not isinstance(v, (list, tuple)) or not all(isinstance(s, str) for s in v):
        return f'must be a list of strings, got {v!r}'
    return None


def _regex(v):
    import re
    if not isinstance(v, str):
        return f'must be a string (a regular expression), got {v!r}'
    try:
        re.compile(v)
    except re.error as exc:
        return f'not a valid regular expression ({exc}): {v!r}'
    return None


def _non_negative(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        return f'must be a number >= 0, got {v!r}'
    return None


def _probability(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
        return f'must be a probability in [0, 1), got {v!r}'
    return None


def _vector3(v):
    if (not isinstance(v, (list, tuple)) or len(v) != 3
            or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in v)):
        return f'must be a list of 3 finite numbers, got {v!r}'
    return None


_ESTIMATOR_CHECKS = {'dropout_probability': _probability, 'seed': _count,
                     **{n: _vector3 for n in ('position_bias_m', 'attitude_bias_rad', 'velocity_bias_mps',
                                              'rate_bias_radps')}}
_ESTIMATOR_DOC = {
    'position_noise_m': 'standard deviation of the position noise per axis [m] (pursuer_body)',
    'attitude_noise_rad': 'standard deviation of the attitude noise per axis [rad] (a small rotation)',
    'velocity_noise_mps': 'standard deviation of the velocity noise per axis [m/s]',
    'rate_noise_radps': 'standard deviation of the body-rate noise per axis [rad/s]',
    'position_bias_m': 'constant position bias [m] (3)',
    'attitude_bias_rad': 'constant attitude bias, a rotation vector [rad] (3)',
    'velocity_bias_mps': 'constant velocity bias [m/s] (3)',
    'rate_bias_radps': 'constant body-rate bias [rad/s] (3)',
    'delay_s': 'transport delay [s] on the stamps: the sample of t_k goes out with the truth of t_k + delay '
               '(rounded up to a period), keeping its stamp',
    'dropout_probability': 'probability that a sample is dropped (never published)',
    'seed': 'seed of the noise and dropout generator (a new run of the plant restarts it)',
}
_GUARD_DOC = {
    'max_age_s': 'refuse an estimate older than this [s] against the node\'s (sim) clock',
    'max_position_m': 'refuse |r| above this [m]',
    'max_velocity_mps': 'refuse |v| above this [m/s]',
    'max_rate_radps': 'refuse |omega| above this [rad/s]',
    'quaternion_norm_tol': 'refuse a quaternion whose norm differs from 1 by more than this',
    'expected_frame_id': 'frame_id an estimate must carry',
    'expected_child_frame_id': 'child_frame_id an estimate must carry',
}


def estimator_config(values: dict) -> EstimatorConfig:
    """EstimatorConfig from the node's ``estimator.*`` values (lists as floats)."""
    kw = {}
    for f in fields(EstimatorConfig):
        v = values[f'estimator.{f.name}']
        kw[f.name] = [float(a) for a in v] if isinstance(v, (list, tuple)) else v
    return EstimatorConfig(**kw)


def guard_config(values: dict) -> GuardConfig:
    """GuardConfig from the node's ``guard.*`` values."""
    return GuardConfig(**{f.name: values[f'guard.{f.name}'] for f in fields(GuardConfig)})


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
    'wait_for_subscribers': NodeParameter(0, _count,
                                          'extra subscribers (recorders) each of /clock, target and truth must be '
                                          'matched with, beyond the loop\'s own, before step 0 is published'),
    'watchdog_periods': NodeParameter(5, _positive_int,
                                      'zero wrench from the N-th consecutive control step without a fresh valid '
                                      'command on, until commands return (flagged on /rvd/plant/status)'),
    'command_lag_s': NodeParameter(0.0, _non_negative,
                                   'accept for step k the newest not-yet-applied wrench stamped in '
                                   '[t_k - lag, t_k] (lag rounded up to whole periods; = the estimator delay)'),
    'status_period_s': NodeParameter(0.5, _positive, 'wall time [s] between /rvd/plant/status messages'),
}
ESTIMATOR_PARAMETERS = {f'estimator.{f.name}': NodeParameter(
    f.default_factory() if f.default_factory is not MISSING else f.default,
    _ESTIMATOR_CHECKS.get(f.name, _non_negative), _ESTIMATOR_DOC[f.name]) for f in fields(EstimatorConfig)}
CONTROLLER_PARAMETERS = {
    'publish_status': NodeParameter(True, _boolean, 'publish /rvd/controller/status after each wrench'),
    'auto_activate': NodeParameter(True, _boolean, 'lifecycle: configure and activate at start-up (false: stay '
                                                   'unconfigured until told by change_state or ~/enable)'),
    **{f'guard.{f.name}': NodeParameter(f.default, _string if isinstance(f.default, str) else _positive,
                                        _GUARD_DOC[f.name]) for f in fields(GuardConfig)},
}
#: The loop topics: what bag_recorder records by default (docs/interfaces.md).
RECORDED_TOPICS = ['/clock', '/rvd/target/odom', '/rvd/relative/truth', '/rvd/relative/estimate',
                   '/rvd/wrench_cmd', '/rvd/controller/status']
RECORDER_PARAMETERS = {
    'topics': NodeParameter(list(RECORDED_TOPICS), _string_list,
                            'topics to record; each must have a publisher before last_topics are subscribed'),
    'topic_regex': NodeParameter('^/rvd/', _regex,
                                 'also record every topic whose name matches this (re.search; empty: none)'),
    'output_dir': NodeParameter('runs', _string, 'directory of the bags (relative: to the working directory)'),
    'bag_name': NodeParameter('', _string, 'bag directory <output_dir>/<bag_name>, file <bag_name>_0.mcap '
                                           '(empty: rvd_<UTC start time>)'),
    'compression': NodeParameter('zstd', _choice('zstd', 'lz4', 'none'), 'MCAP chunk compression'),
    'max_chunk_interval_s': NodeParameter(1.0, _positive, 'wall time [s] after which the open chunk is written '
                                                          'out: the most a SIGKILL loses'),
    'queue_depth': NodeParameter(1000, _positive_int, 'history depth (keep_last) of every subscription'),
    'discovery_period_s': NodeParameter(0.1, _positive, 'wall time [s] between looks at the graph for new topics'),
    'batch_period_s': NodeParameter(0.005, _positive, 'wall time [s] between takes of what the subscriptions hold '
                                                      '(at most queue_depth messages per topic meanwhile)'),
    'last_topics': NodeParameter(['/rvd/relative/truth'], _string_list,
                                 'subscribed only once every other topic of `topics` is subscribed and matched '
                                 'with all its publishers (so a plant waiting for the recorder on them starts '
                                 'with the recorder listening everywhere)'),
    'last_topics_timeout_s': NodeParameter(10.0, _positive, 'subscribe last_topics anyway after this wall time [s]'),
    'launch_command': NodeParameter('', _string, 'command line of the launcher, recorded in the bag'),
    'nice': NodeParameter(0, _count, 'nice increment of the thread that writes the bag (DDS reception keeps its '
                                     'priority): > 0 lets the loop nodes go first when CPUs are short, at the risk '
                                     'of losing messages when the recorder then falls queue_depth behind'),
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
    'bag_recorder': RECORDER_PARAMETERS,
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
        sections[node] = {'ros__parameters': _nest(vals)}
    return text + yaml.safe_dump(sections, sort_keys=False)


def _nest(flat: dict) -> dict:
    """``{'guard.max_age_s': 0.5}`` -> ``{'guard': {'max_age_s': 0.5}}`` (how parameter files spell dotted names)."""
    out: dict = {}
    for name, v in flat.items():
        cur = out
        parts = name.split('.')
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[parts[-1]] = v
    return out


if __name__ == '__main__':  # regenerate config/scenario.yaml: python -m rvd_ros.params > config/scenario.yaml
    print('# Generated by `python -m rvd_ros.params` from rvd.config.ScenarioConfig (the paper scenario)\n'
          '# and the nodes\' defaults in rvd_ros/params.py; do not edit by hand.')
    print(params_file_text(), end='')
