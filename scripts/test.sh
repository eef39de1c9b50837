#!/usr/bin/env bash
# Runs the whole test suite (creates .venv on first use). Extra arguments go to pytest.
#
#   ./scripts/test.sh                       the suite
#   ./scripts/test.sh --load 2              the suite with two CPU-bound processes busy for its whole length
#   ./scripts/test.sh --load 2 tests/test_ros_faults.py -k watchdog    any test, under the same load
#   ./scripts/test.sh -n 0                  one process (no pytest-xdist workers)
#
# Two pytest-xdist workers (-n 2 --dist loadgroup; a later -n wins): the DDS tests run on one of them, one
# after another and first (tests/conftest.py groups them), the other tests on the other one.
# --load N starts N busy loops (one core each) before pytest and stops them when it ends, whatever
# happens: on success, failure, Ctrl-C or SIGTERM (trap), and each loop also ends by itself as soon as
# this script's process is gone (even after a SIGKILL). See docs/verification.md, "The suite under load".
set -euo pipefail
source "$(dirname "$0")/_env.sh"
cd "$ROOT"

load=0
if [ "${1:-}" = "--load" ]; then
    load="${2:-}"
    case "$load" in
        ''|*[!0-9]*) echo "test.sh: --load takes a whole number of busy processes, not '${load}'" >&2; exit 2 ;;
    esac
    [ "$load" -le 64 ] || { echo "test.sh: --load $load: at most 64 busy processes" >&2; exit 2; }
    shift 2
fi
workers=(-n 2 --dist loadgroup)
if [ "$load" -eq 0 ]; then
    exec "$PY" -m pytest -q "${workers[@]}" "$@"
fi

burners=()
stop_load() {
    local p
    for p in "${burners[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${burners[@]}"; do wait "$p" 2>/dev/null || true; done
    burners=()
}
trap 'stop_load' EXIT
trap 'stop_load; exit 130' INT
trap 'stop_load; exit 143' TERM
me=$$
for _ in $(seq "$load"); do
    # a busy loop that checks each turn that this script still runs (kill -0 is a shell builtin: no fork)
    bash -c "while kill -0 $me 2>/dev/null; do :; done" &
    burners+=("$!")
done
echo "[rvd] load: $load busy processes (pids ${burners[*]}) for the length of the run" >&2
rc=0
"$PY" -m pytest -q "${workers[@]}" "$@" || rc=$?
stop_load
echo "[rvd] load stopped; pytest exit $rc" >&2
exit "$rc"
