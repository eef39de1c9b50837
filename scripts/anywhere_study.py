#!/usr/bin/env python3
"""The design study of the ``anywhere`` controller (D75-D79): candidate designs as rvd-mc campaigns.

    python scripts/anywhere_study.py OUT_DIR [--runs 400] [--orbit-runs 30] [--workers N] [--only NAME] [--table-only]

Each candidate is ``examples/campaign_anywhere_nu0.yaml`` (the paper's §5 scenario, ν(0) uniform on the
orbit) with its base controller, network and switching set as the candidate says, run twice by
``rvd-mc run`` (a subprocess, as a user would), on the same draws: the 200 s run (``--runs``) and one
full orbit of 9483 s (``--orbit-runs``, the first runs of the same draws). Printed as a Markdown table:

* docking: the campaign's criteria (final ‖r‖ < 1 cm, final ‖σ‖ < 1e-3, ‖r‖ < 0.1 m from 120 s);
* hold: also ‖r‖ < 1 cm and ‖σ‖ < 1e-3 at every sample from 120 s to the end (the settle times ≤ 120 s),
  over 200 s and over the full orbit;

each with its 95 % Clopper-Pearson interval (``rvd.campaign.stats.success_interval``), and the p99 of
the final ‖r‖, of the 1 cm settle time, of the largest ‖r‖ from 120 s over the orbit (the retained 1 s
samples) and of h_active_fraction over the orbit runs. About 25 minutes on 2 busy cores.
"""
from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from rvd.base.yamlio import dumps
from rvd.base.yamlio import load as load_yaml
from rvd.campaign.spec import Criterion
from rvd.campaign.stats import read_table, success_interval

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "examples" / "campaign_anywhere_nu0.yaml"
ORBIT_S = 9483.0
NO_NU = {"nu_rad": [1000.0, 2000.0]}            # a |nu| group that never acts
CANDIDATES = {
    "full (the paper, D14)": {"controller": {"variant": "full"}},
    "full, no |ν| in h": {"controller": {"variant": "full"}, "switching": NO_NU},
    "full, no |ν| in h, Γ1 (0.01, 0.3)": {"controller": {"variant": "full"}, "switching": NO_NU,
                                         "network": {"gamma1": [0.01, 0.3]}},
    "anywhere, Γ1 (0.01, 0.1), 100 phase nodes": {"controller": {"variant": "anywhere"},
                                                 "network": {"anywhere_gamma1": [0.01, 0.1], "phase_nodes": 100}},
    "anywhere, Γ1 (0.01, 0.3), 100 phase nodes": {"controller": {"variant": "anywhere"},
                                                 "network": {"anywhere_gamma1": [0.01, 0.3], "phase_nodes": 100}},
    "anywhere, Γ1 (0.01, 0.3), 50 phase nodes": {"controller": {"variant": "anywhere"},
                                                "network": {"anywhere_gamma1": [0.01, 0.3], "phase_nodes": 50}},
}
DOCK = [Criterion("final_position_error_m", "lt", 0.01), Criterion("final_attitude_error_mrp", "lt", 1e-3),
        Criterion("settle_time_position_0p1m_s", "le", 120.0)]
HOLD = DOCK + [Criterion("settle_time_position_0p01m_s", "le", 120.0),
               Criterion("settle_time_attitude_1e-3_s", "le", 120.0)]


def successes(table: dict, criteria) -> tuple[int, int]:
    """(runs meeting every criterion and not diverged, runs)."""
    n = len(table["run"])
    ok = [table["status"][i] != "diverged" and all(c.met(_v(table[c.column][i])) for c in criteria)
          for i in range(n)]
    return sum(ok), n


def _v(x):
    return None if x is None or (isinstance(x, float) and np.isnan(x)) else float(x)


def rate(k: int, n: int) -> str:
    lo, hi = success_interval(k, n)
    return f"{k}/{n} = {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def p99(table: dict, col: str) -> str:
    v = table[col][np.isfinite(table[col])]
    return "–" if not len(v) else f"{np.percentile(v, 99):.3g}"


def late_peak(out: Path) -> str:
    """p99 over the runs of the largest retained ‖r‖ (1 s samples) from 120 s to the end [m]."""
    names = json.loads((out / "series.json").read_text())
    t = np.asarray(names["t_s"])
    r = np.load(out / "series.npy")[:, names["series"].index("r_norm"), :][:, t >= 120.0]
    return f"{np.percentile(np.nanmax(r, axis=1), 99):.3g}"


def run_campaign(doc: dict, out: Path, runs: int, workers: int | None) -> dict:
    f = out.with_suffix(".yaml")
    f.write_text(dumps(doc))
    cmd = [str(Path(sys.executable).parent / "rvd-mc"), "run", str(f), "--out", str(out), "--runs", str(runs)]
    if out.exists():
        cmd.append("--resume")
    subprocess.run(cmd + (["--workers", str(workers)] if workers else []), check=True)
    return read_table(out / "runs.parquet")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--orbit-runs", type=int, default=30)
    ap.add_argument("--workers", type=int)
    ap.add_argument("--only", action="append", help="run only these candidates (their names)")
    ap.add_argument("--table-only", action="store_true", help="print the table of the campaigns in OUT_DIR")
    a = ap.parse_args()
    base = load_yaml(CAMPAIGN)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, (name, over) in enumerate(CANDIDATES.items()):
        if a.only and name not in a.only:
            continue
        tables = []
        for dur, runs, tag in ((200.0, a.runs, "200s"), (ORBIT_S, a.orbit_runs, "orbit")):
            d = copy.deepcopy(base)
            scen = d["base"]["/**"]["ros__parameters"]["scenario"]
            for sec, vals in over.items():
                scen.setdefault(sec, {}).update(vals)
            scen.setdefault("timing", {})["duration_s"] = dur
            d["name"] = f"anywhere_study_{i}_{tag}"
            d["wall_limit_s"] = 600
            out = a.out / f"c{i}_{tag}"
            tables.append(read_table(out / "runs.parquet") if a.table_only else run_campaign(d, out, runs, a.workers))
        short, orbit = tables
        rows.append((name, rate(*successes(short, DOCK)), rate(*successes(short, HOLD)),
                     rate(*successes(orbit, HOLD)), p99(short, "final_position_error_m"),
                     p99(short, "settle_time_position_0p01m_s"), late_peak(a.out / f"c{i}_orbit"),
                     p99(orbit, "h_active_fraction")))
    head = ["candidate", "docks (200 s)", "holds 1 cm / 1e-3 from 120 s (200 s)", "holds over a full orbit",
            "p99 final ‖r‖ [m]", "p99 settle ‖r‖ < 1 cm [s]", "p99 max ‖r‖ from 120 s (orbit) [m]",
            "p99 h > 0 fraction (orbit)"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
