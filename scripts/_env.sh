# Sourced by every script: creates .venv on first use (saying what it does) and keeps DDS on this machine.
# shellcheck shell=bash
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${RVD_VENV:-$ROOT/.venv}"
PY="$VENV/bin/python"
STAMP="$VENV/.rvd-installed"

_rvd_setup() {
    local t0=$SECONDS log pid line seen=0
    log="$(mktemp "${TMPDIR:-/tmp}/rvd-setup.XXXXXX")"
    _rvd_phase() { echo "[rvd] set-up ($((SECONDS - t0)) s): $*" >&2; }
    _rvd_interrupted() {
        [ -n "${pid:-}" ] && kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
        echo "[rvd] set-up of $VENV interrupted: nothing is marked installed; run the command again to finish it" >&2
        rm -f "$log"
        exit 130
    }
    trap _rvd_interrupted INT TERM
    rm -f "$STAMP"
    if [ ! -x "$PY" ]; then
        _rvd_phase "creating the virtual environment $VENV"
        python3 -m venv "$VENV" || { echo "[rvd] set-up failed: python3 -m venv $VENV" >&2; exit 1; }
    fi
    _rvd_phase "upgrading pip"
    "$PY" -m pip install --quiet --upgrade pip >"$log" 2>&1 || true
    _rvd_phase "installing the project and its pinned dependencies (pyproject.toml; about a minute)"
    # pip in the background (it ignores the terminal's Ctrl-C then: the trap stops it), its progress shown
    { "$PY" -m pip install --progress-bar off -e "$ROOT[dev]" &&
      "$PY" -m pip install --progress-bar off --no-deps -e "$ROOT/ros2_ws/src/rvd_ros" \
          -e "$ROOT/ros2_ws/src/rvd_example_pd"; } >"$log" 2>&1 &
    pid=$!
    while kill -0 "$pid" 2>/dev/null; do
        sleep 2
        while IFS= read -r line; do
            case "$line" in Collecting*|Installing*|Successfully*) echo "[rvd]   $line" >&2 ;; esac
        done < <(tail -n +"$((seen + 1))" "$log" 2>/dev/null)
        seen=$(wc -l <"$log")
        _rvd_phase "pip still working"
    done
    if ! wait "$pid"; then
        pid=
        grep -v "is ignored: it is neither a file nor a directory" "$log" | tail -n 30 >&2
        echo "[rvd] set-up failed (pip, above); nothing is marked installed" >&2
        rm -f "$log"
        exit 1
    fi
    pid=
    "$PY" -c "import rvd, rclpy, rosbags, numba, rvd_ros, rvd_example_pd" \
        || { echo "[rvd] set-up failed: the packages do not import" >&2; rm -f "$log"; exit 1; }
    touch "$STAMP"
    rm -f "$log"
    trap - INT TERM
    _rvd_phase "done"
}

if [ ! -x "$PY" ] || [ ! -f "$STAMP" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ]; then
    _rvd_setup
fi
# DDS stays on this host. Domains: what starts DDS processes (the launcher, the tests, the benchmarks)
# leases a free ROS_DOMAIN_ID of its own (rvd.system.domain); an exported ROS_DOMAIN_ID is taken as the
# user's explicit choice.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
