# Sourced by every script: creates .venv on first use and keeps DDS on this machine.
# shellcheck shell=bash
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${RVD_VENV:-$ROOT/.venv}"
PY="$VENV/bin/python"
STAMP="$VENV/.rvd-installed"
if [ ! -x "$PY" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ]; then
    echo "[rvd] setting up $VENV (first use) ..." >&2
    [ -x "$PY" ] || python3 -m venv "$VENV"
    "$PY" -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
    "$PY" -m pip install --quiet -e "$ROOT[dev]" 2>&1 | grep -v "is ignored: it is neither a file nor a directory" >&2 || true
    # the ROS packages of the workspace, importable by the tests (the nodes run from the colcon install)
    "$PY" -m pip install --quiet --no-deps -e "$ROOT/ros2_ws/src/rvd_ros" -e "$ROOT/ros2_ws/src/rvd_example_pd" \
        2>&1 | grep -v "is ignored: it is neither a file nor a directory" >&2 || true
    "$PY" -c "import rvd, rclpy, rosbags, numba, rvd_ros, rvd_example_pd" || { echo "[rvd] setup failed" >&2; exit 1; }
    touch "$STAMP"
fi
# DDS stays on this host. Domains: what starts DDS processes (the launcher, the tests, the benchmarks)
# leases a free ROS_DOMAIN_ID of its own (rvd.system.domain); an exported ROS_DOMAIN_ID is taken as the
# user's explicit choice.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
