"""``rvd-bag``: inspect and repair rosbag2 MCAP bags without ROS.

    rvd-bag info BAG [--json]   topics, types, counts, duration, metadata record names
    rvd-bag repair BAG          finalize a bag whose writer was killed (rewrites it in place)

BAG is a bag directory or its .mcap file.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from rvd.recording.repair import is_finalized, mcap_files, recover_records, repair_bag


def _summary_info(mcap_path: Path) -> dict[str, Any] | None:
    """Summary of a finalized .mcap file from its summary section (None if it has none)."""
    with open(mcap_path, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        names = [m.name for m in reader.iter_metadata()]
    stats = summary.statistics
    topics = [{"topic": c.topic,
               "type": summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
               "count": stats.channel_message_counts.get(cid, 0)}
              for cid, c in sorted(summary.channels.items())]
    compressions = {ci.compression for ci in summary.chunk_indexes}
    return {
        "file": str(mcap_path), "size_bytes": mcap_path.stat().st_size, "finalized": True,
        "compression": ",".join(sorted(c or "none" for c in compressions)) or "none",
        "chunks": stats.chunk_count, "message_count": stats.message_count,
        "start_ns": stats.message_start_time, "end_ns": stats.message_end_time,
        "topics": topics, "metadata_records": names,
    }


def _file_info(mcap_path: Path) -> dict[str, Any]:
    """Summary of one .mcap file: from its summary if finalized, else a scan of its records."""
    if is_finalized(mcap_path):
        info = _summary_info(mcap_path)
        if info is not None:
            return info
    rec = recover_records(mcap_path)
    counts = Counter(m.channel_id for m in rec.messages)
    times = [m.log_time for m in rec.messages]
    topics = []
    for cid, channel in sorted(rec.channels.items()):
        schema = rec.schemas.get(channel.schema_id)
        topics.append({"topic": channel.topic, "type": schema.name if schema else "",
                       "count": counts.get(cid, 0)})
    return {
        "file": str(mcap_path),
        "size_bytes": rec.file_size,
        "finalized": rec.finalized,
        "compression": rec.compression or "none",
        "chunks": rec.chunks,
        "message_count": len(rec.messages),
        "start_ns": min(times) if times else 0,
        "end_ns": max(times) if times else 0,
        "topics": topics,
        "metadata_records": [m.name for m in rec.metadata],
    }


def bag_info(path: str | Path) -> dict[str, Any]:
    """Per-file summaries of a bag (directory or .mcap file)."""
    files = [_file_info(p) for p in mcap_files(path)]
    start = min((f["start_ns"] for f in files if f["message_count"]), default=0)
    end = max((f["end_ns"] for f in files if f["message_count"]), default=0)
    return {"bag": str(path), "files": files,
            "message_count": sum(f["message_count"] for f in files),
            "duration_s": (end - start) * 1e-9, "start_ns": start}


def _print_info(info: dict[str, Any]) -> None:
    print(f"bag:       {info['bag']}")
    print(f"messages:  {info['message_count']}")
    print(f"duration:  {info['duration_s']:.3f} s (start {info['start_ns'] * 1e-9:.9f} s)")
    for f in info["files"]:
        state = "finalized" if f["finalized"] else "NOT FINALIZED (run: rvd-bag repair)"
        print(f"file:      {f['file']} ({f['size_bytes']} B, {f['chunks']} chunks, "
              f"{f['compression']}, {state})")
        width = max((len(t["topic"]) for t in f["topics"]), default=5)
        for t in f["topics"]:
            print(f"  {t['topic']:<{width}}  {t['type']:<40} {t['count']:>9}")
        print(f"  metadata records: {', '.join(f['metadata_records']) or '(none)'}")


def _cmd_info(args: argparse.Namespace) -> int:
    info = bag_info(args.bag)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_info(info)
    return 0


def _cmd_repair(args: argparse.Namespace) -> int:
    result = repair_bag(args.bag)
    out = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(result).items()}
    print(json.dumps(out, indent=2))
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rvd-bag", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="topics, counts, duration, metadata record names")
    info.add_argument("bag", help="bag directory or .mcap file")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_info)
    repair = sub.add_parser("repair", help="finalize a bag whose writer was killed")
    repair.add_argument("bag", help="bag directory or .mcap file")
    repair.set_defaults(func=_cmd_repair)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rvd-bag``."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"rvd-bag: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
