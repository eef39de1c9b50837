"""The ``main`` shared by the nodes: init, parameters, spin, clean shutdown, exit code.

Exit codes: 0 normal end or SIGINT/SIGTERM; 2 invalid parameters or arguments
(the message names the parameter); other values as the node sets them.

The executor is ``rclpy.experimental.EventsExecutor`` (the fastest here), spun
with ``spin_once(timeout_sec=...)``: in rclpy 7.1.6 its blocking ``spin()``
neither runs timers nor returns on SIGINT, whereas ``spin_once`` with a timeout
does both (rclpy's signal handler shuts the context down, spin_once raises
ExternalShutdownException).
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor

from rvd.config import ConfigError


def log(node, text: str) -> None:
    """Info log that still prints once the context is shut down (after SIGINT)."""
    if rclpy.ok():
        node.get_logger().info(text)
    else:
        print(f'[{node.get_name()}] {text}', file=sys.stderr)


def run(make_node, name: str, args=None) -> int:
    """Create the node with ``make_node()`` and spin it until it sets ``exit_code`` or is signalled."""
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rcl rejects the arguments or the parameter file
        print(f'{name}: cannot start: {exc}', file=sys.stderr)
        return 2
    node = None
    interrupted = False
    code = 0
    try:
        node = make_node()
        executor = EventsExecutor()
        executor.add_node(node)
        while node.exit_code is None and rclpy.ok():
            executor.spin_once(timeout_sec=0.25)
        code = node.exit_code if node.exit_code is not None else 0
    except ConfigError as exc:
        print(f'{name}: invalid parameter: {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    finally:
        if node is not None:
            try:
                node.close(interrupted)
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code
