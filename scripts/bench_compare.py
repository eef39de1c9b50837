#!/usr/bin/env python3
"""This checkout against another, interleaved in one run: in-process real-time factor, campaign runs
per minute, DDS lockstep at 10 Hz and 100 Hz.

    .venv/bin/python scripts/bench_compare.py --baseline ../wt_base [--repeats 5] [--runs 200]

Each measurement runs in a child process of this venv's Python with ``PYTHONPATH`` at one
checkout's ``src`` (and in that checkout's directory, so its own workspace and scripts are used),
alternating A B B A ... so that the machine's drift falls on both alike. Prints one JSON object:
per figure the median and [min, max] of each side and the median and [min, max] of the ratios
this / baseline of the pairs. The in-process figure is the paper scenario through the compiled
loop (the best of 3 in each child, after a warm-up run); the campaign is
examples/campaign_paper.yaml (``--runs`` runs, 2 workers); the DDS figures are each checkout's
own ``scripts/bench_dds.py`` (one 200 s run at 10 Hz and one at 100 Hz).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]

IN_PROCESS = r"""
import json, time
try:
    from rvd.sim.compiled import run_compiled
    from rvd.params.scenario import ScenarioConfig
except ImportError:                     # a checkout from before the layered library
    from rvd.loop import run_compiled
    from rvd.config import ScenarioConfig
cfg = ScenarioConfig()
run_compiled(cfg)                       # compile / load the kernels
walls = []
for _ in range(3):
    t0 = time.perf_counter()
    run_compiled(cfg)
    walls.append(time.perf_counter() - t0)
print(json.dumps({"rtf": cfg.timing.duration_s / min(walls)}))
"""


def child(root: Path, args: list[str], timeout: float = 1800) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root / "src"), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "RVD_PROGRESS": "0"}
    env.pop("ROS_DOMAIN_ID", None)
    return subprocess.run([sys.executable, *args], cwd=root, env=env, capture_output=True, text=True,
                          timeout=timeout)


def in_process(root: Path) -> float:
    out = child(root, ["-c", IN_PROCESS])
    if out.returncode:
        raise SystemExit(f"bench_compare: in-process run failed in {root}:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])["rtf"]


def campaign(root: Path, runs: int) -> float:
    with tempfile.TemporaryDirectory(prefix="rvd_bench_cmp_") as tmp:
        t0 = time.monotonic()
        out = child(root, ["-m", "rvd.cli.mc", "run", "examples/campaign_paper.yaml", "--out", f"{tmp}/c",
                           "--runs", str(runs), "--workers", "2"])
        wall = time.monotonic() - t0
    if out.returncode:
        raise SystemExit(f"bench_compare: campaign failed in {root}:\n{out.stderr[-2000:]}")
    return runs / wall * 60.0


def dds(root: Path) -> dict:
    out = child(root, ["scripts/bench_dds.py", "--duration", "200"])
    if out.returncode:
        raise SystemExit(f"bench_compare: bench_dds failed in {root}:\n{out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return {"dds_10hz": r["dds_lockstep_realtime_factor_10hz"], "dds_100hz": r["dds_lockstep_realtime_factor_100hz"]}


def _summary(values) -> dict:
    v = np.asarray(values, float)
    return {"median": round(float(np.median(v)), 3), "range": [round(float(v.min()), 3), round(float(v.max()), 3)]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, required=True, help="the other checkout")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of each measurement")
    ap.add_argument("--runs", type=int, default=200, help="campaign runs per measurement")
    ap.add_argument("--skip", default="", help="comma-separated: in_process, campaign, dds")
    args = ap.parse_args(argv)
    sides = {"this": HERE, "baseline": args.baseline.resolve()}
    skip = set(filter(None, args.skip.split(",")))
    got: dict = {s: {} for s in sides}
    for i in range(args.repeats):
        order = ("this", "baseline") if i % 2 == 0 else ("baseline", "this")
        for side in order:
            root = sides[side]
            figures = {}
            if "in_process" not in skip:
                figures["in_process_rtf"] = in_process(root)
            if "campaign" not in skip:
                figures["campaign_runs_per_min"] = campaign(root, args.runs)
            if "dds" not in skip:
                figures.update(dds(root))
            for k, v in figures.items():
                got[side].setdefault(k, []).append(v)
            print(f"[bench_compare] pair {i + 1} {side}: {json.dumps({k: round(v, 1) for k, v in figures.items()})}",
                  file=sys.stderr)
    out = {}
    for k in got["this"]:
        a, b = np.array(got["this"][k]), np.array(got["baseline"][k])
        out[k] = {"this": _summary(a), "baseline": _summary(b), "ratio": _summary(a / b)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
