"""The DDS engine of ``rvd-mc run --engine dds``: each campaign run a lockstep run of the nodes over DDS.

A *lane* is one worker process that holds one leased ROS_DOMAIN_ID (:mod:`rvd.system.domain`) for the
whole campaign and runs its share of the runs one after the other; lanes run in parallel
(``--lanes N``, a :class:`concurrent.futures.ProcessPoolExecutor` of N processes). A run is exactly
what ``rvd-mc extract`` writes and ``demo.sh --config FILE`` runs: the run's drawn parameter file
(:meth:`rvd.campaign.draws.RunDraw.parameter_file`: scenario, estimator and plant sections) is written
to the run's directory and read by demo.sh's own parser (:func:`rvd.system.cli.description_from_args`);
the launcher (:func:`rvd.system.launcher.run`) starts plant_sim, state_estimator and the controller
node on the lane's domain and stops them when the plant ends (docs/campaigns.md, "The DDS engine";
docs/decisions.md D61-D64).

The row is made by the in-process engine's own rules (:func:`rvd.campaign.runner.judged`,
:func:`~rvd.campaign.runner.step_counters`, :func:`~rvd.campaign.runner.retained_series`) from the
plant's results; a run the launcher could not finish (a node died, the plant ended without its
controller, an intruder, the wall-time limit) is status ``error`` with the launcher's reason and the
plant's end reason and exit code. Nothing of a run survives in the lane but its domain.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from rvd.base import exitcodes
from rvd.campaign.draws import draw_run
from rvd.campaign.runner import RunResult, judged, retain_every, retained_series, samples_per_run, step_counters
from rvd.campaign.spec import Campaign, metric_columns
from rvd.system.description import CONTROLLERS
from rvd.system.external_controller import announce_run, user_controller

ENGINE = "dds"
KEEP = ("failed", "all", "none")        # which runs' directories (logs, parameter file, run.json, results) stay


@dataclass(frozen=True)
class DdsOptions:
    """What a DDS campaign runs against: the controller (``adaptive``: the file's variant of adaptive_controller;
    ``pd``: rvd_example_pd), the nodes allowed to command, the lockstep timeout, where the runs go."""
    controller: str = "adaptive"
    controller_nodes: tuple = ()
    lockstep_timeout_s: float | None = None     # None: the plant's (rvd.params.nodes, 1 s)
    runs_dir: str = "dds"                       # the runs' directories: <runs_dir>/run_<index>
    keep: str = "failed"
    workspace: object = None                    # rvd.system.launcher.Workspace (None: the repository's)
    domain_id: int | None = None                # external: the domain of the user's controller (one lane)
    reset_timeout_s: float = 30.0               # external: wait for its ~/reset
    controller_command: tuple = ()              # external: the user's command starting the node, per run
    warm_start: bool = True                     # the nodes forked from the lane's warm server (D88)

    def identity(self) -> dict:
        """What makes the rows (campaign.yaml's engine; --resume must go on with the same)."""
        ident = {"engine": ENGINE, "controller": self.controller, "controller_nodes": list(self.controller_nodes)}
        return {**ident, "controller_command": list(self.controller_command)} if self.controller_command else ident

    def demo_arguments(self, config: Path, record: bool = False) -> list[str]:
        """The demo.sh command line of one run (no scene; a bag only when the campaign's ``retain.bags`` keeps
        some: the run's directory is then its bag, the recorder composed into the plant's process)."""
        args = ["--config", str(config), "--no-scene"] + ([] if record else ["--no-record"])
        if self.controller != "adaptive":
            args += ["--controller", self.controller]
        for n in self.controller_nodes:
            args += ["--controller-node", n]
        if self.lockstep_timeout_s is not None:
            args += ["--lockstep-timeout", repr(float(self.lockstep_timeout_s))]
        if self.controller == "external":
            args += ["--startup-timeout", repr(self.reset_timeout_s + 60.0)]   # it is up: it answers soon
        return args


def check_options(opts: DdsOptions, lanes: int = 1) -> None:
    """ValueError naming a bad option."""
    if opts.controller not in CONTROLLERS:
        raise ValueError(f"--controller {opts.controller}: one of {', '.join(CONTROLLERS)}")
    if opts.controller == "external":
        running = opts.domain_id is not None and lanes == 1 and not opts.controller_command
        if not opts.controller_nodes or not (running or (opts.controller_command and opts.domain_id is None)):
            raise ValueError("--controller external: give --controller-node NAME and either --domain-id N (a "
                             "running node on domain N, called through NAME/reset before each run; one lane) "
                             "or --controller-command CMD (the command starting the node, run per run on the "
                             "lane's domain)")
    elif opts.domain_id is not None or opts.controller_command:
        raise ValueError("--domain-id, --controller-command: only with --controller external")
    if opts.keep not in KEEP:
        raise ValueError(f"--keep-runs {opts.keep}: one of {', '.join(KEEP)}")
    if opts.lockstep_timeout_s is not None and not opts.lockstep_timeout_s > 0:
        raise ValueError("--lockstep-timeout must be > 0")


# --- one run in a lane ------------------------------------------------------------------------------

_LANE: dict = {}                 # the lane's lease (one per worker process, held for the campaign)


def _lane_init(domain_id=None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # between runs; a run takes Ctrl-C itself (the launcher's)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    from rvd.system import domain
    _LANE["lease"] = domain.lease(domain_id, require_free=False) if domain_id is not None else domain.lease()
    _LANE["fixed"] = domain_id is not None


def run_one_dds(camp: Campaign, index: int, opts: DdsOptions, lease=None) -> RunResult:
    """Run ``index`` of the campaign over DDS on the lane's domain; never raises but KeyboardInterrupt."""
    from rvd.system.cli import build_parser, description_from_args
    from rvd.system.launcher import RunError, Workspace, interrupts_recorded, run

    t0 = time.perf_counter()
    lease = lease or _LANE["lease"]
    row: dict = {"run": index, "engine": ENGINE, "controller_node": None}
    series = ctl = None
    out = Path(opts.runs_dir) / f"run_{index:06d}"
    shutil.rmtree(out, ignore_errors=True)           # a run cut short by Ctrl-C is run again whole
    out.mkdir(parents=True)
    try:
        d = draw_run(camp, index)
        row.update(d.columns())
        config = out / "run.yaml"
        config.write_text(f"# run {index} of campaign {camp.name} (seed {camp.seed}), as rvd-mc extract writes it\n"
                          + d.parameter_file())
        desc = description_from_args(build_parser().parse_args(opts.demo_arguments(config, camp.retain_bags != "none")))
        if opts.controller == "external" and not opts.controller_command:
            failed = announce_run(opts.workspace, opts.controller_nodes, opts.reset_timeout_s, lease, out)
            if failed:
                raise RunError(failed)
        ws, log = opts.workspace or Workspace(), _log_to(out / "launcher.log")
        with interrupts_recorded(), user_controller(opts.controller_command, opts.workspace, lease, out) as ctl:
            starter = warm_starter(ws, desc, lease, log) if opts.warm_start else None
            outcome = run(desc, out_dir=out, domain_id=lease, ws=ws, timeout_s=camp.wall_limit_s, log=log,
                          echo=False, build=False, starter=starter)
        if outcome.interrupted:
            raise KeyboardInterrupt
        row.update(_row_of(camp, outcome))
        r = outcome.results
        if r is not None and row["status"] != "error":
            series = retained_series(SimpleNamespace(x=r["x"], u=r["u"], h=r["h"]), camp.series,
                                     retain_every(camp), samples_per_run(camp))
    except RunError as exc:
        first = str(exc).splitlines()[0]
        row["status"] = "error"
        row["reason"] = (f"wall-time limit: {first}" if "did not finish within" in first else first)
    except Exception as exc:  # noqa: BLE001 - a parameter the nodes refuse, a full disk: the run's data
        where = str(exc).splitlines()[0] if str(exc) else ""
        row["status"], row["reason"] = "error", f"{type(exc).__name__}: {where}"
    if ctl is not None and ctl.exited is not None and row["status"] == "error":
        row["reason"] += f"; the controller command exited with code {ctl.exited} before the run ended"
    for c in metric_columns():
        row.setdefault(c, None)
    row["wall_s"] = time.perf_counter() - t0
    _keep_what_stays(out, opts.keep, camp.retain_bags, row["status"] != "ok")
    if row["status"] == "error" and _LANE.get("lease") is lease and not _LANE.get("fixed"):
        _new_domain()                   # no trace of a failed run (a killed node's endpoints) meets the next
    return RunResult(index, row, series)


_WARM: dict = {}                 # this process's warm server, by workspace (a Dask worker's threads share it)
_WARM_LOCK = threading.Lock()


def warm_starter(ws, desc, lease, log):
    """This process's warm server (:mod:`rvd.system.warm_start`), started at its first run and stopped when the
    process ends; None (cold starts, said once in the run's log) when it cannot start."""
    from multiprocessing import util

    from rvd.system.warm_start import WarmStarter

    key = str(ws.install)
    with _WARM_LOCK:
        if key not in _WARM:
            try:
                _WARM[key] = WarmStarter(ws.environment(lease.domain_id), [s.executable for s in desc.processes()])
                util.Finalize(None, _WARM[key].close, exitpriority=10)
            except (OSError, RuntimeError) as exc:
                _WARM[key] = None
                log(f"[rvd] warm starts off in this lane ({exc}): every node starts from its executable")
        return _WARM[key]


def _keep_what_stays(out: Path, keep_runs: str, bags: str, failed: bool) -> None:
    """The run's directory stays by ``--keep-runs`` or because its bag stays (``retain.bags``: a failed run's
    or every run's); a directory kept for its logs alone loses its bag files."""
    bag = bags == "all" or (bags == "failed" and failed)
    if bag or keep_runs == "all" or (keep_runs == "failed" and failed):
        if not bag:
            for f in [*out.glob("*.mcap"), out / "metadata.yaml"]:
                f.unlink(missing_ok=True)
        return
    shutil.rmtree(out, ignore_errors=True)


def _new_domain() -> None:
    from rvd.system import domain
    old = _LANE["lease"]
    _LANE["lease"] = domain.lease()
    old.release()


def _log_to(path: Path):
    def log(line: str) -> None:
        with open(path, "a", encoding="utf-8") as f:
            f.write(line + "\n")
    return log


def _row_of(camp: Campaign, outcome) -> dict:
    """The row of a run the launcher finished: the in-process rules on the plant's results."""
    r = outcome.results
    code = outcome.exit_code()
    flown = [c["node"] for c in json.loads(str((r or {}).get("controllers_json", "[]")))
             if c["steps"] and c["node"].startswith("/")]          # not the command lag's steps of no wrench
    row = {"controller_node": "+".join(flown) or None}
    if r is None or outcome.metrics is None:
        end = (r or {}).get("end_reason", "no results")
        return {**row, "status": "error",
                "reason": f"the plant ended at step 0: {end} (exit {code} {exitcodes.NAMES.get(code, '')})"}
    row.update(step_counters(r["command_state"][: int(r["steps"])], _dropped(r)))
    if code not in (exitcodes.OK, exitcodes.DIVERGED):
        why = ("; ".join(f"{i['node']}: {i['why']}" for i in outcome.intrusions)
               or "; ".join(outcome.altered) or str(r.get("end_reason", "")))      # altered (D73): why
        return {**row, **judged(camp, outcome.metrics, ""), "status": "error",
                "reason": f"{why} at step {int(r['steps'])} of {int(r['steps_planned'])} "
                          f"(exit {code} {exitcodes.NAMES.get(code, '')})"}
    judged_row = judged(camp, outcome.metrics, outcome.diverged)
    if outcome.stuck_teardowns:                  # the run is whole; the row says what else happened (D87)
        note = f"{', '.join(outcome.stuck_teardowns)}: {TEARDOWN_NOTE}"
        judged_row["reason"] = "; ".join(t for t in (judged_row["reason"], note) if t)
    return {**row, **judged_row}


TEARDOWN_NOTE = "teardown hung after the run, ended by its alarm"     # a row's note of D87


def without_teardown_note(reason: str) -> str:
    """A row's reason without its D87 note (what the run itself says: an in-process row has none)."""
    head, sep, tail = reason.rpartition("; ")
    last = tail if sep else reason
    if not last.endswith(": " + TEARDOWN_NOTE):
        return reason
    return head if sep else ""


def _dropped(r: dict) -> int:
    """Samples the estimator dropped (its last status; rvd.sim.estimator.EstimatorModel's count)."""
    peers = json.loads(str(r.get("peers_by_node_json", "{}")))
    return int(next((v.get("dropped", 0) for n, v in peers.items() if n.endswith("state_estimator")), 0))


# --- the lanes ----------------------------------------------------------------------------------------

def prepare(opts: DdsOptions, log=None) -> DdsOptions:
    """The options with their workspace built (once, before the lanes start); RunError if colcon fails."""
    from rvd.system.launcher import Workspace

    ws = opts.workspace or Workspace()
    ws.ensure_built(log or (lambda s: print(s, file=sys.stderr, flush=True)))
    return DdsOptions(**{**opts.__dict__, "workspace": ws})


def run_dds(camp: Campaign, indices, lanes: int, opts: DdsOptions):
    """Yield :class:`RunResult` as runs finish, on ``lanes`` lanes (worker processes, a leased domain each)."""
    import multiprocessing as mp

    opts = prepare(opts)
    indices = list(indices)
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    pool = ProcessPoolExecutor(max_workers=lanes, mp_context=ctx, initializer=_lane_init, initargs=(opts.domain_id,))
    try:
        it = iter(indices)
        pending = {pool.submit(run_one_dds, camp, i, opts) for i in [next(it) for _ in range(min(lanes, len(indices)))]}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(run_one_dds, camp, nxt, opts))
                yield f.result()
    finally:
        for p in list(getattr(pool, "_processes", {}).values()):   # stop the runs in flight (each its nodes)
            try:
                os.kill(p.pid, signal.SIGINT)
            except (ProcessLookupError, OSError):
                pass
        pool.shutdown(wait=True, cancel_futures=True)
