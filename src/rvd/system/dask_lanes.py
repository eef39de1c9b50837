"""DDS lanes on a Dask cluster: ``rvd-mc run --engine dds --scheduler ADDRESS`` (docs/campaigns.md, D85).

Each thread of each worker is a lane: a run is :func:`rvd.system.lanes.run_one_dds` on that worker's
machine, on a ROS_DOMAIN_ID the run leases there for itself (:mod:`rvd.system.domain`: free on that
machine, released when the run ends), so the workers of a rack of bench machines run one campaign and no
two runs share a domain. The nodes are started from the workspace the campaign built (its paths): before
the first run every worker is asked whether those nodes are built where it runs, and a worker that lacks
them stops the campaign with its address and the path. A run's directory is written on the worker's
machine, below the campaign's ``DIR/dds`` (one shared file system: the same tree as ``--lanes``).

Ctrl-C cancels the runs not started; a run in flight finishes on its worker (within the campaign's
``wall_limit_s`` if it sets one) and is not written: ``--resume`` runs it again whole, once those ended. A
worker that dies takes its run with it: Dask gives the run to another worker (the scheduler's
``allowed-failures``), as Trick reassigns a dead slave's run; a run that killed every worker it had is an
``error`` row. A scheduler lost mid-campaign stops it as an interruption (exit 130, ``--resume``). The
workers checked for the nodes are those registered when the campaign connects.
"""
from __future__ import annotations

import socket
import sys
import uuid

from rvd.campaign.draws import draw_run
from rvd.campaign.runner import RunResult, dask_client
from rvd.campaign.spec import Campaign, metric_columns
from rvd.system.lanes import ENGINE, DdsOptions, run_one_dds


def _missing_nodes(ws) -> str:
    """'' when this machine has the campaign's nodes built at ``ws``'s paths (prepared), else what it lacks."""
    return "" if not ws.needs_build() else f"{socket.gethostname()}: no up-to-date build of the nodes at {ws.install}"


def run_on_worker(camp: Campaign, index: int, opts: DdsOptions):
    """One run on this worker, on a domain leased on its machine for this run alone."""
    from rvd.system import domain
    try:
        lease = domain.lease()
    except domain.DomainError as exc:        # every domain of this machine taken: that run's data
        return _lost(camp, index, f"{socket.gethostname()}: {exc}")
    with lease:
        return run_one_dds(camp, index, opts, lease)


def _lost(camp: Campaign, index: int, reason: str) -> RunResult:
    """The ``error`` row of a run no worker could finish (its draw, no metrics)."""
    row = {"run": index, "engine": ENGINE, "controller_node": None, **draw_run(camp, index).columns(),
           "status": "error", "reason": reason, "wall_s": None}
    for c in metric_columns():
        row.setdefault(c, None)
    return RunResult(index, row, None)


def connect(scheduler: str, opts: DdsOptions):
    """A client of the cluster at ``scheduler`` whose every worker has the campaign's nodes built, and its lanes.

    RuntimeError (before any run) when the scheduler does not answer (:func:`dask_client`), the cluster
    has no worker or a worker lacks the built nodes.
    """
    client = dask_client(scheduler)
    try:
        workers = client.scheduler_info()["workers"]
        if not workers:
            raise RuntimeError(f"the Dask cluster at {scheduler} has no workers")
        try:
            answers = client.run(_missing_nodes, opts.workspace)
        except Exception as exc:  # noqa: BLE001 - a worker without rvd (ModuleNotFoundError), a lost connection
            raise RuntimeError(f"the Dask workers of {scheduler} cannot check the nodes: "
                               f"{type(exc).__name__}: {exc}") from None
        lacking = {w: why for w, why in answers.items() if why}
        if lacking:
            raise RuntimeError("; ".join(f"worker {w} ({why})" for w, why in sorted(lacking.items()))
                               + ": build them there first (scripts/_env.sh and colcon, as demo.sh does)")
    except BaseException:
        client.close()
        raise
    return client, sum(int(w.get("nthreads", 1)) for w in workers.values())


def run_dds_dask(client, camp: Campaign, indices, opts: DdsOptions):
    """Yield :class:`RunResult` as runs finish on the workers of ``client`` (:func:`connect`); closes it."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = uuid.uuid4().hex[:12]              # this session's keys: never another campaign's results
    try:
        futures = {client.submit(run_on_worker, camp, i, opts, key=f"rvd-dds-run-{token}-{i}", pure=False): i
                   for i in indices}
        try:
            for f in as_completed(list(futures)):
                try:
                    yield f.result()
                except KilledWorker as exc:     # the run killed its workers (allowed-failures): the run's data
                    yield _lost(camp, futures[f], f"the Dask workers that took it died: {exc}")
                except Exception as exc:  # noqa: BLE001 - the scheduler lost, cancelled: the campaign stops
                    print(f"rvd-mc: the Dask cluster stopped the campaign: {type(exc).__name__}: {exc}",
                          file=sys.stderr)
                    raise KeyboardInterrupt from None      # as an interruption: --resume runs the rest
        finally:
            client.cancel(list(futures))
    finally:
        client.close()
