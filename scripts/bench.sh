#!/usr/bin/env bash
# Benchmarks, run on purpose (not part of the test suite). Prints one JSON object merging
# the codec, DDS, recorder and campaign and view benchmarks (docs/benchmarks.md).
# Usage: ./scripts/bench.sh [codec|dds|recorder|recorder_dds|mc|dds_mc|view ...]
set -euo pipefail
source "$(dirname "$0")/_env.sh"
cd "$ROOT"
parts=("$@"); [ ${#parts[@]} -gt 0 ] || parts=(codec dds recorder recorder_dds mc dds_mc view)
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
for p in "${parts[@]}"; do
    script="scripts/bench_${p}.py"
    [ -f "$script" ] || { echo "[bench] no $script" >&2; continue; }
    echo "[bench] $p ..." >&2
    "$PY" "$script" > "$tmp/$p.json"
done
"$PY" - "$tmp"/*.json <<'PY'
import json, sys
out = {}
for f in sys.argv[1:]:
    lines = [l for l in open(f).read().splitlines() if l.strip()]
    if lines:
        out.update(json.loads(lines[-1]) if lines[-1].startswith("{") else json.loads("\n".join(lines)))
print(json.dumps(out, indent=2))
PY
