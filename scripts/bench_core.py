#!/usr/bin/env python3
"""Benchmark of the ROS-free core; prints one JSON object (medians of repeated timings, one run).

controller_step_us_median: one evaluation of the full controller (200 nodes), adaptation included;
plant_step_us_median: one RK4 plant step (0.01 s); inprocess_realtime_factor: simulated seconds per
wall second of the 200 s paper scenario at 10 Hz control and 0.01 s plant step (median of 5 runs).
"""
import json
import statistics
import time

import numpy as np

from rvd.backstepping import make_controller
from rvd.config import ScenarioConfig
from rvd.plant import Plant
from rvd.simulation import run_closed_loop


def median_us(fn, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        ts.append(time.perf_counter_ns() - t0)
    return statistics.median(ts) / 1000.0


def main():
    cfg = ScenarioConfig()
    run_closed_loop(cfg.with_overrides(timing={"duration_s": 1.0}))        # compile / load the numba cache
    plant, ctrl = Plant(cfg), make_controller(cfg, "nn")                  # nn: the network acts every step
    tgt = plant.target_state()
    x = plant.x.copy()
    t = [0.0]

    def ctrl_step():
        t[0] += 0.1
        ctrl.compute(t[0], x, tgt)
    u = np.zeros(6)
    out = {
        "controller_step_us_median": median_us(ctrl_step, 20000),
        "controller_nodes": ctrl.network.nodes,
        "plant_step_us_median": median_us(lambda: plant.step(u, cfg.timing.plant_step_s), 20000),
    }
    walls = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_closed_loop(cfg)
        walls.append(time.perf_counter() - t0)
    out["inprocess_realtime_factor"] = cfg.timing.duration_s / statistics.median(walls)
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    main()
