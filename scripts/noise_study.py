#!/usr/bin/env python3
"""Estimator noise study: at which measurement errors does the adaptive controller stay stable?

    .venv/bin/python scripts/noise_study.py [--markdown] [--gains 29] [--controller full] [--seeds 2]

Runs the in-process loop with the estimator error model between plant and controller
(:func:`rvd.sim.closed_loop.run_closed_loop_estimated`: exactly what the ROS nodes do in lockstep mode,
the state_estimator's ``estimator.*`` parameters) over the paper scenario (200 s), one error
source at a time, then combined "sensor grades". Criteria per run (worst over the seeds):

* ``stable``: everything finite and ‖r‖ never above its initial value after t = 100 s;
* ``converged``: mean over the last 20 s of ‖r‖ < 0.5 m and of ‖σ‖ < 0.05 (the criteria of the
  example PD controller's offline tuning, tests/test_example_pd.py).

Noise acts per axis (standard deviations); the attitude noise is a small random rotation.
Not run by the tests (about 30 s on 2 cores); its table is in the README.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from rvd.params.estimator import EstimatorConfig
from rvd.params.scenario import VARIANTS, ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop_estimated

SWEEPS = {
    'position_noise_m': [0.01, 0.1, 1.0, 3.0, 10.0],
    'attitude_noise_rad': [1e-3, 0.01, 0.1, 0.3, 1.0],
    'velocity_noise_mps': [1e-3, 0.01, 0.1, 0.3, 1.0, 3.0],
    'rate_noise_radps': [1e-4, 1e-3, 0.01, 0.1, 0.3, 1.0],
    'delay_s': [0.1, 0.2, 0.3, 0.4, 0.5, 1.0],
    'dropout_probability': [0.2, 0.5, 0.7, 0.9],
}
#: combined errors: a grade x scales (position, attitude, velocity, rate) = (1 cm, 1 mrad, 1 mm/s, 0.1 mrad/s)
GRADE = dict(position_noise_m=0.01, attitude_noise_rad=1e-3, velocity_noise_mps=1e-3, rate_noise_radps=1e-4)
GRADES = [1, 10, 30, 100, 300]
UNITS = {'position_noise_m': 'm', 'attitude_noise_rad': 'rad', 'velocity_noise_mps': 'm/s',
         'rate_noise_radps': 'rad/s', 'delay_s': 's', 'dropout_probability': ''}


def evaluate(cfg: ScenarioConfig, est: EstimatorConfig) -> dict:
    with np.errstate(all='ignore'):            # a diverging run overflows: it is reported, not warned about
        run = run_closed_loop_estimated(cfg, est)
    with np.errstate(all='ignore'):
        rn = np.linalg.norm(run.x[:, 0:3], axis=1)
        sn = np.linalg.norm(run.x[:, 3:6], axis=1)
        fn = np.linalg.norm(run.u[:, 0:3], axis=1)
    tail = run.t >= run.t[-1] - 20.0
    finite = bool(np.isfinite(run.x).all() and np.isfinite(run.u).all())
    late = run.t >= 100.0
    r_end = float(rn[tail].mean()) if finite else float('inf')
    s_end = float(sn[tail].mean()) if finite else float('inf')
    return dict(r=r_end, sigma=s_end, stable=finite and bool(rn[late].max() <= rn[0]),
                converged=finite and r_end < 0.5 and s_end < 0.05,
                peak_f=float(fn.max()) if finite else float('inf'),
                impulse=float(fn.sum() * cfg.timing.control_period_s) if finite else float('inf'))


def worst(cfg, seeds, **kw) -> dict:
    runs = [evaluate(cfg, EstimatorConfig(seed=s, **kw)) for s in range(1, seeds + 1)]
    return dict(r=max(r['r'] for r in runs), sigma=max(r['sigma'] for r in runs),
                stable=all(r['stable'] for r in runs), converged=all(r['converged'] for r in runs),
                peak_f=max(r['peak_f'] for r in runs), impulse=max(r['impulse'] for r in runs))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--gains', default='29', choices=['29', '30'])
    p.add_argument('--controller', default='full', choices=list(VARIANTS))
    p.add_argument('--seeds', type=int, default=2, help='noise seeds per level (the worst is reported)')
    p.add_argument('--markdown', action='store_true', help='print a markdown table')
    args = p.parse_args(argv)
    cfg = ScenarioConfig().with_overrides(controller={'gains': args.gains, 'variant': args.controller})
    t0 = time.time()
    rows = [('none', '-', worst(cfg, 1))]
    for name, levels in SWEEPS.items():
        for level in levels:
            rows.append((name, f'{level:g} {UNITS[name]}'.strip(), worst(cfg, args.seeds, **{name: level})))
    for g in GRADES:
        scaled = {k: v * g for k, v in GRADE.items()}
        rows.append(('grade (all four noises)', f'x{g}', worst(cfg, args.seeds, **scaled)))
    yes = {True: 'yes', False: '**no**'}
    if args.markdown:
        print(f'| error (gains {args.gains}, {args.controller}) | level | stable | converged | final ‖r‖ [m] '
              '| final ‖σ‖ | peak ‖f‖ [N] | ∫‖f‖dt [N s] |')
        print('|---|---|---|---|---|---|---|---|')
        for name, level, m in rows:
            print(f"| {name} | {level} | {yes[m['stable']]} | {yes[m['converged']]} | {m['r']:.2e} | "
                  f"{m['sigma']:.2e} | {m['peak_f']:.1f} | {m['impulse']:.0f} |")
    else:
        print(f"{'error':26s} {'level':>12s} {'stable':>7s} {'conv.':>6s} {'|r| end':>9s} {'|s| end':>9s} "
              f"{'peak f':>7s} {'int f':>7s}")
        for name, level, m in rows:
            print(f"{name:26s} {level:>12s} {str(m['stable']):>7s} {str(m['converged']):>6s} {m['r']:9.2e} "
                  f"{m['sigma']:9.2e} {m['peak_f']:7.1f} {m['impulse']:7.0f}")
    print('\nlargest level tested that stays stable and converges / smallest that does not:')
    for name in list(SWEEPS) + ['grade (all four noises)']:
        mine = [(level, m) for n, level, m in rows if n == name]
        ok = [level for level, m in mine if m['stable'] and m['converged']]
        bad = [level for level, m in mine if not (m['stable'] and m['converged'])]
        print(f"  {name:26s} {ok[-1] if ok else '-':>12s} / {bad[0] if bad else '(none tested)'}")
    print(f'[noise_study] {len(rows)} levels x {args.seeds} seeds in {time.time() - t0:.0f} s', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
