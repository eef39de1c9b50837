#!/usr/bin/env python3
"""Benchmark bag_recorder over DDS: zero-loss throughput, and its cost to the lockstep loop.

    .venv/bin/python scripts/bench_recorder_dds.py [--rates 1000 2000 ...] [--level-s 2]
                                                   [--duration 200] [--repeats 3] [--domain-id N]

Prints one JSON object:

* ``recorder_msgs_per_s`` / ``recorder_mb_per_s``: the highest publishing rate of nav_msgs/Odometry
  (the loop's frame ids, about 0.7 kB of CDR; reliable, keep_last 10, volatile like the loop
  topics) that a ``bag_recorder`` process (zstd, default parameters otherwise) records with no
  loss, every lower rate lossless as well. A publisher process sends ``--level-s`` seconds of
  messages at each rate of ``--rates`` in turn, each rate on a topic of its own; the recorder is
  stopped with SIGINT at the end and the messages of each topic in its bag are counted: lossless
  means count in the bag = sent. The rate is the one the publisher achieved (it may fall short of
  the target at the top). ``recorder_levels`` lists every rate: target, achieved, sent, recorded.
* ``recording_overhead_pct``: 100 (1 - RTF_recorded / RTF_plain), RTF = simulated / wall time
  of the 10 Hz lockstep loop (the plant's loop_wall_s) of the paper scenario (``--duration`` s),
  run by rvd.system.launcher.run without and with the recorder in its default placement
  (composed into the plant's process), in ``--repeats`` back-to-back groups (plain, composed,
  standalone, then the reverse order, alternately): the median over the groups of the
  per-group figure (grouping cancels most of the drift of a shared machine's load);
  ``rtf_plain`` and ``rtf_recorded`` are the medians of each kind,
  ``recording_overhead_pct_of_medians`` = 100 (1 - their ratio).
  ``recording_overhead_pct_standalone`` (and ``rtf_recorded_standalone``): the same with
  bag_recorder as a process of its own (``--recorder standalone``).

Targets: >= 5,000 messages/s with no loss, <= 10 % overhead.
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

from rvd.base.yamlio import load
from rvd.params.nodes import params_file_text
from rvd.params.scenario import ScenarioConfig
from rvd.system import domain as domains
from rvd.system.description import RunDescription
from rvd.system.launcher import Workspace, run, start_node, stop_processes

PUBLISHER = r'''
import json, struct, sys, time
import rclpy
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

rates, level_s = json.loads(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node('bench_publisher')
qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10,
                 durability=DurabilityPolicy.VOLATILE)
pubs = {r: node.create_publisher(Odometry, f'/bench/odom_{r}', qos) for r in rates}
msg = Odometry()
msg.header.frame_id, msg.child_frame_id = 'target_lvlh', 'pursuer_body'
msg.pose.pose.position.x, msg.twist.twist.linear.y = 12.5, -0.25
base = bytearray(serialize_message(msg))
deadline = time.monotonic() + 60
while any(p.get_subscription_count() < 1 for p in pubs.values()) and time.monotonic() < deadline:
    time.sleep(0.05)
print(json.dumps({'ready': True, 'size': len(base)}), flush=True)
sys.stdin.readline()                               # the recorder subscribed everything: go
levels = []
for r in rates:
    pub, n = pubs[r], int(r * level_s)
    t0 = time.perf_counter()
    for i in range(n):
        struct.pack_into('<iI', base, 4, i // 1000, (i % 1000) * 1000)
        pub.publish(bytes(base))
        ahead = t0 + (i + 1) / r - time.perf_counter()
        if ahead > 0.001:
            time.sleep(ahead)
    wall = time.perf_counter() - t0
    levels.append({'target_per_s': r, 'sent': n, 'achieved_per_s': n / wall})
    time.sleep(0.5)
for p in pubs.values():
    p.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
print(json.dumps({'levels': levels}), flush=True)
node.destroy_node()
rclpy.shutdown()
'''


def throughput(ws, domain: domains.Lease, rates: list[int], level_s: float) -> dict:
    env = ws.environment(domain.domain_id)
    with tempfile.TemporaryDirectory(prefix='rvd_bench_rec_') as tmp:
        tmp = Path(tmp)
        params = tmp / 'params.yaml'
        params.write_text(params_file_text(None, {'bag_recorder': {
            'topics': [f'/bench/odom_{r}' for r in rates], 'topic_regex': '', 'last_topics': [],
            'output_dir': str(tmp), 'bag_name': 'bench', 'use_sim_time': False}}))
        procs = {}
        try:
            procs['bag_recorder'] = start_node(ws, 'bag_recorder', params, env, tmp / 'logs')
            pub = subprocess.Popen([sys.executable, '-c', PUBLISHER, json.dumps(rates), str(level_s)], env=env,
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            procs['publisher'] = pub
            ready = json.loads(pub.stdout.readline())
            log = tmp / 'logs' / 'bag_recorder.log'
            deadline = time.monotonic() + 60
            while 'subscribed and matched' not in log.read_text() and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)
            pub.stdin.write('go\n')
            pub.stdin.flush()
            levels = json.loads(pub.stdout.readline())['levels']
            pub.wait(timeout=60)
            time.sleep(0.5)
            codes = stop_processes({'bag_recorder': procs.pop('bag_recorder')})
        finally:
            stop_processes(procs)
        if codes['bag_recorder'] != 0:
            raise SystemExit(f'bench_recorder_dds: the recorder exited with {codes}:\n{log.read_text()[-2000:]}')
        info = load(tmp / 'bench' / 'metadata.yaml')['rosbag2_bagfile_information']
        counts = {t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']}
    best = 0.0
    for lv in levels:
        lv['recorded'] = counts.get(f'/bench/odom_{lv["target_per_s"]}', 0)
        lv['achieved_per_s'] = round(lv['achieved_per_s'], 1)
    for lv in levels:                              # lossless up to here
        if lv['recorded'] != lv['sent']:
            break
        best = max(best, lv['achieved_per_s'])
    return {'recorder_msgs_per_s': round(best, 1), 'recorder_mb_per_s': round(best * ready['size'] / 1e6, 3),
            'recorder_msg_bytes': ready['size'], 'recorder_levels': levels}


KINDS = ('plain', 'composed', 'standalone')     # no recorder; bag_recorder in the plant's process; in its own


def loop_rtf(ws, domain: domains.Lease, duration: float, kind: str) -> float:
    cfg = ScenarioConfig().with_overrides(timing={'duration_s': duration})
    with tempfile.TemporaryDirectory(prefix='rvd_bench_ovh_') as tmp:
        desc = RunDescription(cfg, record=kind != 'plain',
                              recorder_placement='standalone' if kind == 'standalone' else 'composed')
        out = run(desc, out_dir=Path(tmp) / 'run', domain_id=domain, ws=ws, timeout_s=600, log=lambda s: None,
                  echo=False)
        complete = kind == 'plain' or (Path(tmp) / 'run' / 'metadata.yaml').exists()
    r = out.results
    if r is None or not r['complete'] or not complete or any(c != 0 for c in out.exit_codes.values()):
        raise SystemExit(f'bench_recorder_dds: run ({kind}) failed: {out.exit_codes}')
    return r['steps'] * r['control_period_s'] / r['loop_wall_s']


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--rates', type=int, nargs='+', default=[1000, 2000, 5000, 10000, 15000, 20000, 30000])
    p.add_argument('--level-s', type=float, default=2.0, help='seconds of publishing per rate')
    p.add_argument('--duration', type=float, default=500.0, help='simulated time of the overhead runs [s]')
    p.add_argument('--repeats', type=int, default=7,
                   help='groups of overhead runs (without recorder, composed, standalone)')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one of this machine, leased)')
    p.add_argument('--workspace-base', type=Path, help='colcon build/install/log below this directory')
    args = p.parse_args(argv)
    ws = Workspace.under(args.workspace_base) if args.workspace_base else Workspace()
    ws.ensure_built(lambda s: print(s, file=sys.stderr))
    domain = domains.lease(args.domain_id)
    out = throughput(ws, domain, sorted(args.rates), args.level_s)
    rtf = {k: [] for k in KINDS}
    for i in range(args.repeats):          # groups in the order ABC, CBA, ABC, ...: a drift of the load cancels
        for kind in (KINDS if i % 2 == 0 else KINDS[::-1]):
            rtf[kind].append(loop_rtf(ws, domain, args.duration, kind))
    med = {k: float(np.median(v)) for k, v in rtf.items()}
    pct = {k: [100.0 * (1.0 - b / a) for a, b in zip(rtf['plain'], rtf[k])] for k in KINDS[1:]}
    out.update({'recording_overhead_pct': round(float(np.median(pct['composed'])), 1),
                'recording_overhead_pct_groups': [round(x, 1) for x in pct['composed']],
                'recording_overhead_pct_of_medians': round(100.0 * (1.0 - med['composed'] / med['plain']), 1),
                'recording_overhead_pct_standalone': round(float(np.median(pct['standalone'])), 1),
                'recording_overhead_pct_standalone_groups': [round(x, 1) for x in pct['standalone']],
                'rtf_plain': round(med['plain'], 1), 'rtf_recorded': round(med['composed'], 1),
                'rtf_recorded_standalone': round(med['standalone'], 1),
                'recording_overhead_runs': args.repeats, 'recording_overhead_duration_s': args.duration,
                'recorder_placement': 'composed', 'recorder_compression': 'zstd', 'cpu_count': os.cpu_count()})
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
