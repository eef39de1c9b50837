"""rvd-sim: the in-process closed loop of the paper's scenario, its metrics table, JSON and figures.

A --config file may also carry the estimator's error model (``state_estimator: estimator.*``) and
the plant's lockstep rules (``plant_sim: command_lag_s, timeout_policy, watchdog_periods``): the
run is then the lockstep loop with those errors, as over DDS (``rvd-mc extract`` writes such files).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rvd.base import exitcodes
from rvd.cli.helptext import plain
from rvd.base.output import write_json
from rvd.params.arguments import add_scenario_args, scenario_from_args
from rvd.params.loop import load_loop
from rvd.params.scenario import GAIN_PRESETS, ConfigError
from rvd.sim.closed_loop import approximation_error, progress_printer, run_closed_loop
from rvd.sim.compiled import run_compiled
from rvd.sim.metrics import format_table, network_coverage


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rvd-sim", description=plain(__doc__))
    add_scenario_args(p)
    p.add_argument("--plots", type=Path, help="write the paper's figures (PNG) into this directory; "
                   "Figs. 7-10 compare with a second run using the other gain preset")
    args = p.parse_args(argv)
    try:
        cfg = scenario_from_args(args)
        loop = load_loop(args.config)
    except ConfigError as exc:
        print(f"rvd-sim: invalid configuration: {exc}", file=sys.stderr)
        return exitcodes.USAGE
    label = f"{cfg.controller.variant}, gains ({cfg.controller.gains})"
    try:
        if loop.active():
            print("rvd-sim: estimator errors / command lag from the file's node sections: lockstep loop",
                  file=sys.stderr)
            report = progress_printer(label, cfg)
            try:
                run = run_compiled(cfg, loop, label=label, on_chunk=report)
            finally:
                report.close()
        else:
            run = run_closed_loop(cfg, label=label, progress=True)
    except KeyboardInterrupt:
        print("rvd-sim: interrupted", file=sys.stderr)
        return exitcodes.INTERRUPTED
    metrics = run.metrics(network_coverage(cfg, run.t, run.x))
    print(format_table({label: metrics}))
    if run.diverged:
        print(f"rvd-sim: DIVERGED at t = {run.diverged_at_s:g} s ({run.diverged}): the run was ended there",
              file=sys.stderr)
    code = exitcodes.DIVERGED if run.diverged else exitcodes.OK
    if args.json and not write_json(args.json, metrics):
        code = code or exitcodes.FAILURE
    if args.plots:
        from rvd.report.plots import figure_set
        runs, errs = [run], {}
        if run.diag is not None and cfg.controller.variant != "nominal":
            errs[0] = approximation_error(run, cfg)
        other = "30" if cfg.controller.gains == "29" else "29"
        if cfg.controller.gains in GAIN_PRESETS and not (cfg.controller.K1 or cfg.controller.K2):
            cfg2 = cfg.with_overrides(controller={"gains": other})
            runs.append(run_closed_loop(cfg2, label=f"{cfg.controller.variant}, gains ({other})", progress=True))
        try:
            files = figure_set(runs, args.plots, errs)
            print(f"wrote {len(files)} figures to {args.plots}", file=sys.stderr)
        except OSError as exc:
            print(f"rvd-sim: cannot write the figures to {args.plots}: {exc.strerror or exc}", file=sys.stderr)
            code = code or exitcodes.FAILURE
    return code


if __name__ == "__main__":
    sys.exit(main())
