#!/usr/bin/env bash
# The scenario over ROS 2: plant_sim, state_estimator and adaptive_controller as separate processes
# on a free ROS_DOMAIN_ID (localhost only); prints the metrics table of rvd-sim.
# Options: ./scripts/demo.sh --help (e.g. --gains 30 --mode realtime --speed-factor 10).
set -euo pipefail
source "$(dirname "$0")/_env.sh"
exec "$PY" -m rvd.system.cli "$@"
