#!/usr/bin/env python3
"""Benchmark of the compiled loop and of campaigns; prints one JSON line (run on purpose, not a test).

Every figure is the median of interleaved repeats (``_spread``: [p25, p75] and [min, max]); the machine
is shared, so a figure is not one number. ``_before`` figures time the frozen copy of the original
kernels and loop (tests/reference_loop.py) in the same run.

* ``plant_kernel_us_per_step``, ``controller_kernel_us_per_call``: the kernels inside a compiled loop
  (no Python), 2000 control periods of the paper scenario (10 RK4 steps each) / 2000 calls (200 nodes);
* ``plant_step_call_us``, ``controller_compute_call_us``: the same called from Python (the ROS nodes);
* ``inprocess_realtime_factor``: simulated s per wall s of the 200 s paper scenario, one core, truth
  loop (``run_closed_loop``); ``..._estimated``: with the paper campaign's sensor noise;
* ``mc_runs_per_min``: examples/campaign_paper.yaml (200 s, 200 nodes, dispersed, sensor noise) on all
  cores, wall time of the whole campaign (pool start and kernel loading included);
  ``mc_runs_per_min_per_worker``: per worker count 1..N, and ``mc_scaling_efficiency`` (rate N / (N rate 1));
  ``pool_runs_per_min_before``: the original loop in a plain multiprocessing.Pool(N), as issue 10 measured;
* ``basilisk_*`` (only with a Python that has ``bsk``, ``--basilisk-python``; see docs/campaigns.md):
  ``basilisk_sim_runs_per_min_per_core``, its simulation alone in one process, against our one-worker
  rate (``ratio_to_basilisk_sim_per_core``: the honest comparison of the computing), and
  ``basilisk_framework_runs_per_min``, its Monte Carlo framework as shipped (with its 1 s sleep per
  retained run) on all cores, against ``mc_runs_per_min`` (``ratio_to_basilisk_framework``).

    python scripts/bench_mc.py [--runs 200] [--repeats 3] [--quick] [--basilisk-python PY]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("reference_loop", ROOT / "tests" / "reference_loop.py")
ref = importlib.util.module_from_spec(spec)
sys.modules["reference_loop"] = ref          # its numba cache refers to the module by this name
spec.loader.exec_module(ref)

from rvd.campaign.runner import run_local, warm_up  # noqa: E402
from rvd.campaign.spec import load_campaign  # noqa: E402
from rvd.control.backstepping import controller_step, make_controller  # noqa: E402
from rvd.dynamics.plant import Plant, rk4_steps, rk4_work  # noqa: E402
from rvd.params.scenario import ScenarioConfig  # noqa: E402
from rvd.sim.closed_loop import run_closed_loop  # noqa: E402
from rvd.sim.compiled import run_compiled  # noqa: E402

CAMPAIGN = ROOT / "examples" / "campaign_paper.yaml"


@njit(cache=False)
def _plant_new(x, p, work, kin, K, n_sub, u):
    for k in range(K):
        rk4_steps(x, (k * n_sub) * p.h, u, n_sub, p, work, kin)


@njit(cache=False)
def _plant_old(x, K, n_sub, h, m, J, J_inv, orb, dn, amp, u):
    for k in range(K):
        x = ref.rk4_propagate(x, (k * n_sub) * h, u, h, n_sub, m, J, J_inv, orb, dn, amp)
    return x


@njit(cache=False)
def _ctrl_new(p, st, x, tgt, K, u):
    for k in range(K):
        controller_step(p, st, x, tgt, 0.1, u)


@njit(cache=False)
def _ctrl_old(x, tgt, K, args):
    """The original kernel's 24 positional arguments: x, tgt, dt, then ``args``."""
    for k in range(K):
        ref.controller_step(x, tgt, 0.1, *args)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def stat(xs) -> dict:
    xs = sorted(xs)
    q = np.percentile(xs, [25, 75])
    return {
        "median": round(statistics.median(xs), 4),
        "iqr": [round(float(q[0]), 4), round(float(q[1]), 4)],
        "range": [round(xs[0], 4), round(xs[-1], 4)],
        "n": len(xs),
    }


class Kernels:
    """The per-kernel measurements, before and after, on the paper scenario."""

    def __init__(self):
        cfg = ScenarioConfig()
        self.cfg = cfg
        self.plant = Plant(cfg)
        self.K, self.n_sub = 2000, 10
        self.u = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.2])
        self.ctrl = make_controller(cfg, "nn")  # nn: the network acts every call
        self.rc = ref.RefController(cfg, "nn")
        self.tgt = self.plant.target_state()
        self.x = self.plant.x.copy()
        self.work, self.kin = rk4_work(), np.empty((3, 4))
        for f in (self.plant_new, self.plant_old, self.ctrl_new, self.ctrl_old):
            f()  # compile

    def plant_new(self):
        x, per, p = self.plant.x.copy(), self.K * self.n_sub, self.plant.params
        return timed(lambda: _plant_new(x, p, self.work, self.kin, self.K, self.n_sub, self.u)) / per * 1e6

    def plant_old(self):
        p, per = self.plant, self.K * self.n_sub
        args = (p.h, p._m, p._J, p._J_inv, p._orb, p._dist_n, p._dist_amp, self.u)
        return timed(lambda: _plant_old(p.x.copy(), self.K, self.n_sub, *args)) / per * 1e6

    def ctrl_new(self):
        c = self.ctrl
        c.reset()
        c.compute(0.0, self.x, self.tgt)
        return timed(lambda: _ctrl_new(c.params, c.state, self.x, self.tgt.as_array(), self.K, np.empty(6))) \
            / self.K * 1e6

    def ctrl_old(self):
        c = ref.RefController(self.cfg, "nn")
        c.compute(0.0, self.x, self.tgt.as_array())
        nc = self.cfg.network
        args = (c.m_hat, c.J_hat, c.K1, c.K2, 2, c._sw_mode, c._sw_bounds, self.cfg.switching.order,
                c._lit_ab, c.network.centres, c.network.inv_eta2, nc.iota, nc.chi_epsilon, nc.varpi, c._g1,
                c._g2, nc.vartheta, c.W_hat, c.Theta_hat, c._held, c.diag)
        return timed(lambda: _ctrl_old(self.x, self.tgt.as_array(), self.K, args)) / self.K * 1e6

    def plant_call_new(self):
        p = self.plant
        return timed(lambda: [p.step(self.u, 0.1) for _ in range(500)]) / 500 * 1e6

    def plant_call_old(self):
        p = ref.RefPlant(self.cfg)
        return timed(lambda: [p.step(self.u, 0.1) for _ in range(500)]) / 500 * 1e6

    def ctrl_call_new(self):
        c = self.ctrl
        return timed(lambda: [c.compute(0.1 * k, self.x, self.tgt) for k in range(1, 2001)]) / 2000 * 1e6

    def ctrl_call_old(self):
        c, tg = self.rc, self.tgt.as_array()
        return timed(lambda: [c.compute(0.1 * k, self.x, tg) for k in range(1, 2001)]) / 2000 * 1e6


def _old_run(args):
    cfg, i = args
    rng = np.random.default_rng(i)
    c = cfg.with_overrides(
        initial_state={"r_m": list(np.array(cfg.initial_state.r_m) * rng.uniform(0.9, 1.1, 3))},
        spacecraft={"mass_kg": cfg.spacecraft.mass_kg * rng.uniform(0.95, 1.05)},
    )
    ref.run_closed_loop(c)
    return i


def pool_rate_before(workers: int, runs: int) -> float:
    """The original loop in a plain multiprocessing.Pool (issue 10's baseline: 432 runs/min)."""
    cfg = ScenarioConfig()
    t0 = time.perf_counter()
    with mp.get_context("fork").Pool(workers) as pool:
        list(pool.imap_unordered(_old_run, [(cfg, i) for i in range(runs)]))
    return runs / (time.perf_counter() - t0) * 60.0


def campaign_rate(camp, workers: int, runs: int) -> float:
    t0 = time.perf_counter()
    n = sum(1 for _ in run_local(camp, range(runs), workers))
    return n / (time.perf_counter() - t0) * 60.0


def basilisk_python(given: str | None) -> str | None:
    """The Python that has Basilisk: --basilisk-python, $RVD_BASILISK_PYTHON, or this one if it imports it.

    Basilisk pins older matplotlib, pandas, pillow and tqdm than this project: give it a venv of its
    own (``python3 -m venv /tmp/bsk && /tmp/bsk/bin/pip install bsk``).
    """
    given = given or os.environ.get("RVD_BASILISK_PYTHON")
    if given:
        return given
    return sys.executable if importlib.util.find_spec("Basilisk") is not None else None


def basilisk(py: str, *args) -> float:
    """scripts/bench_bsk.py run by ``py``: its runs/min."""
    import subprocess

    out = subprocess.run([py, str(Path(__file__).with_name("bench_bsk.py")), *args], capture_output=True,
                         text=True, check=True, timeout=1800)
    return float(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per campaign measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="the largest worker count")
    ap.add_argument(
        "--quick", action="store_true", help="fewer runs and repeats (a smoke test of the script)"
    )
    ap.add_argument("--basilisk-python", help="a Python with bsk installed (default: $RVD_BASILISK_PYTHON)")
    a = ap.parse_args()
    if a.quick:
        a.runs, a.repeats = 20, 2
    warm_up()
    cfg = ScenarioConfig()
    camp = load_campaign(CAMPAIGN)
    loop = camp.loop
    k = Kernels()
    ref.run_closed_loop(cfg.with_overrides(timing={"duration_s": 1.0}))
    m: dict[str, list] = {}
    bsk_py = basilisk_python(a.basilisk_python)

    def add(name, v):
        m.setdefault(name, []).append(v)

    for _ in range(a.repeats):  # interleaved: every figure once per round
        add("plant_kernel_us_per_step", k.plant_new())
        add("plant_kernel_us_per_step_before", k.plant_old())
        add("controller_kernel_us_per_call", k.ctrl_new())
        add("controller_kernel_us_per_call_before", k.ctrl_old())
        add("plant_step_call_us", k.plant_call_new())
        add("plant_step_call_us_before", k.plant_call_old())
        add("controller_compute_call_us", k.ctrl_call_new())
        add("controller_compute_call_us_before", k.ctrl_call_old())
        for _ in range(3):
            add("inprocess_realtime_factor", 200.0 / timed(lambda: run_closed_loop(cfg)))
            add("inprocess_realtime_factor_before", 200.0 / timed(lambda: ref.run_closed_loop(cfg)))
            add("inprocess_realtime_factor_estimated", 200.0 / timed(lambda: run_compiled(cfg, loop)))
        for w in range(1, a.workers + 1):
            add(f"mc_runs_per_min_workers_{w}", campaign_rate(camp, w, a.runs))
        add("pool_runs_per_min_before", pool_rate_before(a.workers, max(20, a.runs // 5)))
        if bsk_py:
            add("basilisk_sim_runs_per_min_per_core", basilisk(bsk_py, "--sim-only", "--runs", "5"))
            add("basilisk_framework_runs_per_min", basilisk(bsk_py, "--runs", "40", "--workers", str(a.workers)))
    out = {name: stat(v) for name, v in m.items()}
    per_worker = {w: out.pop(f"mc_runs_per_min_workers_{w}") for w in range(1, a.workers + 1)}
    res = {
        "inprocess_realtime_factor": out["inprocess_realtime_factor"]["median"],
        "mc_runs_per_min": per_worker[a.workers]["median"],
        "mc_runs_per_min_per_worker": {str(w): s["median"] for w, s in per_worker.items()},
        "mc_scaling_efficiency": round(
            per_worker[a.workers]["median"] / (a.workers * per_worker[1]["median"]), 3
        ),
        "mc_runs": a.runs,
        "repeats": a.repeats,
        "workers": a.workers,
        "_spread": {**out, **{f"mc_runs_per_min_workers_{w}": s for w, s in per_worker.items()}},
    }
    if bsk_py:
        sim, fw = out["basilisk_sim_runs_per_min_per_core"]["median"], out["basilisk_framework_runs_per_min"]["median"]
        res["basilisk_sim_runs_per_min_per_core"] = sim
        res["basilisk_framework_runs_per_min"] = fw
        res["ratio_to_basilisk_sim_per_core"] = round(per_worker[1]["median"] / sim, 1)
        res["ratio_to_basilisk_framework"] = round(res["mc_runs_per_min"] / fw, 1)
    print(json.dumps(res))


if __name__ == "__main__":
    sys.exit(main())
