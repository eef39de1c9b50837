#!/usr/bin/env python3
"""Run the rendezvous scenario as three ROS 2 processes (plant, estimator, controller) and print its metrics.

    scripts/demo.sh [--gains 29|30] [--controller full|robust|nn|nominal|pd|external] [--duration S]
                    [--config F.yaml] [--json PATH] [--mode lockstep|realtime] [--speed-factor X]
                    [--estimator NAME=VALUE ...] [--estimate-qos reliable|best_effort] [--watchdog-periods N]
                    [--domain-id N] [--out DIR] [--no-record] [--bag-name NAME]
                    [--recorder composed|standalone]

The run is recorded by bag_recorder unless ``--no-record``: the output directory (``--out``, default
``runs/<timestamp>``; ``--bag-name NAME`` puts it at ``<--out or runs>/NAME``) is also a rosbag2
bag (``<name>_0.mcap`` and ``metadata.yaml``) for rvd-bag, rvd-report and rvd-replay. The
recorder runs in the plant's process (``--recorder composed``, the default) or in its own.

``--controller pd`` runs the example third-party controller (rvd_example_pd) instead of
adaptive_controller; ``--controller external`` starts no controller and waits for any node
publishing /rvd/wrench_cmd on the domain (see README, "Swapping the controller").

Builds ros2_ws with colcon when needed. The logic is in scripts/rvd_system.py.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rvd_system import main  # noqa: E402

if __name__ == '__main__':
    sys.exit(main())
