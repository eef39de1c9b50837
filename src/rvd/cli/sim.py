"""``rvd-sim``: the in-process closed loop, its metrics table, JSON and figures."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config import GAIN_PRESETS, VARIANTS, ConfigError, load_scenario
from ..metrics import compute_metrics, format_table
from ..simulation import run_closed_loop


def scenario_from_args(args):
    """The scenario of --config with the --gains/--controller/--duration overrides applied."""
    over = {"controller": {}, "timing": {}}
    if args.gains:
        over["controller"]["gains"] = args.gains
    if args.controller:
        over["controller"]["variant"] = args.controller
    if args.duration:
        over["timing"]["duration_s"] = args.duration
    return load_scenario(args.config, **over)


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The options ``rvd-sim`` and ``demo.sh`` share."""
    p.add_argument("--gains", choices=sorted(GAIN_PRESETS), help="gain preset, eq. (29) or (30)")
    p.add_argument("--controller", choices=VARIANTS, help="controller variant")
    p.add_argument("--duration", type=float, help="simulated time [s]")
    p.add_argument("--config", type=Path, help="scenario YAML (ROS parameter-file shape)")
    p.add_argument("--json", type=Path, help="write the metrics JSON here")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rvd-sim", description=__doc__)
    add_scenario_args(p)
    p.add_argument("--plots", type=Path, help="write the paper's figures (PNG) into this directory; "
                   "Figs. 7-10 compare with a second run using the other gain preset")
    args = p.parse_args(argv)
    try:
        cfg = scenario_from_args(args)
    except ConfigError as exc:
        print(f"rvd-sim: invalid configuration: {exc}", file=sys.stderr)
        return 2
    label = f"{cfg.controller.variant}, gains ({cfg.controller.gains})"
    run = run_closed_loop(cfg, label=label, progress=True)
    metrics = compute_metrics(run.t, run.x, run.u, run.h)
    print(format_table({label: metrics}))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(metrics, indent=2) + "\n")
    if args.plots:
        from ..plots import figure_set
        runs, errs = [run], {}
        if run.diag is not None and cfg.controller.variant != "nominal":
            errs[0] = run.approximation_error(cfg)
        other = "30" if cfg.controller.gains == "29" else "29"
        if cfg.controller.gains in GAIN_PRESETS and not (cfg.controller.K1 or cfg.controller.K2):
            cfg2 = cfg.with_overrides(controller={"gains": other})
            runs.append(run_closed_loop(cfg2, label=f"{cfg.controller.variant}, gains ({other})", progress=True))
        files = figure_set(runs, args.plots, errs)
        print(f"wrote {len(files)} figures to {args.plots}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
