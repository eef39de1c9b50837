#!/usr/bin/env python3
"""The table of docs/campaigns.md: examples/campaign_paper.yaml for every variant and both gain sets.

    python scripts/mc_table.py OUT_DIR [--runs 1000] [--workers N]

Runs ``rvd-mc run`` (a subprocess, as a user would) eight times on the same draws (the file's seed)
with the base controller set to each variant and gain preset, then prints a Markdown table from the
eight ``summary.json`` files: success rate with its 95 % Clopper-Pearson interval, p99 of the final
errors and settle times, the campaign's wall time.
"""
from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
from pathlib import Path


from rvd.base.yamlio import dumps
from rvd.base.yamlio import load as load_yaml

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "examples" / "campaign_paper.yaml"
COLUMNS = (
    ("final_position_error_m", "p99 final \\|r\\| [m]"),
    ("final_attitude_error_mrp", "p99 final \\|σ\\|"),
    ("settle_time_position_0p1m_s", "p99 settle \\|r\\|<0.1 m [s]"),
    ("settle_time_attitude_1e-3_s", "p99 settle \\|σ\\|<1e-3 [s]"),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int)
    a = ap.parse_args()
    doc = load_yaml(CAMPAIGN)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for gains in ("29", "30"):
        for variant in ("full", "robust", "nn", "nominal"):
            d = copy.deepcopy(doc)
            d["base"]["/**"]["ros__parameters"]["scenario"]["controller"] = {
                "variant": variant,
                "gains": gains,
            }
            d["name"] = f"paper_{variant}_{gains}"
            f = a.out / f"{variant}_{gains}.yaml"
            f.write_text(dumps(d))
            cmd = [
                str(Path(sys.executable).parent / "rvd-mc"),
                "run",
                str(f),
                "--out",
                str(a.out / f"{variant}_{gains}"),
                "--runs",
                str(a.runs),
            ] + (["--workers", str(a.workers)] if a.workers else [])
            subprocess.run(cmd, check=True)
            s = json.loads((a.out / f"{variant}_{gains}" / "summary.json").read_text())
            rows.append((variant, gains, s))
    head = ["variant", "gains", "success", "95 % CI"] + [c[1] for c in COLUMNS] + ["not settled", "wall [s]"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for variant, gains, s in rows:
        lo, hi = s["success_ci95"]
        p = s["percentiles"]
        vals = [_f(p[c]["p99"]) for c, _ in COLUMNS]
        unsettled = s["runs"] - p["settle_time_position_0p1m_s"]["n"]
        print(
            f"| {variant} | ({gains}) | {100 * s['success_rate']:.1f} % | "
            f"{100 * lo:.1f} – {100 * hi:.1f} % | "
            + " | ".join(vals)
            + f" | {unsettled} | {s['wall_s']:.0f} |"
        )
    return 0


def _f(v):
    return "–" if v is None else f"{v:.3g}"


if __name__ == "__main__":
    sys.exit(main())
