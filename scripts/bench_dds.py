#!/usr/bin/env python3
"""Benchmark the ROS 2 loop: lockstep over DDS at 10 Hz and 100 Hz control; prints one JSON object.

    .venv/bin/python scripts/bench_dds.py [--duration 200] [--repeats 1] [--baseline DIR]

Three processes (plant_sim -> state_estimator -> adaptive_controller -> plant_sim) on a private
ROS_DOMAIN_ID, localhost only, the paper scenario for ``--duration`` s, lockstep, no recorder, in
three configurations:

* ``10hz`` and ``100hz``: demo.sh's default, the scene publisher composed into the plant's process
  (``/rvd/scene`` for a viewer); 100 Hz is control_period_s 0.01;
* ``10hz_lane``: the loop a campaign lane runs (``rvd-mc run --engine dds``: no scene publisher).

Figures, per configuration (suffix ``_10hz``, ``_100hz``, ``_10hz_lane``):

* ``dds_lockstep_realtime_factor``: simulated time / wall time of the loop (from the first wrench to
  the last step, measured in the plant; process start-up and discovery excluded, reported as
  ``dds_startup_s``);
* ``dds_cycle_ms_median`` / ``dds_cycle_ms_p99``: per step, truth published -> wrench of that stamp
  received back by the plant;
* ``dds_controller_compute_ms_median``: ctrl.compute alone, from the status topic;
* ``dds_final_state_rel_err_10hz``: |x_K - x_K(run_closed_loop)| / |x_K(run_closed_loop)|.

With ``--repeats N`` each figure is the median over N runs (``_spread``: [p25, p75] of the real-time
factors and cycle medians). With ``--baseline DIR`` (a checkout of another revision, ``git worktree add
DIR REV``) every configuration is timed on both, interleaved (the order alternates), N pairs: the median
and [p25, p75] of each, and of the ratios of the pairs. A baseline run is this script's ``--one-run``
with the baseline's library and its own built workspace, so an older checkout is timed on the same
configurations.
"""
from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CONFIGS = {'10hz': (0.1, True), '100hz': (0.01, True), '10hz_lane': (0.1, False)}   # period [s], scene


def _scenario():
    try:
        from rvd.params.scenario import ScenarioConfig
    except ImportError:                       # a baseline before the library's layers (issue 16)
        from rvd.config import ScenarioConfig
    return ScenarioConfig


def one_run(duration: float, tag: str, domain_id=None) -> dict:
    """One run of configuration ``tag`` with the library on sys.path: its figures."""
    from rvd.system.description import RunDescription
    from rvd.system.launcher import Workspace, run

    period, scene = CONFIGS[tag]
    cfg = _scenario()().with_overrides(timing={'duration_s': duration, 'control_period_s': period})
    ws = Workspace()
    ws.ensure_built(lambda s: print(s, file=sys.stderr))
    with tempfile.TemporaryDirectory(prefix='rvd_bench_') as tmp:
        t0 = time.monotonic()
        built = {'build': False} if 'build' in inspect.signature(run).parameters else {}   # built above
        out = run(RunDescription(cfg, record=False, scene=scene), out_dir=Path(tmp) / 'run', domain_id=domain_id,
                  ws=ws, timeout_s=600, log=lambda s: None, echo=False, **built)
        total = time.monotonic() - t0
    r = out.results
    if r is None or not r['complete']:
        raise SystemExit('bench_dds: the run did not complete')
    cyc = r['cycle_s'][r['cycle_s'] >= 0] * 1e3
    sim = r['steps'] * r['control_period_s']
    return {'realtime_factor': sim / r['loop_wall_s'], 'cycle_ms_median': float(np.median(cyc)),
            'cycle_ms_p99': float(np.percentile(cyc, 99)),
            'compute_ms_median': float(np.nanmedian(r['compute_time_s']) * 1e3),
            'startup_s': total - r['loop_wall_s'], 'timeouts': int(r['timeouts']),
            'x_final': [float(v) for v in r['x'][-1]]}


def subprocess_run(root: Path, duration: float, tag: str) -> dict:
    """:func:`one_run` in a process of its own, with ``root``'s library (this checkout or a baseline)."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env.update(PYTHONPATH=str(root / 'src'), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), '--one-run', tag, '--duration',
                          str(duration)], cwd=root, env=env, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise SystemExit(f'bench_dds: a run of {root} failed:\n{out.stderr[-2000:]}')
    return json.loads(out.stdout.strip().splitlines()[-1])


def _stats(values) -> dict:
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return {'median': round(float(med), 3), 'iqr': [round(float(q1), 3), round(float(q3), 3)]}


def compare(args) -> dict:
    """--baseline: this code and the baseline's, every configuration, interleaved, --repeats pairs."""
    here = Path(__file__).resolve().parents[1]
    runs = {(who, tag): [] for who in ('this', 'baseline') for tag in CONFIGS}
    for i in range(args.repeats):
        for tag in CONFIGS:
            for who in (('this', 'baseline') if i % 2 == 0 else ('baseline', 'this')):
                root = here if who == 'this' else args.baseline
                runs[who, tag].append(subprocess_run(root, args.duration, tag))
    out = {'dds_compare_pairs': args.repeats, 'dds_compare_baseline': str(args.baseline),
           'dds_duration_s': args.duration}
    for tag in CONFIGS:
        for key in ('realtime_factor', 'cycle_ms_median'):
            this = [r[key] for r in runs['this', tag]]
            base = [r[key] for r in runs['baseline', tag]]
            out[f'dds_{key}_{tag}'] = {'this': _stats(this), 'baseline': _stats(base),
                                      'ratio_this_over_baseline': _stats([a / b for a, b in zip(this, base)])}
    return out


def figures(duration: float, repeats: int, domain) -> dict:
    """The figures of the docstring, medians over ``repeats`` runs of each configuration (interleaved)."""
    from rvd.sim.closed_loop import run_closed_loop

    runs = {tag: [] for tag in CONFIGS}
    for _ in range(repeats):
        for tag in CONFIGS:
            runs[tag].append(one_run(duration, tag, domain))
    out = {}
    for tag, rs in runs.items():
        med = {k: float(np.median([r[k] for r in rs])) for k in rs[0] if k != 'x_final'}
        for k in ('realtime_factor', 'cycle_ms_median'):
            q1, q3 = np.percentile([r[k] for r in rs], [25, 75])
            out.setdefault('_spread', {})[f'{k}_{tag}'] = [round(float(q1), 3), round(float(q3), 3)]
        out[f'dds_lockstep_realtime_factor_{tag}'] = round(med['realtime_factor'], 2)
        out[f'dds_cycle_ms_median_{tag}'] = round(med['cycle_ms_median'], 3)
        out[f'dds_cycle_ms_p99_{tag}'] = round(med['cycle_ms_p99'], 3)
        out[f'dds_controller_compute_ms_median_{tag}'] = round(med['compute_ms_median'], 4)
        out[f'dds_startup_s_{tag}'] = round(med['startup_s'], 2)
        out[f'dds_timeouts_{tag}'] = int(sum(r['timeouts'] for r in rs))
    cfg = _scenario()().with_overrides(timing={'duration_s': duration, 'control_period_s': CONFIGS['10hz'][0]})
    ref = run_closed_loop(cfg).x[-1]
    err = max(np.linalg.norm(np.array(r['x_final']) - ref) / np.linalg.norm(ref)
              for r in runs['10hz'] + runs['10hz_lane'])
    out['dds_final_state_rel_err_10hz'] = float(f'{err:.3g}')
    out.update({'dds_duration_s': duration, 'dds_repeats': repeats, 'dds_executor': 'EventsExecutor',
                'dds_rmw': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)')})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--duration', type=float, default=200.0, help='simulated time [s]')
    p.add_argument('--repeats', type=int, default=1)
    p.add_argument('--baseline', type=Path,
                   help='a checkout of another revision (git worktree add DIR REV): time it and this one '
                        'interleaved, --repeats pairs of every configuration, and print both with their ratio')
    p.add_argument('--one-run', choices=tuple(CONFIGS), help=argparse.SUPPRESS)   # compare's unit of work
    args = p.parse_args(argv)
    if args.one_run:
        print(json.dumps(one_run(args.duration, args.one_run)))
        return 0
    if args.baseline:
        print(json.dumps(compare(args)))
        return 0
    from rvd.system import domain as domains
    domain = domains.lease()
    try:
        print(json.dumps(figures(args.duration, args.repeats, domain)))
    finally:
        domain.release()
    return 0


if __name__ == '__main__':
    sys.exit(main())
