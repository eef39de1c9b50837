#!/usr/bin/env python3
"""Benchmark the graph guard: how long from a rogue publisher's creation to the plant naming it.

    .venv/bin/python scripts/bench_guard.py [--repeats 3] [--kinds wrench,estimate,clock]

Each repeat is a lockstep run of the default scenario through the launcher (default policy
``stop``) on a leased domain; once the loop is closed a rogue node of another name starts
publishing on one loop topic (``/rvd/wrench_cmd``, ``/rvd/relative/estimate`` or ``/clock``),
and a watcher in this process takes the time at which ``/rvd/plant/status`` first reports an
intrusion. The figure is discovery (the machine's: a new participant is announced every 0.1 s
at first, config/fastdds_discovery.xml) plus at most one guard period (0.25 s) plus a status
delivery. The test suite asserts the design instead (the rogue named at the first look of the
graph that shows it, the run ended at that step: tests/test_ros_hardening.py); this script
measures the machine. Prints one JSON object: per kind the median latency [s] and its
[min, max] over the repeats, interleaved kind by kind.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# this process's own participants (the watcher, the rogue) stay on this host and announce themselves as
# the nodes do (set before rclpy is imported)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(Path(__file__).resolve().parents[1] / "ros2_ws" / "src"
                                                            / "rvd_ros" / "config" / "fastdds_discovery.xml"))

from rvd.params.scenario import ScenarioConfig
from rvd.system import domain as domains
from rvd.system.description import RunDescription
from rvd.system.launcher import Workspace, run
from rvd.wire.codec import RelativeStateEncoder, WrenchEncoder
from rvd.wire.names import CLOCK_TOPIC, ESTIMATE_TOPIC, PLANT_STATUS_TOPIC, WRENCH_TOPIC


class _Node:
    """An rclpy node in this process with its own context and spinning thread."""

    def __init__(self, domain_id: int, name: str):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        import rclpy
        self._stop.set()
        self._thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def one(kind: str, ws: Workspace) -> float:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from rvd_ros.interfaces import LOOP_QOS

    topic, msg_type = {"wrench": (WRENCH_TOPIC, WrenchStamped), "estimate": (ESTIMATE_TOPIC, Odometry),
                       "clock": (CLOCK_TOPIC, Clock)}[kind]
    data = {"wrench": WrenchEncoder().encode(0, np.full(6, 1e3)),
            "estimate": RelativeStateEncoder().encode(0, np.r_[500.0, np.zeros(11)]),
            "clock": b"\x00\x01\x00\x00" + (10**6).to_bytes(4, "little") + b"\x00" * 4}[kind]
    lease = domains.lease()
    seen: dict = {}
    made: dict = {}

    def on_started(procs):
        def worker():
            watcher = _Node(lease.domain_id, "bench_watcher")
            made["watcher"] = watcher

            def on_status(m):
                values = {kv.key: kv.value for kv in m.status[0].values} if m.status else {}
                if values.get("intrusions", "0") != "0":
                    seen.setdefault("t", time.monotonic())
            watcher.node.create_subscription(DiagnosticArray, PLANT_STATUS_TOPIC, on_status, LOOP_QOS)
            plant_log = out_dir / "logs" / "plant_sim.log"
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not (plant_log.exists() and "loop closed" in plant_log.read_text()):
                time.sleep(0.02)
            time.sleep(0.5)
            rogue = _Node(lease.domain_id, f"rogue_{kind}")
            made["rogue"] = rogue
            pub = rogue.node.create_publisher(msg_type, topic, LOOP_QOS)
            seen["created"] = time.monotonic()
            while procs["plant_sim"].poll() is None:
                pub.publish(data)
                time.sleep(0.02)
        threading.Thread(target=worker, daemon=True).start()

    with tempfile.TemporaryDirectory(prefix="rvd_bench_guard_") as tmp:
        out_dir = Path(tmp) / "run"
        try:
            outcome = run(RunDescription(ScenarioConfig(), record=False), out_dir=out_dir, domain_id=lease,
                          ws=ws, timeout_s=300, log=lambda s: None, echo=False, on_started=on_started)
        finally:
            for n in made.values():
                n.close()
            lease.release()
    if "t" not in seen or "created" not in seen:
        end = outcome.results.get("end_reason") if outcome.results is not None else None
        raise SystemExit(f"bench_guard: the {kind} rogue was never named (the run ended: {end}; {seen})")
    return seen["t"] - seen["created"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--kinds", default="wrench,estimate,clock")
    args = ap.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    ws = Workspace()
    ws.build()
    lat = {k: [] for k in kinds}
    for i in range(args.repeats):
        for k in kinds:                              # interleaved: kind by kind, repeat by repeat
            lat[k].append(one(k, ws))
            print(f"[bench_guard] {k} #{i + 1}: {lat[k][-1]:.3f} s", file=sys.stderr)
    out = {}
    for k, v in lat.items():
        out[f"guard_named_after_s_{k}"] = round(float(np.median(v)), 3)
        out[f"guard_named_after_s_{k}_range"] = [round(float(min(v)), 3), round(float(max(v)), 3)]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
