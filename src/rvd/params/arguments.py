"""The command-line options of a scenario that ``rvd-sim`` and ``demo.sh`` share, and reading them.

The options override the ``--config`` file, which is read and checked whole by the nodes' own
tables (:func:`rvd.params.nodes.load_scenario_checked`) before anything runs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from rvd.params import budget
from rvd.params.nodes import load_scenario_checked
from rvd.params.scenario import GAIN_PRESETS, VARIANTS


def scenario_from_args(args, variants=VARIANTS):
    """The scenario of --config with the --gains/--controller/--duration overrides applied.

    ``variants``: the --controller values that name a variant of the scenario (others, such as
    the launcher's ``pd``, leave the scenario's variant as it is).
    """
    over = {"controller": {}, "timing": {}}
    if args.gains:
        over["controller"]["gains"] = args.gains
    if args.controller in variants:
        over["controller"]["variant"] = args.controller
    if args.duration is not None:
        over["timing"]["duration_s"] = args.duration
    cfg = load_scenario_checked(args.config, **over)
    budget.check(cfg, force=getattr(args, "force", False))
    return cfg


def add_scenario_args(p: argparse.ArgumentParser, controllers=VARIANTS, controller_help="controller variant") -> None:
    """The options ``rvd-sim`` and ``demo.sh`` share (``controllers``: the --controller choices)."""
    p.add_argument("--gains", choices=sorted(GAIN_PRESETS), help="gain preset, eq. (29) or (30)")
    p.add_argument("--controller", choices=controllers, help=controller_help)
    p.add_argument("--duration", type=float, help="simulated time [s] (a whole number of control periods)")
    p.add_argument("--config", type=Path, help="scenario YAML (ROS parameter-file shape)")
    p.add_argument("--json", type=Path, help="write the metrics JSON here")
    p.add_argument("--force", action="store_true",
                   help="run a scenario estimated to compute for more than an hour")
