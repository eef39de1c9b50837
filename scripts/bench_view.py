#!/usr/bin/env python3
"""Benchmark the live view's and the scene's cost to the lockstep loop (real processes over DDS).

    .venv/bin/python scripts/bench_view.py [--duration 300] [--groups 5] [--kinds K ...]

The 10 Hz lockstep loop of the paper scenario (``--duration`` simulated seconds, not recorded:
the recorder's own cost is bench_recorder_dds's) is run by the launcher in these kinds:

* ``noscene``: no scene_publisher (``--no-scene``);
* ``plain``: the default run: scene_publisher composed into the plant's process, no view;
* ``view``: ``--view`` (live_view composed into the plant's process), no client;
* ``view_client``: ``--view`` and a Foxglove-protocol WebSocket client (tests/foxglove_ws.py, in
  this process) subscribed to every channel for the whole run (live_view then subscribes every
  topic and forwards every message);
* ``standalone``, ``standalone_client``: live_view as a process of its own, without and with the client.

in ``--groups`` interleaved groups (the kinds in order, then reversed, alternately: a drift of
the shared machine's load cancels). The real-time factor of a run is simulated time / the
plant's loop wall time. Prints one JSON object: per kind the median, min, max and the runs;
per kind the cost against ``plain`` (``noscene`` against ``plain`` is the scene's cost, as a
gain) in percent of the real-time factor, per group, with its median and spread (min, max).
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from foxglove_ws import collect, wait_for_port  # noqa: E402

from rvd.params.scenario import ScenarioConfig  # noqa: E402
from rvd.system import launcher  # noqa: E402
from rvd.system.description import RunDescription  # noqa: E402

KINDS = ("noscene", "plain", "view", "view_client", "standalone", "standalone_client")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_kind(ws, duration: float, kind: str) -> dict:
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": duration})
    port = free_port()
    view = kind.startswith("view") or kind.startswith("standalone")
    desc = RunDescription(
        cfg,
        record=False,
        scene=kind != "noscene",
        view=view,
        view_placement="standalone" if kind.startswith("standalone") else "composed",
        view_params={"port": port},
    )
    stop = threading.Event()
    got = {}

    def client():
        wait_for_port(port, 60)
        got.update(collect(port, None, 600, until=stop.is_set))

    thread = None

    def started(_procs):
        nonlocal thread
        if kind.endswith("client"):
            thread = threading.Thread(target=client, daemon=True)
            thread.start()

    with tempfile.TemporaryDirectory(prefix="rvd_bench_view_") as tmp:
        out = launcher.run(
            desc,
            out_dir=Path(tmp) / "run",
            ws=ws,
            timeout_s=600,
            log=lambda s: None,
            on_started=started,
            echo=False,
        )
    stop.set()
    if thread is not None:
        thread.join(timeout=30)
    r = out.results
    if r is None or not r["complete"] or any(c != 0 for c in out.exit_codes.values()):
        raise SystemExit(f"bench_view: run ({kind}) failed: {out.exit_codes}")
    return {
        "rtf": r["steps"] * r["control_period_s"] / r["loop_wall_s"],
        "forwarded": len(got.get("messages", [])),
    }


def spread(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {
        "median": round(float(np.median(v)), 2),
        "min": round(float(v.min()), 2),
        "max": round(float(v.max()), 2),
        "runs": [round(float(x), 2) for x in v],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=300.0, help="simulated time of each run [s]")
    p.add_argument("--groups", type=int, default=5, help="interleaved groups of runs (one run per kind each)")
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    p.add_argument("--workspace-base", type=Path, help="colcon build/install/log below this directory")
    args = p.parse_args(argv)
    ws = launcher.Workspace.under(args.workspace_base) if args.workspace_base else launcher.Workspace()
    ws.ensure_built(lambda s: print(s, file=sys.stderr))
    kinds = [k for k in KINDS if k in args.kinds]
    rtf = {k: [] for k in kinds}
    forwarded = {k: [] for k in kinds}
    t0 = time.monotonic()
    for g in range(args.groups):
        for kind in kinds if g % 2 == 0 else kinds[::-1]:
            res = run_kind(ws, args.duration, kind)
            rtf[kind].append(res["rtf"])
            forwarded[kind].append(res["forwarded"])
            print(
                f"[bench_view] group {g + 1}/{args.groups} {kind}: {res['rtf']:.1f}x real time"
                + (f", {res['forwarded']} messages to the client" if res["forwarded"] else "")
                + f" ({time.monotonic() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    out = {
        "view_rtf": {k: spread(v) for k, v in rtf.items()},
        "view_duration_s": args.duration,
        "view_groups": args.groups,
        "cpu_count": os.cpu_count(),
        "view_client_messages_median": {k: int(np.median(v)) for k, v in forwarded.items() if max(v)},
    }
    if "plain" in rtf:
        out["view_cost_pct_vs_plain"] = {
            k: spread([100.0 * (1.0 - b / a) for a, b in zip(rtf["plain"], rtf[k])])
            for k in kinds
            if k != "plain"
        }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
