#!/usr/bin/env python3
"""RBF design study (D4): sweep the spread factor and the node count for both gain sets.

Prints one row per setting: final errors, settle time and effort of the ``full``
controller on the paper scenario. The README's table and the default
``network.spread_factor`` come from this script.

    .venv/bin/python scripts/rbf_sweep.py [--variant full] [--markdown]
"""
import argparse
import itertools

from rvd.control.rbfnn import RBFNetwork
from rvd.params.scenario import load_scenario
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.metrics import compute_metrics


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="full")
    p.add_argument("--spreads", type=float, nargs="+", default=[0.5, 1.0, 2.0, 3.0, 4.0, 6.0])
    p.add_argument("--nodes", type=int, nargs="+", default=[50, 100, 200, 400])
    p.add_argument("--markdown", action="store_true")
    a = p.parse_args()
    cols = ("gains", "nodes", "spread_factor", "eta", "final_r_m", "final_sigma", "settle_0p01m_s",
            "force_impulse_Ns", "torque_impulse_Nms")
    sep = " | " if a.markdown else "  "
    print(("| " if a.markdown else "") + sep.join(cols) + (" |" if a.markdown else ""))
    if a.markdown:
        print("|" + "---|" * len(cols))
    for gains, nodes, sf in itertools.product(("29", "30"), a.nodes, a.spreads):
        cfg = load_scenario(None, controller={"gains": gains, "variant": a.variant},
                            network={"nodes": nodes, "spread_factor": sf})
        r = run_closed_loop(cfg)
        m = compute_metrics(r.t, r.x, r.u, r.h)
        eta = RBFNetwork.from_config(cfg.network).spreads[0]
        st = m["settle_time_position_0p01m_s"]
        row = (gains, str(nodes), f"{sf:g}", f"{eta:.1f}", f"{m['final_position_error_m']:.2e}",
               f"{m['final_attitude_error_mrp']:.2e}", "-" if st is None else f"{st:.1f}",
               f"{m['force_impulse_Ns']:.0f}", f"{m['torque_impulse_Nms']:.1f}")
        print(("| " if a.markdown else "") + sep.join(row) + (" |" if a.markdown else ""), flush=True)


if __name__ == "__main__":
    main()
