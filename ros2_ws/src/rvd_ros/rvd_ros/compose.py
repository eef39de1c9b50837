"""Executable ``compose``: several rvd_ros nodes in one process, spun by one executor.

    ros2 run rvd_ros compose plant_sim bag_recorder --ros-args --params-file run.yaml

rclpy has no component containers; this is their equivalent for the nodes of this package.
Each node keeps its name and reads its own section of the parameter files (``-p name:=value``
would reach every node of the process: use ``-p node_name:name:=value`` or the file). The
first node named is the primary: the process ends with it (and with its exit code); the
others are then spun ``RVD_COMPOSE_LINGER_S`` (0.3 s) longer, so that a recorder takes the
peers' answers to the last step, and closed after it.

What it is for: ``plant_sim bag_recorder``, the launcher's default way of recording. Fast DDS
hands a message to a reader in the writer's own process without its transport (intra-process
delivery), so the recorder costs the plant's topics no extra delivery to another process.
On a 2-core machine those deliveries and wake-ups are what a separate recorder process costs
the lockstep loop; the README ("Recording and replay", "Benchmarks") gives the measured
overheads of both placements. The price: the recorder shares the plant's process (a plant
crash ends the recording too, and the bag then needs ``rvd-bag repair``) and its thread (the
messages are taken and written between steps). A recorder whose disk fails stops recording
and leaves the plant running (bag_recorder catches its own write errors).
"""

from __future__ import annotations

import importlib
import os
import sys

from rclpy.utilities import remove_ros_args
from rvd.base import exitcodes

from .runtime import run_nodes

NODES = {  # executable name -> (module, class)
    'plant_sim': ('plant_sim', 'PlantSim'),
    'state_estimator': ('state_estimator', 'StateEstimator'),
    'adaptive_controller': ('adaptive_controller', 'AdaptiveController'),
    'bag_recorder': ('bag_recorder', 'BagRecorder'),
    'scene_publisher': ('scene_publisher', 'ScenePublisher'),
    'live_view': ('live_view', 'LiveView'),
}
LINGER_S = 0.3


def node_maker(name: str):
    """The class of node ``name`` (its module imported on demand)."""
    module, cls = NODES[name]
    node_cls = getattr(importlib.import_module(f'{__package__}.{module}'), cls)
    if name == 'bag_recorder':
        return lambda: node_cls(shared_process=True)
    return node_cls


def main(args=None) -> int:
    argv = sys.argv if args is None else args
    names = remove_ros_args(argv)[1:]
    unknown = [n for n in names if n not in NODES]
    if not names or unknown or len(set(names)) != len(names):
        print(
            f'compose: give distinct node names among {", ".join(NODES)}'
            f'{f" (unknown: {unknown})" if unknown else ""}',
            file=sys.stderr,
        )
        sys.exit(exitcodes.USAGE)
    linger = float(os.environ.get('RVD_COMPOSE_LINGER_S', LINGER_S))
    sys.exit(run_nodes([node_maker(n) for n in names], 'compose', args, linger_s=linger))


if __name__ == '__main__':
    main()
