"""``rvd-bag``: inspect, check and repair rosbag2 MCAP bags without ROS.

    rvd-bag info BAG [--json]              topics, types, counts, duration, metadata record names
    rvd-bag check BAG [--json]             verify records, CRCs, summary and metadata.yaml
    rvd-bag repair BAG [--out DIR] [--json]
                                           rebuild what is damaged, keeping every readable message

BAG is a bag directory or its .mcap file. ``check`` exits 0 when the bag is clean, 1 when it
found problems (each named with its file, offset, record, topic, expected and found values).
``repair`` writes nothing for a clean bag; otherwise it writes the repaired bag beside the
original, verifies it, and only then puts it in place, keeping the original files as
``<name>.orig`` (never deleted); ``--out DIR`` writes a new bag directory instead and leaves the
input untouched. See docs/recordings.md.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from rvd.base import exitcodes
from rvd.cli.helptext import plain
from rvd.recording.check import CheckReport
from rvd.recording.reading import BagReader
from rvd.recording.repair import RepairError, RepairResult, repair_bag
from rvd.recording.scan import FileScan

MAX_PRINTED = 40  # problems printed by ``check`` without --json (all are in the JSON)


def _file_info(scan: FileScan, report_file) -> dict[str, Any]:
    channels, schemas = scan.all_channels(), scan.all_schemas()
    counts = scan.message_counts()
    topics = [{"topic": c.topic, "type": schemas[c.schema_id].name if c.schema_id in schemas else "",
               "count": counts.get(cid, 0)} for cid, c in sorted(channels.items())]
    compressions = sorted({c.layout.compression or "none" for c in scan.chunks})
    return {
        "file": str(scan.path), "size_bytes": scan.size, "finalized": scan.finished,
        "compression": ",".join(compressions) or "none", "chunks": len(scan.chunks),
        "message_count": report_file.messages, "start_ns": report_file.start_ns or 0,
        "end_ns": report_file.end_ns or 0, "topics": topics,
        "metadata_records": [m.record.name for m in scan.metadata],
    }


def bag_info(path: str | Path) -> dict[str, Any]:
    """Per-file summaries of a bag (directory or .mcap file) and its integrity."""
    reader = BagReader(path)
    report = reader.check()
    files = [_file_info(s, f) for s, f in zip(reader.scans, report.files)]
    start = min((f["start_ns"] for f in files if f["message_count"]), default=0)
    end = max((f["end_ns"] for f in files if f["message_count"]), default=0)
    return {"bag": str(path), "files": files, "message_count": sum(f["message_count"] for f in files),
            "duration_s": (end - start) * 1e-9, "start_ns": start, "ok": report.ok,
            "problems": len(report.problems),
            "first_problem": report.problems[0].text if report.problems else ""}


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
    if info["ok"]:
        print("integrity: OK (rvd-bag check: no problem)")
    else:
        print(f"integrity: DAMAGED, {info['problems']} problem(s), first: {info['first_problem']}")
        print(f"           (rvd-bag check {info['bag']} lists them; rvd-bag repair {info['bag']} repairs)")


def print_check(report: CheckReport, limit: int | None = MAX_PRINTED) -> None:
    """The check report as lines on stdout."""
    print(f"bag: {report.bag}")
    for f in report.files:
        state = "finished" if f.finished else "NOT FINISHED"
        print(f"file: {f.path} ({f.size} B, {state}): {f.chunks} chunks ({f.chunks_ok} verified), "
              f"{f.messages} messages ({f.verified_messages} verified)")
    for note in report.notes:
        print(f"note: {note}")
    shown = report.problems if limit is None else report.problems[:limit]
    for p in shown:
        print(f"problem [{p.code}]: {p.text}")
    if len(shown) < len(report.problems):
        print(f"... {len(report.problems) - len(shown)} more problem(s) (--json lists all)")
    if report.ok:
        print("result: OK")
    else:
        print(f"result: DAMAGED ({len(report.problems)} problem(s)); rvd-bag repair {report.bag} "
              "rebuilds it without losing a readable message")


def _print_repair(result: RepairResult) -> None:
    if result.action == "nothing":
        print(f"nothing to repair: {result.path} is clean ({result.messages} messages); no file written")
        return
    for text in result.problems[:10]:
        print(f"found: {text}")
    if len(result.problems) > 10:
        print(f"found: ... {len(result.problems) - 10} more problem(s)")
    if result.action == "metadata":
        print(f"rebuilt metadata.yaml from the .mcap, which is unchanged ({result.messages} messages)")
    else:
        lost = ", ".join(f"{t} {n}" for t, n in result.lost.items()) or "none"
        print(f"rewrote {result.path}: {result.messages} messages kept ({result.unverified} unverified: "
              f"from chunks that failed their CRC or were damaged), lost: {lost}")
    for backup in result.backups:
        print(f"kept the original as {backup}")


def open_checked(bag: str | Path, allow_damaged: bool, prog: str) -> BagReader | None:
    """The bag opened and checked for rvd-report and rvd-replay: None (after one line on stderr)
    when it is damaged and ``allow_damaged`` is not set; otherwise the reader, with a warning
    when it is damaged. Raises FileNotFoundError when there is no bag."""
    reader = BagReader(bag)
    report = reader.check()
    for note in report.notes:
        if "repaired" in note:
            print(f"{prog}: note: {note}", file=sys.stderr)
    if report.ok:
        return reader
    first = report.problems[0].text
    count = len(report.problems)
    if not allow_damaged:
        print(f"{prog}: {bag}: damaged bag, {count} problem(s), first: {first} (rvd-bag check {bag} "
              f"lists them; rvd-bag repair {bag} repairs it; --allow-damaged goes on with what is readable)",
              file=sys.stderr)
        return None
    print(f"{prog}: warning: {bag}: damaged bag, {count} problem(s), first: {first}; going on with "
          "what is readable (--allow-damaged), the skipped messages are counted below", file=sys.stderr)
    return reader


def print_skipped(prog: str, bag: str | Path, lines: list[str]) -> None:
    """The messages a reader skipped, one warning line per topic and reason, on stderr."""
    if lines:
        print(f"{prog}: warning: {bag}: {len(lines)} kind(s) of message skipped:", file=sys.stderr)
        for line in lines:
            print(f"{prog}:   {line}", file=sys.stderr)


def _cmd_info(args: argparse.Namespace) -> int:
    info = bag_info(args.bag)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_info(info)
    return exitcodes.OK


def _cmd_check(args: argparse.Namespace) -> int:
    report = BagReader(args.bag).check()
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print_check(report)
    return exitcodes.OK if report.ok else exitcodes.FAILURE


def _cmd_repair(args: argparse.Namespace) -> int:
    try:
        result = repair_bag(args.bag, args.out)
    except RepairError as exc:
        print(f"rvd-bag: repair: {exc}", file=sys.stderr)
        return exitcodes.USAGE if exc.usage else exitcodes.FAILURE
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
    else:
        _print_repair(result)
    return exitcodes.OK


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rvd-bag", description=plain(__doc__.splitlines()[0]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=plain("\n".join(__doc__.splitlines()[2:])))
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="topics, counts, duration, metadata record names")
    info.add_argument("bag", help="bag directory or .mcap file")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_info)
    check = sub.add_parser("check", help="verify records, CRCs, summary and metadata.yaml (exit 1: damaged)")
    check.add_argument("bag", help="bag directory or .mcap file")
    check.add_argument("--json", action="store_true", help="print the report as JSON")
    check.set_defaults(func=_cmd_check)
    repair = sub.add_parser("repair", help="rebuild a damaged or unfinished bag, keeping the original")
    repair.add_argument("bag", help="bag directory or .mcap file")
    repair.add_argument("--out", type=Path, help="write the repaired bag as this new directory instead")
    repair.add_argument("--json", action="store_true", help="print the result as JSON")
    repair.set_defaults(func=_cmd_repair)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rvd-bag``."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, NotADirectoryError, PermissionError) as exc:
        print(f"rvd-bag: {exc}", file=sys.stderr)
        return exitcodes.FAILURE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
