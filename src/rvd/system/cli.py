"""``scripts/demo.sh`` (``rvd-system``): the scenario over ROS 2 as separate processes, and its metrics.

    demo.sh [--gains 29|30] [--controller full|robust|nn|nominal|pd|external] [--duration S]
            [--config F.yaml] [--json PATH] [--mode lockstep|realtime] [--speed-factor X]
            [--estimator NAME=VALUE ...] [--estimate-qos reliable|best_effort] [--watchdog-periods N]
            [--intrusion-policy stop|flag|off] [--controller-node NAME ...] [--rig-node NAME ...]
            [--domain-id N] [--out DIR] [--no-record] [--bag-name NAME] [--recorder composed|standalone]
            [--view] [--view-port P] [--view-address A] [--no-scene]

The run is recorded unless --no-record: the output directory (--out, default runs/<timestamp>;
--bag-name NAME puts it at <--out or runs>/NAME) is also a rosbag2 bag for rvd-bag, rvd-report
and rvd-replay. Exit codes (rvd.base.exitcodes): 0 a clean run, 1 a failure, 2 an invalid option,
configuration or parameter, 3 no controller answered (or it was lost), 4 diverged, 5 intruded,
6 altered (handed over, reset or deactivated while it ran), 130 interrupted.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
from dataclasses import fields
from pathlib import Path

from rvd.base import exitcodes
from rvd.params.nodes import GUARD_POLICIES, check_parameter_file
from rvd.params.scenario import VARIANTS, ConfigError, read_parameter_file
from rvd.system.description import CONTROLLERS, RECORDER_PLACEMENTS, VIEW_PLACEMENTS, RunDescription, node_sections
from rvd.system.domain import DomainError, validate

CONTROLLER_CHOICES = VARIANTS + tuple(c for c in CONTROLLERS if c != "adaptive")


def build_parser() -> argparse.ArgumentParser:
    from rvd.params.arguments import add_scenario_args

    p = argparse.ArgumentParser(prog="demo.sh", description="Run plant, estimator and controller as ROS 2 "
                                "processes over DDS and print the metrics table of rvd-sim.")
    add_scenario_args(p, controllers=CONTROLLER_CHOICES, controller_help=(
        "full | robust | nn | nominal: adaptive_controller with that variant; pd: the example rvd_example_pd "
        "controller; external: start no controller and wait for one node publishing /rvd/wrench_cmd"))
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="plant time discipline")
    p.add_argument("--estimator", action="append", default=[], metavar="NAME=VALUE",
                   help="state_estimator error model (rvd.params.estimator.EstimatorConfig), repeatable: e.g. "
                        "delay_s=0.3, position_noise_m=0.01, dropout_probability=0.2, position_bias_m=[0.1,0,0]")
    p.add_argument("--estimate-qos", choices=("reliable", "best_effort"),
                   help="reliability of /rvd/relative/estimate (estimator publisher and controller subscription)")
    p.add_argument("--watchdog-periods", type=int, help="plant: zero wrench after this many periods without command")
    p.add_argument("--startup-timeout", type=float, help="plant: wall s to wait for the loop to close "
                   "(default 60, 600 with --controller external)")
    p.add_argument("--pd-params", type=Path, help="--controller pd: parameter file of pd_controller "
                   "(default: its installed config/pd.yaml)")
    p.add_argument("--speed-factor", type=float, default=1.0, help="realtime: simulated s per wall s")
    p.add_argument("--lockstep-timeout", type=float, help="lockstep: wall s to wait for each wrench")
    p.add_argument("--timeout-policy", choices=("hold_last", "zero"), help="lockstep: wrench after a timeout")
    p.add_argument("--intrusion-policy", choices=GUARD_POLICIES, default="stop",
                   help="a publisher outside the run on a loop topic: stop (zero wrench, end the run; the "
                        "default, safe with hardware), flag (go on, marked), off (not watched)")
    p.add_argument("--controller-node", action="extend", nargs="+", metavar="NAME",
                   help="node(s) allowed to publish /rvd/wrench_cmd, one or several (default: the controller "
                        "started; with --controller external, the one that answers the start-up handshake)")
    p.add_argument("--rig-node", action="extend", nargs="+", metavar="NAME",
                   help="node(s) of the run's rig (graph_guard.rig): may call its state-changing services, e.g. "
                        "the operator's `ros2run rvd_ros bench` (node rvd_bench) or a hand-over rig")
    p.add_argument("--domain-id", help="ROS_DOMAIN_ID, 0..232 (default: $ROS_DOMAIN_ID if exported, else a free "
                                         "one of this machine)")
    p.add_argument("--out", type=Path, help="output directory, also the bag (default runs/<timestamp>)")
    p.add_argument("--no-record", action="store_true", help="do not run bag_recorder")
    p.add_argument("--recorder", choices=RECORDER_PLACEMENTS, default="composed",
                   help="bag_recorder in the plant's process (composed, the default: cheaper for the loop) "
                        "or in a process of its own (standalone)")
    p.add_argument("--bag-name", help="name of the run and its bag: the run goes to <--out or runs>/NAME/")
    p.add_argument("--view", action="store_true",
                   help="serve the run live to Foxglove (live_view, a WebSocket server): open the printed ws:// "
                        "URL in the Foxglove app; no ROS needed on the viewer")
    p.add_argument("--view-port", type=int, default=8765, help="--view: TCP port (default 8765, Foxglove's)")
    p.add_argument("--view-address", default="127.0.0.1",
                   help="--view: address to listen on (default 127.0.0.1: this machine only). Another address, "
                        "e.g. 0.0.0.0, EXPOSES THE VIEW TO THE NETWORK: anyone who reaches the port sees the run "
                        "(no authentication)")
    p.add_argument("--view-placement", choices=VIEW_PLACEMENTS, default="standalone",
                   help="--view: live_view in a process of its own (standalone, the default: no measurable cost "
                        "to the loop while no client watches; a view that fails cannot take the plant down) or in "
                        "the plant's process (composed)")
    p.add_argument("--no-scene", action="store_true",
                   help="do not run scene_publisher (the 3D scene /rvd/scene, in the plant's process)")
    p.add_argument("--timeout", type=float, help="give up after this many wall-clock seconds")
    p.add_argument("--workspace-base", type=Path,
                   help="colcon build/install/log below this directory instead of ros2_ws/")
    return p


def parse_assignments(items) -> dict:
    """``['delay_s=0.3', 'position_bias_m=[0.1, 0, 0]']`` -> ``{'delay_s': 0.3, 'position_bias_m': [0.1, 0, 0]}``.

    Names must be fields of rvd.params.estimator.EstimatorConfig; values are read as YAML.
    """
    from rvd.base.yamlio import YamlError, loads
    from rvd.params.estimator import EstimatorConfig

    known = [f.name for f in fields(EstimatorConfig)]
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().removeprefix("estimator.")
        if not sep or name not in known:
            raise ValueError(f"{item!r}: expected NAME=VALUE with NAME one of {', '.join(known)}")
        try:
            out[name] = loads(value, f"--estimator {name}")
        except YamlError as exc:
            raise ValueError(str(exc)) from None
    return out


def description_from_args(args) -> RunDescription:
    """The run the command line asks for; ConfigError / ValueError naming the bad option."""
    from rvd.params.arguments import scenario_from_args

    controller = args.controller if args.controller in CONTROLLERS else "adaptive"
    cfg = scenario_from_args(args)                   # reads and checks every section of --config
    base = {}
    if args.config is not None:                      # its node sections reach the nodes (lose to options)
        base = node_sections(read_parameter_file(args.config))
    if not args.speed_factor > 0:
        raise ValueError("--speed-factor must be > 0")
    for name in ("lockstep_timeout", "startup_timeout", "timeout"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0")
    estimator = {f"estimator.{k}": v for k, v in parse_assignments(args.estimator).items()}
    plant = {}
    for opt, name in (("lockstep_timeout", "lockstep_timeout_s"), ("timeout_policy", "timeout_policy"),
                      ("watchdog_periods", "watchdog_periods"), ("startup_timeout", "startup_timeout_s")):
        if getattr(args, opt) is not None:
            plant[name] = getattr(args, opt)
    ctl = {}
    if args.estimate_qos:
        estimator["qos_overrides./rvd/relative/estimate.publisher.reliability"] = args.estimate_qos
        ctl["qos_overrides./rvd/relative/estimate.subscription.reliability"] = args.estimate_qos
    view = {"port": args.view_port, "address": args.view_address}
    desc = RunDescription(cfg, mode=args.mode, speed_factor=args.speed_factor, controller=controller,
                          record=not args.no_record, recorder_placement=args.recorder, scene=not args.no_scene,
                          view=args.view, view_placement=args.view_placement, view_params=view,
                          guard_policy=args.intrusion_policy,
                          controller_nodes=tuple(args.controller_node) if args.controller_node else None,
                          rig_nodes=tuple(args.rig_node or ()),
                          plant=plant, estimator=estimator, controller_params=ctl, base=base)
    # the run's whole parameter file, checked as the nodes will check it: a bad value is one line, before any build
    from rvd.base.yamlio import loads
    check_parameter_file(loads(desc.params_text(), "the run's parameters"), "the run's parameters")
    return desc


def main(argv=None) -> int:
    """demo.sh: exit codes of rvd.base.exitcodes; Ctrl-C or SIGTERM at any phase gives 130."""
    from rvd.system.launcher import interrupts_recorded

    with interrupts_recorded():
        try:
            return _main(argv)
        except KeyboardInterrupt:          # between the phases (e.g. while the metrics are printed)
            print("[rvd] interrupted", file=sys.stderr, flush=True)
            return exitcodes.INTERRUPTED


def _main(argv) -> int:
    from rvd.sim.metrics import format_table
    from rvd.system.launcher import RunError, Workspace, flown_by, run, summary_lines

    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    try:
        args = build_parser().parse_args(argv)
        explicit = args.domain_id if args.domain_id is not None else os.environ.get("ROS_DOMAIN_ID") or None
        domain_id = validate(explicit) if explicit is not None else None
        desc = description_from_args(args)
    except KeyboardInterrupt:
        log("[rvd] interrupted")
        return exitcodes.INTERRUPTED
    except (ConfigError, ValueError, DomainError) as exc:
        log(f"demo.sh: invalid configuration: {exc}")
        return exitcodes.USAGE
    ws = Workspace.under(args.workspace_base) if args.workspace_base else Workspace()
    out = (args.out or Path("runs")) / args.bag_name if args.bag_name else args.out
    command = " ".join(shlex.quote(a) for a in ["demo.sh"] + list(sys.argv[1:] if argv is None else argv))
    try:
        outcome = run(desc, out_dir=out, domain_id=domain_id, ws=ws, timeout_s=args.timeout, log=log,
                      launch_command=command, pd_params_file=args.pd_params)
    except KeyboardInterrupt:      # during the build
        log("[rvd] interrupted")
        return exitcodes.INTERRUPTED
    except DomainError as exc:
        log(f"demo.sh: {exc}")
        return exitcodes.USAGE
    except RunError as exc:
        log(f"demo.sh: {exc}")
        return exc.code
    if outcome.interrupted:
        r = outcome.results
        done = f" at t = {r['steps'] * r['control_period_s']:g} s" if r else ""
        log(f"[rvd] interrupted{done}; all nodes stopped" + (f"; bag {outcome.bag}" if outcome.bag else ""))
        return exitcodes.INTERRUPTED
    if outcome.results is None:
        log("demo.sh: the plant wrote no results")
        return exitcodes.FAILURE
    if outcome.metrics is None:                   # results of no step: the run ended before its first
        for line in summary_lines(outcome):
            log(f"[rvd] {line}")
        code = outcome.exit_code()
        log(f"demo.sh: the run ended at step 0 ({outcome.results.get('end_reason', '?')}); results in "
            f"{outcome.results_path}; exit {code} ({exitcodes.NAMES[code]})")
        return code
    print(format_table({flown_by(outcome.results, outcome.label): outcome.metrics}))
    for line in summary_lines(outcome):
        log(f"[rvd] {line}")
    from rvd.base.output import write_json
    write_json(outcome.out_dir / "metrics.json", outcome.metrics)
    finalized = (outcome.out_dir / "metadata.yaml").exists()
    if outcome.bag and finalized:
        log(f"[rvd] bag: {outcome.bag}  (rvd-bag info / rvd-report / rvd-replay {outcome.bag})")
    if args.json:
        write_json(args.json, outcome.metrics)
    code = outcome.exit_code()
    if desc.record and not finalized:
        log(f"demo.sh: the bag in {outcome.out_dir} was not finalized (the recording stopped: see the lines above); "
            f"what it holds: rvd-bag repair {outcome.out_dir}")
        code = code or exitcodes.FAILURE
    if code:
        bad = {n: c for n, c in outcome.exit_codes.items() if c}
        log(f"demo.sh: exit {code} ({exitcodes.NAMES[code]})" + (f"; nodes exited with {bad}" if bad else ""))
    return code


if __name__ == "__main__":
    sys.exit(main())
