#!/usr/bin/env python3
"""Benchmark BagWriter: sustained messages/s and MB/s for Odometry-sized messages.

ROS-graph-free: CDR bytes come from ``rclpy.serialization.serialize_message`` (no DDS, no node),
or, with ``--synthetic`` or without rclpy, random bytes of the same size. Prints one JSON object.

    .venv/bin/python scripts/bench_recorder.py [--messages 200000] [--compression zstd lz4 none]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

from rvd.recording import BagWriter

TOPIC = "/chaser/odom"
TYPE = "nav_msgs/msg/Odometry"


def odometry_payloads(count: int, seed: int = 1) -> list[bytes]:
    """``count`` distinct serialized Odometry messages (a slowly moving state, like a sim)."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    rng = random.Random(seed)
    out = []
    for i in range(count):
        msg = Odometry()
        msg.header.frame_id = "lvlh"
        msg.child_frame_id = "chaser_body"
        msg.header.stamp.sec, msg.header.stamp.nanosec = i // 100, (i % 100) * 10_000_000
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        p.x, p.y, p.z = (100.0 * math.cos(i * 1e-3), 50.0 * math.sin(i * 1e-3), rng.gauss(0, 1))
        v.x, v.y, v.z = (rng.gauss(0, 0.1) for _ in range(3))
        msg.pose.covariance = [1e-2 if r == c else 0.0 for r in range(6) for c in range(6)]
        msg.twist.covariance = [1e-4 if r == c else 0.0 for r in range(6) for c in range(6)]
        out.append(serialize_message(msg))
    return out


def synthetic_payloads(count: int, size: int = 720, seed: int = 1) -> list[bytes]:
    """``count`` random byte strings of ``size`` bytes (incompressible worst case)."""
    rng = random.Random(seed)
    return [rng.randbytes(size) for _ in range(count)]


def run_once(payloads: list[bytes], messages: int, compression: str, workdir: Path) -> dict:
    """Write ``messages`` messages as fast as possible; return rates and sizes."""
    bag = workdir / f"bench_{compression}"
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    writer = BagWriter(bag, compression=compression, max_chunk_interval_s=1.0)
    writer.add_topic(TOPIC, TYPE)
    pool = len(payloads)
    log0 = time.time_ns()
    write = writer.write
    for i in range(messages):
        stamp = log0 + i * 1_000_000  # [ns] 1 kHz log time
        write(TOPIC, payloads[i % pool], stamp, stamp)
    t_written = time.perf_counter()
    writer.close()
    t_end = time.perf_counter()
    cpu = time.process_time() - cpu_start
    payload_bytes = sum(len(payloads[i % pool]) for i in range(messages))
    file_bytes = writer.path.stat().st_size
    elapsed = t_end - t_start
    result = {
        "compression": compression,
        "messages": messages,
        "msgs_per_s": messages / elapsed,
        "write_only_msgs_per_s": messages / (t_written - t_start),
        "payload_MB_per_s": payload_bytes / elapsed / 1e6,
        "file_MB_per_s": file_bytes / elapsed / 1e6,
        "us_per_msg": elapsed / messages * 1e6,
        "cpu_s": cpu,
        "wall_s": elapsed,
        "file_bytes": file_bytes,
        "compression_ratio": payload_bytes / file_bytes,
    }
    shutil.rmtree(bag)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=200_000)
    parser.add_argument("--compression", nargs="+", default=["zstd", "lz4", "none"])
    parser.add_argument("--synthetic", action="store_true", help="random bytes, not rclpy CDR")
    args = parser.parse_args(argv)
    source = "synthetic"
    payloads: list[bytes]
    if not args.synthetic:
        try:
            payloads = odometry_payloads(2000)
            source = "rclpy.serialize_message(nav_msgs/msg/Odometry)"
        except ImportError:
            payloads = synthetic_payloads(2000)
    else:
        payloads = synthetic_payloads(2000)
    with tempfile.TemporaryDirectory(prefix="rvd-bench-") as tmp:
        runs = [run_once(payloads, args.messages, c, Path(tmp)) for c in args.compression]
    print(json.dumps({
        "benchmark": "BagWriter.write sustained throughput",
        "payload_source": source,
        "payload_bytes_mean": sum(map(len, payloads)) / len(payloads),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "runs": runs,
    }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
