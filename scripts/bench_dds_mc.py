#!/usr/bin/env python3
"""Benchmark of ``rvd-mc run --engine dds``: campaign runs per minute over DDS; prints one JSON line.

Rounds interleave, on the same runs of examples/campaign_paper.yaml (the 200 s paper scenario under
dispersions, sensor noise; ``--duration`` shortens it): the in-process engine (2 workers), then the DDS
engine with 1 lane and with 2 lanes, each with warm starts (the nodes forked from the lane's warm
server, the default, D88) and with ``--cold-starts`` (every node started from its executable). Each
run starts the nodes, runs them in lockstep and stops them (the launcher, rvd.system.lanes). Each
figure is the median over the rounds ([min, max] beside it).

* ``dds_mc_runs_per_min_{1_lane,2_lanes}`` (warm) and ``..._cold``: runs over the wall time of the whole
  campaign (the lanes' start and their warm servers' included); ``inprocess_mc_runs_per_min``: the same
  runs in process, 2 workers; ``ratio_inprocess_to_dds_2_lanes``; ``warm_over_cold_{1_lane,2_lanes}``;
* per DDS run (1 lane, warm and cold): ``dds_run_wall_s`` (the row's wall_s), ``dds_loop_wall_s`` (the
  plant's lockstep loop, from its results) and ``dds_overhead_s_per_run`` (the rest: processes started,
  discovery and handshake, processes stopped).

    python scripts/bench_dds_mc.py [--runs 8] [--rounds 2] [--duration S]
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
    ap.add_argument("--runs", type=int, default=8, help="runs per measurement")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--duration", type=float, help="simulated s per run (default: the campaign's 200 s)")
    a = ap.parse_args()
    camp = _campaign(a.duration)
    base = prepare(DdsOptions(keep="all"), log=lambda s: print(s, file=sys.stderr))
    keys = ("inprocess", "warm_1", "cold_1", "warm_2", "cold_2")
    rates = {k: [] for k in keys}
    run_wall = {"warm": [], "cold": []}
    loop_wall = {"warm": [], "cold": []}
    for r in range(a.rounds):
        idx = list(range(r * a.runs, (r + 1) * a.runs))
        for key in (keys if r % 2 == 0 else keys[:1] + keys[:0:-1]):      # the DDS order reversed every round
            kind, lanes = (key.split("_") + ["0"])[:2]
            with tempfile.TemporaryDirectory(prefix="rvd-bench-dds-mc-") as tmp:
                t0 = time.perf_counter()
                if key == "inprocess":
                    res = list(run_local(camp, idx, 2))
                else:
                    opts = DdsOptions(**{**base.__dict__, "runs_dir": tmp, "warm_start": kind == "warm"})
                    res = list(run_dds(camp, idx, int(lanes), opts))
                wall = time.perf_counter() - t0
                bad = [x.row["reason"] for x in res if x.row["status"] == "error"]
                if bad:
                    print(f"[bench] {key}: {len(bad)} error runs: {bad[0]}", file=sys.stderr)
                rates[key].append(len(res) / wall * 60)
                if lanes == "1":
                    for x in res:
                        run_wall[kind].append(x.row["wall_s"])
                        with np.load(Path(tmp) / f"run_{x.index:06d}" / "plant_results.npz") as z:
                            loop_wall[kind].append(float(z["loop_wall_s"]))
            print(f"[bench] round {r + 1}/{a.rounds} {key}: {rates[key][-1]:.1f} runs/min", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in rates.items()}
    out = {
        "dds_mc_duration_s": camp.scenario["timing"]["duration_s"],
        "dds_mc_runs_per_measurement": a.runs,
        "inprocess_mc_runs_per_min": med["inprocess"],
        "inprocess_mc_runs_per_min_spread": _spread(rates["inprocess"]),
        "ratio_inprocess_to_dds_2_lanes": med["inprocess"] / med["warm_2"],
    }
    for lanes, tag in (("1", "1_lane"), ("2", "2_lanes")):
        for kind, suffix in (("warm", ""), ("cold", "_cold")):
            out[f"dds_mc_runs_per_min_{tag}{suffix}"] = med[f"{kind}_{lanes}"]
            out[f"dds_mc_runs_per_min_{tag}{suffix}_spread"] = _spread(rates[f"{kind}_{lanes}"])
        out[f"warm_over_cold_{tag}"] = _spread([w / c for w, c in zip(rates[f"warm_{lanes}"], rates[f"cold_{lanes}"])])
    out["dds_lane_scaling"] = med["warm_2"] / med["warm_1"]
    for kind, suffix in (("warm", ""), ("cold", "_cold")):
        out[f"dds_run_wall_s{suffix}"] = statistics.median(run_wall[kind])
        out[f"dds_loop_wall_s{suffix}"] = statistics.median(loop_wall[kind])
        over = np.subtract(run_wall[kind], loop_wall[kind]).tolist()
        out[f"dds_overhead_s_per_run{suffix}"] = statistics.median(over)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
