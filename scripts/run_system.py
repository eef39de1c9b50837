#!/usr/bin/env python3
"""Run the rendezvous scenario as three ROS 2 processes (plant, estimator, controller) and print its metrics.

    scripts/demo.sh [--gains 29|30] [--controller full|robust|nn|nominal] [--duration S] [--config F.yaml]
                    [--json PATH] [--mode lockstep|realtime] [--speed-factor X] [--domain-id N] [--out DIR]

Builds ros2_ws with colcon when needed. The logic is in scripts/rvd_system.py.
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rvd_system import main  # noqa: E402

if __name__ == '__main__':
    sys.exit(main())
