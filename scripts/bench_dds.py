#!/usr/bin/env python3
"""Benchmark the ROS 2 loop: lockstep over DDS at 10 Hz and 100 Hz control; prints one JSON object.

    .venv/bin/python scripts/bench_dds.py [--duration 200] [--repeats 1] [--domain-id N]

Three processes (plant_sim -> state_estimator -> adaptive_controller -> plant_sim) on a private
ROS_DOMAIN_ID, localhost only, the paper scenario for ``--duration`` s, lockstep:

* ``dds_lockstep_realtime_factor_10hz`` / ``_100hz``: simulated time / wall time of the loop
  (from the first wrench to the last step, measured in the plant; process start-up and
  discovery excluded, reported as ``dds_startup_s_*``); 100 Hz is control_period_s 0.01;
* ``dds_cycle_ms_median`` / ``dds_cycle_ms_p99``: per step, truth published -> wrench of that
  stamp received back by the plant (10 Hz run; the 100 Hz figures have ``_100hz`` appended);
* ``dds_controller_compute_ms_median_*``: ctrl.compute alone, from the status topic;
* ``dds_final_state_rel_err_10hz``: |x_K - x_K(run_closed_loop)| / |x_K(run_closed_loop)|.

With ``--repeats N`` each figure is the median over N runs (``_spread``: [p25, p75] of the real-time
factors and cycle medians). With ``--baseline DIR`` (a checkout of another revision) the two are timed
interleaved, N pairs: the median and [p25, p75] of each, and of the ratios of the pairs.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rvd.params.scenario import ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.system import domain as domains
from rvd.system.description import RunDescription
from rvd.system.launcher import Workspace, run


def one_run(cfg, domain_id, ws) -> dict:
    with tempfile.TemporaryDirectory(prefix='rvd_bench_') as tmp:
        t0 = time.monotonic()
        out = run(RunDescription(cfg, record=False), out_dir=Path(tmp) / 'run', domain_id=domain_id, ws=ws,
                  timeout_s=600, log=lambda s: None, echo=False)
        total = time.monotonic() - t0
    r = out.results
    if r is None or not r['complete']:
        raise SystemExit('bench_dds: the run did not complete')
    cyc = r['cycle_s'][r['cycle_s'] >= 0] * 1e3
    sim = r['steps'] * r['control_period_s']
    return {'realtime_factor': sim / r['loop_wall_s'], 'cycle_ms_median': float(np.median(cyc)),
            'cycle_ms_p99': float(np.percentile(cyc, 99)),
            'compute_ms_median': float(np.nanmedian(r['compute_time_s']) * 1e3),
            'startup_s': total - r['loop_wall_s'], 'timeouts': int(r['timeouts']), 'x_final': r['x'][-1]}


def baseline_run(root: Path, duration: float, domain_id: int) -> dict:
    """One run of another checkout's own bench_dds.py (its code, its workspace): its JSON figures."""
    env = {**os.environ, 'PYTHONPATH': str(root / 'src'), 'ROS_DOMAIN_ID': str(domain_id),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    out = subprocess.run([sys.executable, 'scripts/bench_dds.py', '--duration', str(duration),
                          '--domain-id', str(domain_id)], cwd=root, env=env, capture_output=True, text=True,
                         timeout=1800)
    if out.returncode != 0:
        raise SystemExit(f'bench_dds: the baseline run failed:\n{out.stderr[-2000:]}')
    return json.loads(out.stdout.strip().splitlines()[-1])


def _stats(values) -> dict:
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return {'median': round(float(med), 3), 'iqr': [round(float(q1), 3), round(float(q3), 3)]}


def compare(args, ws, domain) -> dict:
    """--baseline: this code and the baseline's, interleaved (A B B A ...), --repeats pairs."""
    keys = ('dds_lockstep_realtime_factor_10hz', 'dds_lockstep_realtime_factor_100hz', 'dds_cycle_ms_median',
            'dds_cycle_ms_median_100hz')
    runs = {'this': [], 'baseline': []}
    for i in range(args.repeats):
        for who in (('this', 'baseline') if i % 2 == 0 else ('baseline', 'this')):
            if who == 'this':
                runs[who].append(figures(args.duration, 1, ws, domain))
            else:
                runs[who].append(baseline_run(args.baseline, args.duration, domain.domain_id))
    out = {'dds_compare_pairs': args.repeats, 'dds_compare_baseline': str(args.baseline)}
    for k in keys:
        this = [r[k] for r in runs['this']]
        base = [r[k] for r in runs['baseline']]
        out[k] = {'this': _stats(this), 'baseline': _stats(base),
                  'ratio_this_over_baseline': _stats([a / b for a, b in zip(this, base)])}
    return out


def figures(duration: float, repeats: int, ws, domain) -> dict:
    """The figures of the docstring, medians over ``repeats`` runs."""
    base = ScenarioConfig().with_overrides(timing={'duration_s': duration})
    out = {}
    for tag, period in (('10hz', 0.1), ('100hz', 0.01)):
        cfg = base.with_overrides(timing={'control_period_s': period})
        runs = [one_run(cfg, domain, ws) for _ in range(repeats)]
        med = {k: float(np.median([r[k] for r in runs])) for k in runs[0] if k != 'x_final'}
        for k in ('realtime_factor', 'cycle_ms_median'):
            q1, q3 = np.percentile([r[k] for r in runs], [25, 75])
            out.setdefault('_spread', {})[f'{k}_{tag}'] = [round(float(q1), 3), round(float(q3), 3)]
        out[f'dds_lockstep_realtime_factor_{tag}'] = round(med['realtime_factor'], 2)
        suffix = '' if tag == '10hz' else '_100hz'
        out[f'dds_cycle_ms_median{suffix}'] = round(med['cycle_ms_median'], 3)
        out[f'dds_cycle_ms_p99{suffix}'] = round(med['cycle_ms_p99'], 3)
        out[f'dds_controller_compute_ms_median_{tag}'] = round(med['compute_ms_median'], 4)
        out[f'dds_startup_s_{tag}'] = round(med['startup_s'], 2)
        out[f'dds_timeouts_{tag}'] = int(sum(r['timeouts'] for r in runs))
        if tag == '10hz':
            ref = run_closed_loop(cfg).x[-1]
            err = max(np.linalg.norm(r['x_final'] - ref) / np.linalg.norm(ref) for r in runs)
            out['dds_final_state_rel_err_10hz'] = float(f'{err:.3g}')
    out.update({'dds_duration_s': duration, 'dds_repeats': repeats, 'dds_executor': 'EventsExecutor',
                'dds_rmw': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)')})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--duration', type=float, default=200.0, help='simulated time [s]')
    p.add_argument('--repeats', type=int, default=1)
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one of this machine, leased)')
    p.add_argument('--baseline', type=Path,
                   help='a checkout of another revision (git worktree add DIR REV): time its bench_dds.py and '
                        'this one interleaved, --repeats pairs, and print both with their ratio')
    args = p.parse_args(argv)
    ws = Workspace()
    ws.ensure_built(lambda s: print(s, file=sys.stderr))
    domain = domains.lease(args.domain_id)
    try:
        out = compare(args, ws, domain) if args.baseline else figures(args.duration, args.repeats, ws, domain)
    finally:
        domain.release()
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
