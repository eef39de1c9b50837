"""Reading a node's parameters with rclpy: validated against rvd.params.nodes, declared read-only.

The tables (names, defaults, checks) are ROS-free in :mod:`rvd.params.nodes`; this is the rclpy
side. Any unknown name or bad value raises :class:`rvd.params.scenario.ConfigError` naming the
parameter; the node's ``main`` turns that into a message and exit code 2. All parameters are
declared read-only (read once at start-up) with dynamic typing, so ``400000`` and ``400000.0``
are both accepted where the scenario wants a number. ROS parameter files cannot type an empty list
(``K1: []`` arrives as "not set"): it is read as the empty list.
"""

from __future__ import annotations

from typing import Any

from rvd.params import budget
from rvd.params.nodes import COMMON_PARAMETERS, NodeParameter, check_values
from rvd.params.scenario import ScenarioConfig

from .rclpy_private import parameter_overrides


def read_parameters(node, own: dict[str, NodeParameter]) -> tuple[ScenarioConfig, dict[str, Any]]:
    """(scenario, {own and graph_guard.* parameter: value}) of ``node``; declares them all;
    ConfigError on any bad one."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter

    cfg, values = check_values(node.get_name(), own, parameter_overrides(node))
    budget.check(
        cfg, force=True
    )  # a node refuses what cannot fit in memory; long is the launcher's call
    ro = ParameterDescriptor(read_only=True, dynamic_typing=True)
    for name, v in cfg.flat_parameters().items():
        if v == []:  # an empty list has no ROS type: declared as an unset double array
            node.declare_parameter(
                name,
                Parameter.Type.DOUBLE_ARRAY,
                ParameterDescriptor(read_only=True),
                ignore_override=True,
            )
        else:
            node.declare_parameter(name, v, ro, ignore_override=True)
    table = {**COMMON_PARAMETERS, **own}
    for name, spec in table.items():
        v = values[name]
        if v == [] and isinstance(spec.default, list):
            node.declare_parameter(
                name,
                Parameter.Type.STRING_ARRAY,
                ParameterDescriptor(read_only=True, description=spec.description),
                ignore_override=True,
            )
            continue
        node.declare_parameter(
            name,
            v,
            ParameterDescriptor(read_only=True, description=spec.description),
            ignore_override=True,
        )
    return cfg, values
