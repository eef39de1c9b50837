#!/usr/bin/env bash
# Runs the whole test suite (creates .venv on first use). Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "$0")/_env.sh"
cd "$ROOT"
exec "$PY" -m pytest -q "$@"
