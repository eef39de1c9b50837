#!/usr/bin/env python3
"""The full-orbit figure of docs/verification.md ("Docking anywhere on the orbit"): docs/full_orbit.png.

    python scripts/orbit_figure.py [--out docs/full_orbit.png] [--grid 73]

Left: ‖r‖, ‖σ‖ and h over one full orbit (9483 s, D1) from perigee (D2) for the paper's controller
``full`` and for ``anywhere`` (D75-D79), the paper's scenario otherwise (in-process, the compiled loop of
rvd-sim). Right: the final ‖r‖ of the 200 s run against the initial true anomaly ν(0) on a grid of
``--grid`` values over (−π, π], both variants, with the 1 cm bound. About 20 s on one core.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvd.params.scenario import ScenarioConfig  # noqa: E402
from rvd.sim.compiled import run_compiled  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ORBIT_S = 9483.0
VARIANTS = (("full", "full (the paper)", "tab:red"), ("anywhere", "anywhere (D75-D79)", "tab:blue"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "full_orbit.png")
    ap.add_argument("--grid", type=int, default=73)
    a = ap.parse_args()
    fig = plt.figure(figsize=(12, 7.5))
    gs = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
    ax_r, ax_s, ax_h = (fig.add_subplot(gs[i, 0]) for i in range(3))
    ax_n = fig.add_subplot(gs[:, 1])
    nus = -np.pi + 2.0 * np.pi * (np.arange(a.grid) + 1) / a.grid
    for variant, label, colour in VARIANTS:
        cfg = ScenarioConfig().with_overrides(controller={"variant": variant}, timing={"duration_s": ORBIT_S})
        run = run_compiled(cfg)
        ax_r.semilogy(run.t, np.linalg.norm(run.x[:, 0:3], axis=1), color=colour, lw=0.8, label=label)
        ax_s.semilogy(run.t, np.linalg.norm(run.x[:, 3:6], axis=1), color=colour, lw=0.8)
        ax_h.plot(run.t[:-1], run.h, color=colour, lw=0.8)
        final = []
        for nu0 in nus:
            c = ScenarioConfig().with_overrides(controller={"variant": variant}, orbit={"true_anomaly0_rad": nu0})
            final.append(run_compiled(c).metrics()["final_position_error_m"])
        ax_n.semilogy(nus, final, "o-", ms=3, color=colour, lw=0.8, label=label)
        late = np.linalg.norm(run.x[run.t >= 120.0, 0:3], axis=1).max()
        print(f"{variant}: one orbit, max ‖r‖ from 120 s {late:.4g} m",
              file=sys.stderr)
    for ax in (ax_r, ax_s):
        ax.axvline(120.0, color="0.6", lw=0.6, ls=":")
    ax_r.axhline(0.01, color="k", lw=0.6, ls="--")
    ax_s.axhline(1e-3, color="k", lw=0.6, ls="--")
    ax_r.set_ylabel("‖r‖ [m]")
    ax_s.set_ylabel("‖σ‖")
    ax_h.set_ylabel("h")
    ax_h.set_xlabel("t [s] (one orbit from perigee)")
    ax_r.legend(loc="upper right", fontsize=8)
    ax_r.set_title("one full orbit, the paper's scenario, gains (29)")
    ax_n.axhline(0.01, color="k", lw=0.6, ls="--")
    ax_n.set_xlabel("initial true anomaly ν(0) [rad]")
    ax_n.set_ylabel("final ‖r‖ of the 200 s run [m]")
    ax_n.set_title("where on the orbit the run starts")
    ax_n.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
