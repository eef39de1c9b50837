"""Running a campaign's runs: one run (:func:`run_one`), a local process pool, or a Dask cluster.

A job is (campaign, run index): the worker draws the run itself (:func:`rvd.campaign.draws.draw_run`),
runs the compiled loop (:func:`rvd.sim.compiled.run_compiled`), takes the metrics of ``rvd-sim``
(:meth:`rvd.sim.closed_loop.RunSeries.metrics`), judges the criteria and samples the retained series.
Whatever happens, a :class:`RunResult` comes back: status ``ok`` (met the criteria), ``failed``,
``diverged`` (``RunSeries.diverged``) or ``error`` (an exception, or the wall-time limit) with its
reason. Engines yield results as runs finish; the caller stores them at once.
"""
from __future__ import annotations

import os
import signal
import time
import traceback
import uuid
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from rvd.campaign.draws import draw_run
from rvd.campaign.spec import Campaign, metric_columns
from rvd.control.backstepping import BacksteppingController
from rvd.control.rbfnn import RBFNetwork
from rvd.sim.arbiter import StepState
from rvd.sim.compiled import WallTimeExceeded, run_compiled
from rvd.sim.metrics import network_coverage


INPROCESS = "inprocess"      # the engine column of the local and Dask engines (the same numbers)


@dataclass
class RunResult:
    index: int
    row: dict                                  # table columns of the run
    series: np.ndarray | None = None           # (len(campaign.series), samples) or None


def flat_metrics(m: dict) -> dict:
    """rvd-sim's metrics dict as table columns (see :func:`rvd.campaign.spec.metric_columns`)."""
    out = {}
    for k, v in m.items():
        if k in ("peak_force_N", "peak_torque_Nm"):
            out.update({f"{k}_{i}": float(x) for i, x in enumerate(v)})
        elif k == "h_fraction":
            for r in ("nn_only", "blend", "robust_only"):
                out[f"h_fraction_{r}"] = None if v is None else float(v[r])
        else:
            out[k] = v
    return out


def retained_series(run, names, every: int, samples: int) -> np.ndarray:
    """The retained series at every ``every``-th control step, NaN after the run ended (samples,)."""
    x, u = run.x, run.u
    full = {"r_norm": np.linalg.norm(x[:, 0:3], axis=1), "sigma_norm": np.linalg.norm(x[:, 3:6], axis=1),
            "v_norm": np.linalg.norm(x[:, 6:9], axis=1), "omega_norm": np.linalg.norm(x[:, 9:12], axis=1),
            "f_norm": np.linalg.norm(u[:, 0:3], axis=1), "tau_norm": np.linalg.norm(u[:, 3:6], axis=1),
            "h": run.h}
    out = np.full((len(names), samples), np.nan)
    for j, name in enumerate(names):
        s = full[name][::every][:samples]
        out[j, :len(s)] = s
    return out


@lru_cache(maxsize=8)
def _network(variant, nodes, iota, spread_factor, seed, phase_nodes, phase_spread_factor):
    """Centres and spreads are a function of the variant and these numbers: built once per worker."""
    from rvd.params.scenario import NetworkConfig
    return RBFNetwork.for_variant(
        NetworkConfig(nodes=nodes, iota=iota, spread_factor=spread_factor, seed=seed, phase_nodes=phase_nodes,
                      phase_spread_factor=phase_spread_factor), variant)


def _controller(cfg) -> BacksteppingController:
    nc = cfg.network
    net = _network(cfg.controller.variant, nc.nodes, nc.iota, nc.spread_factor, nc.seed, nc.phase_nodes,
                   nc.phase_spread_factor)
    return BacksteppingController(cfg, network=net)


def judged(camp: Campaign, metrics: dict, diverged: str) -> dict:
    """A run's metric columns, status and reason: ``diverged`` (its reason), else the criteria met or missed."""
    m = flat_metrics(metrics)
    if diverged:
        return {**m, "status": "diverged", "reason": diverged}
    missed = [c.describe() for c in camp.criteria if not c.met(m.get(c.column))]
    return {**m, "status": "failed" if missed else "ok", "reason": ("not " + "; not ".join(missed)) if missed else ""}


def step_counters(command_state: np.ndarray, dropped: int) -> dict:
    """The counter columns of a run from the state of each step's command (rvd.sim.arbiter.StepState)."""
    return {"steps": int(len(command_state)),
            "held_steps": int(np.count_nonzero(command_state == StepState.HELD)),
            "watchdog_steps": int(np.count_nonzero(command_state == StepState.WATCHDOG)),
            "dropped_samples": int(dropped)}


def retain_every(camp: Campaign) -> int:
    """Control steps between retained samples."""
    return int(round(camp.retain_period_s / camp.scenario["timing"]["control_period_s"]))


def run_one(camp: Campaign, index: int) -> RunResult:
    """Run ``index`` of the campaign, never raising: errors become status ``error`` with their text."""
    t0 = time.perf_counter()
    row: dict = {"run": index}
    series = None
    try:
        d = draw_run(camp, index)
        row.update(d.columns())
        cfg = d.scenario
        ctrl = _controller(cfg)
        run = run_compiled(cfg, d.loop if d.loop.active() else None, ctrl, wall_limit_s=camp.wall_limit_s)
        row.update(judged(camp, run.metrics(network_coverage(cfg, run.t, run.x, ctrl)), run.diverged))
        row.update(step_counters(run.meta["command_state"], int(run.meta.get("dropped", 0))))
        series = retained_series(run, camp.series, retain_every(camp), samples_per_run(camp))
    except WallTimeExceeded as exc:
        row["status"], row["reason"] = "error", f"wall-time limit: {exc}"
    except Exception as exc:  # noqa: BLE001 - a run's failure is data, not a crash
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" ({tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        row["status"], row["reason"] = "error", f"{type(exc).__name__}: {exc}{where}"
    for c in metric_columns():
        row.setdefault(c, None)
    row.update(engine=INPROCESS, controller_node=None)
    row["wall_s"] = time.perf_counter() - t0
    return RunResult(index, row, series)


def samples_per_run(camp: Campaign) -> int:
    """Retained samples per series: t = 0, period, ..., duration."""
    T = camp.scenario["timing"]["control_period_s"]
    K = int(round(camp.scenario["timing"]["duration_s"] / T))
    return K // retain_every(camp) + 1


def warm_up() -> None:
    """Load (or compile) the kernels of a whole run once in this process."""
    from rvd.params.estimator import EstimatorConfig
    from rvd.params.loop import LoopConfig
    from rvd.params.scenario import ScenarioConfig

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 0.2}, network={"nodes": 2})
    run_compiled(cfg)
    run_compiled(cfg, LoopConfig(EstimatorConfig(position_noise_m=1e-3, delay_s=0.1)))


def _pool_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the campaign
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    warm_up()


def run_local(camp: Campaign, indices, workers: int):
    """Yield :class:`RunResult` as runs finish, on a pool of ``workers`` processes (1: in this process)."""
    indices = list(indices)
    if workers <= 1:
        warm_up()
        for i in indices:
            yield run_one(camp, i)
        return
    import multiprocessing as mp

    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_pool_init)
    try:
        pending = set()
        it = iter(indices)
        for i in it:  # keep a few runs queued per worker, not all of them
            pending.add(pool.submit(run_one, camp, i))
            if len(pending) >= 4 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(run_one, camp, nxt))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


CONNECT_TIMEOUT_S = 30.0           # wall s to reach a Dask scheduler


def dask_client(scheduler: str):
    """A client of the Dask scheduler at ``scheduler``; RuntimeError naming it when none answers in time."""
    from distributed import Client

    try:
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s")
    except Exception as exc:  # noqa: BLE001 - OSError (no answer), ValueError (no address): said, not a traceback
        raise RuntimeError(f"--scheduler {scheduler}: no Dask scheduler answers "
                           f"({type(exc).__name__}: {exc})") from None


def run_dask(camp: Campaign, indices, client, workers: int):
    """Yield :class:`RunResult` as runs finish on a Dask cluster (``client``, :func:`dask_client`; None: a
    local cluster of ``workers`` processes); closes the client."""
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if client is None:
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        client = Client(cluster)
    try:
        client.run(warm_up)
        token = uuid.uuid4().hex[:12]          # this session's keys: never another campaign's results
        futures = [client.submit(run_one, camp, i, key=f"rvd-run-{token}-{i}", pure=False) for i in indices]
        try:
            for f in as_completed(futures):
                yield f.result()
        finally:
            client.cancel(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
