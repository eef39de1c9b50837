"""rvd-mc: dispersion campaigns (Monte Carlo) of the in-process closed loop, or of the nodes over DDS.

    rvd-mc run CAMPAIGN.yaml --out DIR [--runs N] [--workers N] [--engine local|dask|dds]
               [--scheduler ADDRESS] [--resume]
               [--lanes N] [--controller adaptive|pd|external] [--controller-node NAME] [--domain-id N]
               [--controller-command CMD] [--lockstep-timeout S]
               [--keep-runs failed|all|none] [--cold-starts]
    rvd-mc report DIR [--out HTML_DIR]
    rvd-mc extract DIR --run I -o FILE
    rvd-mc compare DIR_A DIR_B

``run`` checks the whole campaign (every run's draw and budget) before the first run, then writes each
run to DIR as it finishes (docs/campaigns.md); ``--resume`` finishes an interrupted campaign.
``--engine dds`` runs each run as a lockstep run of the nodes over DDS (:mod:`rvd.system.lanes`; with
``--scheduler`` on a Dask cluster's workers, :mod:`rvd.system.dask_lanes`). ``extract``
writes run I's parameter file: ``rvd-sim --config FILE`` reproduces its row.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import sys
import time
from pathlib import Path

from rvd.base import exitcodes
from rvd.base.progress import Progress
from rvd.cli.helptext import plain
from rvd.params import budget
from rvd.params.scenario import ConfigError

PROG = "rvd-mc"
TABLE_PERIOD_S = 30.0        # runs.parquet is rewritten from the journal this often during a campaign


def _err(msg: str, code: int = exitcodes.USAGE) -> int:
    print(f"{PROG}: {msg}", file=sys.stderr)
    return code


def _check_draws(camp, n: int):
    """Every run's draw builds a valid scenario within the budget: the first problem as ConfigError."""
    from rvd.campaign.draws import draw_run
    for i in range(n):
        try:
            d = draw_run(camp, i)
            budget.check(d.scenario)
        except ConfigError as exc:
            raise ConfigError(f"run {i}: {exc}") from None


def cmd_run(args) -> int:
    from rvd.campaign.runner import dask_client, run_dask, run_local
    from rvd.campaign.spec import load_campaign
    from rvd.campaign.store import CampaignStore
    client = lanes = None                            # --scheduler: the Dask client (and its DDS lanes)
    try:
        camp = load_campaign(args.campaign)
        store = CampaignStore(args.out)
        if args.resume:
            stored, stored_runs, _ = store.load()
            if stored.raw != camp.raw:
                raise ConfigError(f"{args.campaign}: differs from the campaign {args.out} was started with "
                                  f"({args.out}/campaign.yaml); resume with that file or give a new --out")
            if args.runs is not None and args.runs != stored_runs:
                raise ConfigError(f"--runs {args.runs}: {args.out} was started with {stored_runs} runs")
            n = stored_runs
        else:
            n = args.runs if args.runs is not None else camp.runs
            if n < 1:
                raise ConfigError(f"--runs: must be >= 1, got {n}")
        if args.engine == "local" and args.scheduler:
            raise ConfigError("--scheduler needs --engine dask (or dds: DDS lanes on the cluster's workers)")
        engine_id, dds = _engine(args)
        if args.resume and store.engine() != engine_id:
            raise ConfigError(f"{args.out} was started with the engine {store.engine()}, not {engine_id}; "
                              "resume with the same --engine and --controller")
        workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
        if workers < 1:
            raise ConfigError(f"--workers: must be >= 1, got {workers}")
        _check_draws(camp, n)
        if dds is not None:
            from rvd.system.lanes import prepare
            dds = prepare(dds)                      # the nodes built once, before anything is written
            if args.scheduler:
                from rvd.system.dask_lanes import connect
                client, lanes = connect(args.scheduler, dds)  # its workers have the nodes, or nothing runs
        elif args.engine == "dask" and args.scheduler:
            client = dask_client(args.scheduler)    # it answers, or nothing is written
        if not args.resume:
            store.create(camp, n, engine=engine_id)
    except (ConfigError, OSError, RuntimeError) as exc:
        if client is not None:
            client.close()
        if isinstance(exc, ConfigError):
            return _err(f"invalid campaign: {exc}")
        if isinstance(exc, OSError):
            return _err(f"cannot use {args.out}: {exc.strerror or exc}", exitcodes.FAILURE)
        # rvd.system.launcher.RunError: colcon failed; a Dask worker without the nodes or no scheduler
        return _err(f"cannot run the nodes: {exc}", exitcodes.FAILURE)

    done = store.done()
    todo = [i for i in range(n) if i not in done]
    counts = {s: 0 for s in ("failed", "diverged", "error")}
    for r in done.values():
        if r["status"] in counts:
            counts[r["status"]] += 1
    if dds is None and camp.retain_bags != "none":
        print(f"{PROG}: retain.bags: {camp.retain_bags}: the in-process engine records no bags (over DDS, "
              "--engine dds, each kept run's directory is its bag; one run's bag: rvd-mc extract, then "
              "demo.sh --config)", file=sys.stderr)
    if dds is not None and args.scheduler:
        from rvd.system.dask_lanes import run_dds_dask
        engine = run_dds_dask(client, camp, todo, dds)
        where = f"{lanes} lanes: the worker threads of {args.scheduler}, controller {dds.controller}"
    elif dds is not None:
        from rvd.system.lanes import run_dds
        engine = run_dds(camp, todo, args.lanes, dds)
        where = f"{args.lanes} lane{'s' * (args.lanes > 1)}, controller {dds.controller}"
    elif args.engine == "local":
        engine, where = run_local(camp, todo, workers), f"{workers} workers"
    else:
        engine = run_dask(camp, todo, client, workers)
        where = args.scheduler or f"{workers} workers"
    print(f"{PROG}: {len(todo)} of {n} runs to do ({len(done)} done) on {args.engine} ({where})", file=sys.stderr)
    wall0 = time.perf_counter()
    writer = store.writer()
    prog = Progress(n, PROG, "runs", fmt=lambda v: f"{v:.0f}")
    prog.set(len(done), **counts)
    interrupted = False
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    next_table = time.monotonic() + TABLE_PERIOD_S
    try:
        for res in engine:
            writer.add(res)
            st = res.row["status"]
            if st in counts:
                counts[st] += 1
            prog.update(1, **counts)
            if time.monotonic() >= next_table:          # a long campaign's table is readable while it runs
                store.write_table(camp)
                next_table = time.monotonic() + TABLE_PERIOD_S
    except KeyboardInterrupt:
        interrupted = True
    finally:
        engine.close()
        writer.close()
        prog.close()
        signal.signal(signal.SIGTERM, previous)
        wall = time.perf_counter() - wall0
        finished = len(store.done())
        store.add_session(wall, finished - len(done))
        store.write_table(camp)
    if interrupted:
        print(
            f"{PROG}: interrupted: {finished} of {n} runs done; `{PROG} run {args.campaign} --out {args.out} "
            f"--resume` finishes the campaign",
            file=sys.stderr,
        )
        return exitcodes.INTERRUPTED
    from rvd.campaign.report import summarize

    summ, _ = summarize(store)
    lo, hi = summ["success_ci95"]
    print(
        f"{summ['succeeded']} of {summ['runs']} runs met the criteria: {100 * summ['success_rate']:.1f} % "
        f"(95 % CI {100 * lo:.1f} .. {100 * hi:.1f} %); {summ['status_counts']}; this session {wall:.1f} s, "
        f"{(finished - len(done)) / wall * 60:.0f} runs/min"
    )
    print(
        f"wrote {args.out}/runs.parquet and summary.json; `{PROG} report {args.out}` writes the HTML report",
        file=sys.stderr,
    )
    return exitcodes.OK


def _engine(args):
    """(campaign.yaml's engine, the DDS engine's options or None); ConfigError for a bad combination."""
    from rvd.campaign.store import INPROCESS_ENGINE
    dds_only = [o for o, v in (("--lanes", args.lanes != 1), ("--controller", args.controller != "adaptive"),
                               ("--controller-node", bool(args.controller_node)),
                               ("--lockstep-timeout", args.lockstep_timeout is not None),
                               ("--keep-runs", args.keep_runs != "failed"),
                               ("--workspace-base", args.workspace_base is not None),
                               ("--domain-id", args.domain_id is not None),
                               ("--controller-command", args.controller_command is not None),
                               ("--cold-starts", args.cold_starts)) if v]
    if args.engine != "dds":
        if dds_only:
            raise ConfigError(f"{', '.join(dds_only)}: only with --engine dds")
        return dict(INPROCESS_ENGINE), None
    from rvd.system.lanes import DdsOptions, check_options
    from rvd.system.launcher import Workspace
    if args.workers is not None:
        raise ConfigError("--workers: not with --engine dds (its runs go on --lanes lanes)")
    if args.lanes < 1:
        raise ConfigError(f"--lanes: must be >= 1, got {args.lanes}")
    if args.scheduler and args.lanes != 1:
        raise ConfigError("--lanes: not with --scheduler (the threads of the cluster's workers are the lanes)")
    command = _command(args.controller_command)
    if args.scheduler and args.controller == "external" and not command:
        raise ConfigError("--controller external: one lane on the controller's domain, not with --scheduler "
                          "(or give --controller-command: a controller started per run on each run's domain)")
    opts = DdsOptions(controller=args.controller, controller_nodes=tuple(args.controller_node or ()),
                      lockstep_timeout_s=args.lockstep_timeout, runs_dir=str(args.out.resolve() / "dds"),
                      keep=args.keep_runs,           # absolute: a Dask worker's working directory is its own
                      workspace=Workspace.under(args.workspace_base.resolve()) if args.workspace_base else None,
                      domain_id=args.domain_id, controller_command=command, warm_start=not args.cold_starts)
    try:
        check_options(opts, args.lanes)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return opts.identity(), opts


def _command(text):
    """--controller-command's argument list (shell words, no shell); ConfigError for an empty or unclosed one."""
    if text is None:
        return ()
    try:
        words = tuple(shlex.split(text))
    except ValueError as exc:
        raise ConfigError(f"--controller-command: {exc} in {text!r}") from None
    if not words:
        raise ConfigError("--controller-command: empty")
    return words


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def cmd_report(args) -> int:
    from rvd.campaign.report import write_report
    from rvd.campaign.store import CampaignStore

    store = CampaignStore(args.dir)
    try:
        camp, _, _ = store.load()
        store.write_table(camp)                 # from the journal: after a crash too
        summ, path = write_report(store, args.out)
    except ConfigError as exc:
        return _err(str(exc))
    lo, hi = summ["success_ci95"]
    print(
        f"success {summ['succeeded']} / {summ['runs']} ({100 * summ['success_rate']:.1f} %, 95 % CI "
        f"{100 * lo:.1f} .. {100 * hi:.1f} %)"
    )
    print(f"wrote {store.path / 'summary.json'} and {path}", file=sys.stderr)
    return exitcodes.OK


def cmd_extract(args) -> int:
    from rvd.campaign.draws import draw_run
    from rvd.campaign.store import CampaignStore

    store = CampaignStore(args.dir)
    try:
        camp, runs, _ = store.load()
        if not 0 <= args.run < runs:
            raise ConfigError(f"--run {args.run}: the campaign has runs 0 .. {runs - 1}")
        d = draw_run(camp, args.run)
        row = store.done().get(args.run)
        if row is not None:
            for k, v in d.columns().items():
                if k in row and row[k] != v:
                    raise ConfigError(
                        f"run {args.run}: {k} draws {v!r} here but {row[k]!r} in the table "
                        "(another rvd version?)"
                    )
    except ConfigError as exc:
        return _err(str(exc))
    text = (
        f"# Run {args.run} of the campaign {store.path} (seed {camp.seed}), extracted by {PROG}.\n"
        f"# rvd-sim --config {args.o} reproduces its row; "
        f"./scripts/demo.sh --config {args.o} runs it over DDS.\n"
        + d.parameter_file()
    )
    try:
        Path(args.o).write_text(text)
    except OSError as exc:
        return _err(f"cannot write {args.o}: {exc.strerror or exc}", exitcodes.FAILURE)
    print(f"wrote {args.o}", file=sys.stderr)
    return exitcodes.OK


def cmd_compare(args) -> int:
    from rvd.campaign import stats
    from rvd.campaign.store import CampaignStore

    try:
        a, b = CampaignStore(args.dir_a), CampaignStore(args.dir_b)
        camp_a, _, _ = a.load()
        b.load()
        ta, tb = stats.read_table(a.path / "runs.parquet"), stats.read_table(b.path / "runs.parquet")
        res = stats.paired(ta, tb, [c for c in camp_a.param_columns() if c in ta])
    except (ConfigError, ValueError, OSError) as exc:
        return _err(f"cannot compare: {exc}")
    print(
        f"{res['runs']} paired runs: success A {res['success_a']}, B {res['success_b']}; ok in A only "
        f"{res['ok_a_only']}, in B only {res['ok_b_only']} (McNemar exact p = {res['p_mcnemar']:.3g})"
    )
    w = max(len(k) for k in res["metrics"]) + 2
    print(
        "metric (B - A)".ljust(w)
        + "".join(h.rjust(12) for h in ("median", "mean", "p10", "p90", "B lower", "p Wilcoxon"))
    )
    for k, m in res["metrics"].items():
        vals = [m["median"], m["mean"], m["p10"], m["p90"], m["b_lower"], m["p_wilcoxon"]]
        print(k.ljust(w) + "".join(("-" if v is None else f"{v:.4g}").rjust(12) for v in vals))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return exitcodes.OK


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=plain(__doc__.splitlines()[0]))
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a campaign")
    r.add_argument("campaign", type=Path, metavar="CAMPAIGN.yaml")
    r.add_argument("--out", type=Path, required=True, metavar="DIR", help="campaign directory")
    r.add_argument(
        "--runs", type=int, help="the first N runs of the campaign's draws (default: the file's runs)"
    )
    r.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    r.add_argument("--engine", choices=("local", "dask", "dds"), default="local",
                   help="local, dask: the in-process loop; dds: the nodes over DDS")
    r.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://host:8786 (--engine dask default: a local cluster of --workers "
             "processes; --engine dds: the DDS lanes run on its workers, a lane per worker thread)",
    )
    r.add_argument("--resume", action="store_true", help="finish the campaign in DIR")
    d = r.add_argument_group("--engine dds (each run the nodes over DDS, as demo.sh --config runs it)")
    d.add_argument("--lanes", type=int, default=1, help="runs in parallel, each lane on a leased domain (default 1)")
    d.add_argument("--controller", choices=("adaptive", "pd", "external"), default="adaptive",
                   help="adaptive: adaptive_controller with the campaign's variant; pd: rvd_example_pd's node; "
                        "external: a running node (--controller-node, --domain-id), given each run through "
                        "its ~/reset")
    d.add_argument("--domain-id", type=int, metavar="N",
                   help="--controller external: the ROS_DOMAIN_ID the controller runs on (one lane)")
    d.add_argument("--controller-command", metavar="CMD",
                   help="--controller external: the command starting the controller node (shell words, no "
                        "shell), run for each run on its lane's domain and stopped when the run ends; e.g. "
                        "'ros2 run my_pkg my_node --ros-args --params-file my.yaml' (its parameters, the use of "
                        "simulated time included, are the command's)")
    d.add_argument("--controller-node", action="append", metavar="NAME",
                   help="node(s) allowed to publish /rvd/wrench_cmd (default: the controller started)")
    d.add_argument("--lockstep-timeout", type=float, metavar="S",
                   help="plant: wall s to wait for each wrench (default: the plant's, 1 s)")
    d.add_argument("--keep-runs", choices=("failed", "all", "none"), default="failed",
                   help="which runs keep their directory DIR/dds/run_<i> (logs, run.yaml, results): default "
                        "the runs that are not ok")
    d.add_argument("--cold-starts", action="store_true",
                   help="start every node from its executable (default: forked from the lane's warm server, "
                        "its imports done; run.json's warm_started says which, D88)")
    d.add_argument("--workspace-base", type=Path,
                   help="colcon build/install/log below this directory instead of ros2_ws/ (as demo.sh's)")
    r.set_defaults(fn=cmd_run)
    s = sub.add_parser("report", help="summary.json and report.html of a campaign")
    s.add_argument("dir", type=Path, metavar="DIR")
    s.add_argument("--out", type=Path, metavar="HTML_DIR", help="where report.html goes (default: DIR)")
    s.set_defaults(fn=cmd_report)
    e = sub.add_parser("extract", help="one run's parameter file (rvd-sim --config, demo.sh --config)")
    e.add_argument("dir", type=Path, metavar="DIR")
    e.add_argument("--run", type=int, required=True, metavar="I")
    e.add_argument("-o", required=True, metavar="FILE")
    e.set_defaults(fn=cmd_extract)
    c = sub.add_parser("compare", help="paired differences of two campaigns on the same draws")
    c.add_argument("dir_a", type=Path, metavar="DIR_A")
    c.add_argument("dir_b", type=Path, metavar="DIR_B")
    c.add_argument("--json", type=Path, help="also write the comparison as JSON")
    c.set_defaults(fn=cmd_compare)
    args = p.parse_args(argv)
    try:
        return args.fn(args)
    except KeyboardInterrupt:
        return _err("interrupted", exitcodes.INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
