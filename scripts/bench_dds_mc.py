#!/usr/bin/env python3
"""Benchmark of ``rvd-mc run --engine dds``: campaign runs per minute over DDS; prints one JSON line.

Rounds interleave, on the same runs of examples/campaign_paper.yaml (the 200 s paper scenario under
dispersions, sensor noise; ``--duration`` shortens it): the in-process engine (2 workers), the DDS
engine with 1 lane and with 2 lanes (each run the nodes started, run in lockstep and stopped: the
launcher, rvd.system.lanes). Each figure is the median over the rounds ([min, max] beside it).

* ``dds_mc_runs_per_min_1_lane``, ``..._2_lanes``: runs over the wall time of the whole campaign (the
  lanes' start included); ``inprocess_mc_runs_per_min``: the same runs in process, 2 workers;
  ``ratio_inprocess_to_dds_2_lanes``;
* per DDS run (1 lane): ``dds_run_wall_s`` (the row's wall_s), ``dds_loop_wall_s`` (the plant's lockstep
  loop, from its results) and ``dds_overhead_s_per_run`` (the rest: processes started, discovery and
  handshake, processes stopped).

    python scripts/bench_dds_mc.py [--runs 4] [--rounds 2] [--duration S]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rvd.campaign.runner import run_local
from rvd.campaign.spec import load_campaign, parse_campaign
from rvd.system.lanes import DdsOptions, prepare, run_dds

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "examples" / "campaign_paper.yaml"


def _campaign(duration):
    camp = load_campaign(CAMPAIGN)
    if duration is None:
        return camp
    raw = dict(camp.raw)
    base = json.loads(json.dumps(raw["base"]))
    base["/**"]["ros__parameters"]["scenario"].setdefault("timing", {})["duration_s"] = float(duration)
    raw["base"] = base
    raw["criteria"] = {"final_position_error_m": {"lt": 30.0}}
    return parse_campaign(raw, CAMPAIGN.parent, str(CAMPAIGN))


def _spread(v):
    return {"median": statistics.median(v), "min": min(v), "max": max(v)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4, help="runs per measurement")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--duration", type=float, help="simulated s per run (default: the campaign's 200 s)")
    a = ap.parse_args()
    camp = _campaign(a.duration)
    base = prepare(DdsOptions(keep="all"), log=lambda s: print(s, file=sys.stderr))
    rates = {"inprocess": [], "dds_1": [], "dds_2": []}
    run_wall, loop_wall = [], []
    for r in range(a.rounds):
        idx = list(range(r * a.runs, (r + 1) * a.runs))
        for key in ("inprocess", "dds_1", "dds_2"):
            with tempfile.TemporaryDirectory(prefix="rvd-bench-dds-mc-") as tmp:
                t0 = time.perf_counter()
                if key == "inprocess":
                    res = list(run_local(camp, idx, 2))
                else:
                    opts = DdsOptions(**{**base.__dict__, "runs_dir": tmp})
                    res = list(run_dds(camp, idx, int(key[-1]), opts))
                wall = time.perf_counter() - t0
                bad = [x.row["reason"] for x in res if x.row["status"] == "error"]
                if bad:
                    print(f"[bench] {key}: {len(bad)} error runs: {bad[0]}", file=sys.stderr)
                rates[key].append(len(res) / wall * 60)
                if key == "dds_1":
                    for x in res:
                        run_wall.append(x.row["wall_s"])
                        with np.load(Path(tmp) / f"run_{x.index:06d}" / "plant_results.npz") as z:
                            loop_wall.append(float(z["loop_wall_s"]))
            print(f"[bench] round {r + 1}/{a.rounds} {key}: {rates[key][-1]:.1f} runs/min", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in rates.items()}
    out = {
        "dds_mc_duration_s": camp.scenario["timing"]["duration_s"],
        "dds_mc_runs_per_measurement": a.runs,
        "dds_mc_runs_per_min_1_lane": med["dds_1"], "dds_mc_runs_per_min_1_lane_spread": _spread(rates["dds_1"]),
        "dds_mc_runs_per_min_2_lanes": med["dds_2"], "dds_mc_runs_per_min_2_lanes_spread": _spread(rates["dds_2"]),
        "inprocess_mc_runs_per_min": med["inprocess"],
        "inprocess_mc_runs_per_min_spread": _spread(rates["inprocess"]),
        "ratio_inprocess_to_dds_2_lanes": med["inprocess"] / med["dds_2"],
        "dds_lane_scaling": med["dds_2"] / med["dds_1"],
        "dds_run_wall_s": statistics.median(run_wall), "dds_loop_wall_s": statistics.median(loop_wall),
        "dds_overhead_s_per_run": statistics.median(np.subtract(run_wall, loop_wall).tolist()),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
