"""Damaged bags: real bytes flipped and cut at many offsets, read back by an independent reader.

Bags are written with BagWriter from real rclpy-serialized messages (test_recording's sample:
four topics, 744 messages, 15 chunks, each compression). Each damaged copy is measured with
rosbags (AnyReader on the bare .mcap and on the directory; what it yields before any
exception), repaired with ``rvd-bag repair`` and measured again. The promises tested:

* repair never ends with fewer messages than rosbags read from the damaged input, and every
  message of every chunk the damage did not touch is in the repaired bag;
* the repaired bag is clean for ``rvd-bag check``; the original is kept, byte for byte, as
  ``.orig``; a clean bag is left byte-identical; a full disk leaves the original untouched;
* the readers (read_bag_messages, read_bag_metadata, bag_topics, check_bag) never raise on
  damaged data and never read fewer messages than rosbags;
* ``rvd-bag check`` names what is wrong and exits 0 / 1 / 2.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.highlevel import AnyReader
from test_recording import TOPICS, mcap_path_of, write_sample_bag

from rvd.cli.bag import main as bag_main
from rvd.recording import BagWriter, bag_topics, check_bag, read_bag_messages, read_bag_metadata
from rvd.recording.losses import Losses

TOTAL = sum(n for _, _, n in TOPICS.values())
SEED = 20261215


# --------------------------------------------------------------------------- helpers

def rosbags_read(path: Path) -> list[tuple[str, int]]:
    """(topic, log time) of each message rosbags' AnyReader yields from ``path`` before any
    exception (none if it cannot open it)."""
    out = []
    try:
        with AnyReader([Path(path)]) as reader:
            for connection, timestamp, _ in reader.messages():
                out.append((connection.topic, timestamp))
    except Exception:  # noqa: BLE001 - whatever the independent reader raises ends its count
        pass
    return out


def rosbags_count(path: Path) -> int:
    """How many messages rosbags reads from ``path`` (see :func:`rosbags_read`)."""
    return len(rosbags_read(path))


def rosbags_messages(path: Path) -> set[tuple[str, int]]:
    return set(rosbags_read(path))


def records(data: bytes) -> list[tuple[int, str, int]]:
    """(offset, opcode name, length) of each record of a valid file (a plain length walk)."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        out.append((pos, Opcode(opcode).name, length))
        if opcode == Opcode.FOOTER:
            break
        pos += 9 + length
    return out


def chunk_messages(mcap: Path) -> dict[int, set[tuple[str, int]]]:
    """(topic, log time) of the messages of each chunk of a valid file, by chunk offset."""
    with open(mcap, "rb") as handle:
        summary = make_reader(handle).get_summary()
    topics = {cid: c.topic for cid, c in summary.channels.items()}
    offsets = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes)
    with open(mcap, "rb") as handle:
        chunks = [r for r in StreamReader(handle, emit_chunks=True).records if isinstance(r, Chunk)]
    return {offset: {(topics[r.channel_id], r.log_time) for r in breakup_chunk(chunk, validate_crc=True)
                     if isinstance(r, Message)}
            for offset, chunk in zip(offsets, chunks, strict=True)}


def digest(directory: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir())}


def run_bag(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = bag_main(list(args))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def sample(request, tmp_path_factory):
    bag = tmp_path_factory.mktemp(f"integrity_{request.param}") / request.param
    write_sample_bag(bag, request.param)
    mcap = mcap_path_of(bag)
    return bag, mcap.read_bytes(), chunk_messages(mcap)


def damaged_copy(bag: Path, data: bytes, where: Path, mutate) -> Path:
    if where.exists():
        shutil.rmtree(where)
    shutil.copytree(bag, where)
    (where / f"{bag.name}_0.mcap").write_bytes(mutate(data))
    return where


def flip(offset: int, mask: int = 0xFF):
    """A mutation that flips the bits of ``mask`` in the byte at ``offset``."""
    return lambda b: b[:offset] + bytes([b[offset] ^ mask]) + b[offset + 1:]


#: Record kinds swept for every compression; the others (not compressed) only with zstd.
CHUNK_KINDS = {"CHUNK", "MESSAGE_INDEX"}


def sweep_cases(data: bytes, rng: random.Random, kinds: set[str] | None,
                per_kind: int) -> list[tuple[str, int, object]]:
    """(what, offset, mutation): for up to ``per_kind`` records of each kind (all kinds when
    ``kinds`` is None; one more chunk and message index) the opcode byte, a length byte and a body
    byte flipped (for a chunk one byte of its fields and one of its data); then cuts at random
    offsets, after the first two chunks and inside the closing magic."""
    by_kind: dict[str, list[tuple[int, int]]] = {}
    for pos, kind, length in records(data):
        by_kind.setdefault(kind, []).append((pos, length))
    cases = []
    for kind, found in sorted(by_kind.items()):
        if kinds is not None and kind not in kinds:
            continue
        n = per_kind + (kind in CHUNK_KINDS)
        for pos, length in rng.sample(found, min(n, len(found))):
            offsets = [("opcode", pos), ("length", pos + 1 + rng.randrange(8))]
            if kind == "CHUNK":
                offsets += [("fields", pos + 9 + rng.randrange(44)),
                            ("data", pos + 53 + rng.randrange(length - 44))]
            else:
                offsets.append(("body", pos + 9 + rng.randrange(max(1, length))))
            cases += [(f"{kind} {what}", off, flip(off)) for what, off in offsets if off < len(data)]
    cuts = rng.sample(range(1, len(data)), 8 if kinds is None else 5) + [len(data) - 3]
    cuts += [pos + 9 + length for pos, length in by_kind["CHUNK"][:2]]
    return cases + [("cut", c, lambda b, c=c: b[:c]) for c in cuts]


# --------------------------------------------------------------------------- the sweep

def test_sweep_flips_and_cuts_never_lose_readable_messages(sample, tmp_path):
    """Every record kind of the file (header, metadata, chunk opcode/length/fields/data, message
    indexes, DataEnd, summary schemas/channels/statistics/chunk indexes/metadata indexes/summary
    offsets, footer) gets its opcode, a length byte and a random body byte flipped, and the file
    is cut at random offsets. For each input: rosbags' count before (bare file and directory),
    our readers' count, then repair, then rosbags' count after (both ways): never fewer; every
    message of every chunk the mutation did not touch is in the repaired bag; the repaired bag
    checks clean; the original is kept as .orig, byte for byte."""
    bag, data, by_chunk = sample
    rng = random.Random(SEED)
    worst, tried, gained, totals = None, 0, 0, [0, 0]
    kinds = None if bag.name == "zstd" else CHUNK_KINDS
    for what, off, mutate in sweep_cases(data, rng, kinds, per_kind=2):
        work = damaged_copy(bag, data, tmp_path / "work", mutate)
        mcap = work / f"{bag.name}_0.mcap"
        damaged = mcap.read_bytes()
        before = max(rosbags_count(mcap), rosbags_count(work))
        losses = Losses()
        ours = sum(1 for _ in read_bag_messages(work, losses))
        read_bag_metadata(work)
        bag_topics(work)
        report = check_bag(work)
        assert report.ok == (damaged == data), (what, off, report.codes())
        assert ours >= before, (what, off, ours, before)
        code, out, err = run_bag("repair", "--json", str(work))
        assert code == 0, (what, off, err)
        result = json.loads(out)
        read_after = rosbags_read(mcap)
        after_mcap, after_dir = len(read_after), rosbags_count(work)
        assert min(after_mcap, after_dir) >= before, (what, off, before, after_mcap, after_dir)
        assert after_mcap == after_dir == result["messages"], (what, off)
        got = set(read_after)
        hit_chunk = [c for c in by_chunk if c <= off < c + 9 + struct.unpack_from("<Q", data, c + 1)[0]]
        for chunk, expected in by_chunk.items():
            intact = what != "cut" or chunk + 9 + struct.unpack_from("<Q", data, chunk + 1)[0] <= off
            if chunk not in hit_chunk and intact:
                assert expected <= got, (what, off, f"chunk at {chunk} lost", len(expected - got))
        after = check_bag(work)
        assert after.ok, (what, off, after.codes())
        assert (work / f"{mcap.name}.orig").read_bytes() == damaged
        tried += 1
        gained += result["messages"] > before
        totals[0] += before
        totals[1] += result["messages"]
        if worst is None or result["messages"] < worst[0]:
            worst = (result["messages"], what, off, before)
    print(f"\n{bag.name}: {tried} damaged inputs; rosbags read {totals[0]} messages before repair, "
          f"{totals[1]} after (more after in {gained} inputs, fewer in none); fewest after: {worst[0]} "
          f"of {TOTAL} ({worst[1]} at offset {worst[2]}, rosbags read {worst[3]} before)")
    assert tried >= 25


def test_repair_recovers_every_chunk_after_a_corrupt_one(sample, tmp_path):
    """The issue's cases: one byte flipped in the data of the middle chunk (rosbags then stops
    there), or in its length field (rosbags reads it all through the summary): repair keeps
    every other chunk, and for the length field every message."""
    bag, data, by_chunk = sample
    offsets = sorted(by_chunk)
    middle = offsets[len(offsets) // 2]
    length = struct.unpack_from("<Q", data, middle + 1)[0]
    for what, off in (("data", middle + 9 + length - 40), ("length", middle + 1 + 4)):
        work = damaged_copy(bag, data, tmp_path / what, flip(off, 0x5A))
        before = rosbags_count(work / f"{bag.name}_0.mcap")
        code, out, err = run_bag("repair", str(work))
        assert code == 0, err
        got = rosbags_messages(work)
        others = set().union(*(m for c, m in by_chunk.items() if c != middle))
        assert others <= got and len(got) >= before
        if what == "length":
            assert before == TOTAL and len(got) == TOTAL
        else:
            assert before < TOTAL - len(by_chunk[middle]) + 1  # rosbags stops at the bad chunk
        assert "kept the original as" in out and check_bag(work).ok


# --------------------------------------------------------------------------- what repair leaves

def test_valid_bag_is_left_byte_identical(sample, tmp_path):
    bag, data, _ = sample
    work = tmp_path / bag.name
    shutil.copytree(bag, work)
    before = digest(work)
    mtimes = {p.name: p.stat().st_mtime_ns for p in work.iterdir()}
    code, out, _ = run_bag("repair", str(work))
    assert code == 0 and "nothing to repair" in out
    assert digest(work) == before
    assert {p.name: p.stat().st_mtime_ns for p in work.iterdir()} == mtimes
    code, out, _ = run_bag("repair", "--out", str(tmp_path / "copy"), str(work))
    assert code == 0 and "nothing to repair" in out and not (tmp_path / "copy").exists()


def test_repair_out_dir_leaves_the_input_alone(sample, tmp_path):
    bag, data, by_chunk = sample
    first = sorted(by_chunk)[0]
    work = damaged_copy(bag, data, tmp_path / "in", lambda b: b[:first + 200] + b"\0" * 8 + b[first + 208:])
    before = digest(work)
    out_dir = tmp_path / "fixed"
    code, out, err = run_bag("repair", "--out", str(out_dir), str(work))
    assert code == 0, err
    assert digest(work) == before
    assert sorted(p.name for p in out_dir.iterdir()) == ["fixed_0.mcap", "metadata.yaml"]
    assert check_bag(out_dir).ok
    assert rosbags_count(out_dir) >= TOTAL - len(by_chunk[first])
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    code, _, err = run_bag("repair", "--out", str(tmp_path / "busy"), str(work))
    assert code == 2 and "not an empty directory" in err and digest(work) == before


def test_repair_on_a_full_disk_leaves_the_original(tmp_path):
    """A real tmpfs (in a private mount namespace) a little larger than the damaged bag: the
    repaired copy does not fit; repair says so in one line, exits 1, and leaves the bag as it was."""
    if shutil.which("unshare") is None:
        pytest.skip("unshare not available")
    bag = tmp_path / "none"
    write_sample_bag(bag, "none")
    mcap = mcap_path_of(bag)
    data = bytearray(mcap.read_bytes())
    data[20000] ^= 0xFF
    mcap.write_bytes(bytes(data))
    size_kb = (sum(p.stat().st_size for p in bag.iterdir()) // 1024) + 24
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = (f"mount -t tmpfs -o size={size_kb}k tmpfs {mnt} || exit 77; cp -r {bag} {mnt}/bag; "
              f"{sys.executable} -m rvd.cli.bag repair {mnt}/bag; echo rc=$?; "
              f"sha256sum {mnt}/bag/none_0.mcap; ls -a {mnt}/bag")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True,
                          timeout=120)
    if "rc=" not in proc.stdout:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()[:200]}")
    assert "rc=1" in proc.stdout, proc.stdout + proc.stderr
    assert "no space left" in proc.stderr and "original is untouched" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert hashlib.sha256(bytes(data)).hexdigest() in proc.stdout
    listing = proc.stdout.split("none_0.mcap\n", 1)[1].split()
    assert sorted(listing) == [".", "..", "metadata.yaml", "none_0.mcap"]


# --------------------------------------------------------------------------- rvd-bag check

def test_check_names_what_is_wrong(sample, tmp_path):
    bag, data, by_chunk = sample
    assert run_bag("check", str(bag))[0] == 0
    code, out, _ = run_bag("check", "--json", str(bag))
    assert code == 0 and json.loads(out)["ok"] is True
    chunk = sorted(by_chunk)[1]
    length = struct.unpack_from("<Q", data, chunk + 1)[0]
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    cases = {
        "chunk_data": (chunk + 9 + length - 30, {"chunk_crc", "chunk_damaged"}, chunk),
        "chunk_crc_field": (chunk + 9 + 24, {"chunk_crc"}, chunk),
        "chunk_length": (chunk + 3, {"chunk_field"}, chunk),
        "summary": (summary_start + 40, {"summary_crc", "summary_record"}, None),
        "footer": (len(data) - 8 - 4, {"summary_crc"}, None),
        "magic": (len(data) - 2, {"footer"}, None),
    }
    for name, (off, codes, where) in cases.items():
        work = damaged_copy(bag, data, tmp_path / name, flip(off, 1))
        code, out, _ = run_bag("check", "--json", str(work))
        report = json.loads(out)
        assert code == 1 and not report["ok"], name
        found = {p["code"] for p in report["problems"]}
        assert found & codes, (name, found)
        if where is not None:
            assert any(p["offset"] == where and p["record"] == "Chunk" for p in report["problems"]), name
        code, out, _ = run_bag("check", str(work))
        assert code == 1 and "result: DAMAGED" in out and "problem [" in out
    cut = damaged_copy(bag, data, tmp_path / "cut", lambda b: b[:sorted(by_chunk)[3] + 100])
    code, out, _ = run_bag("check", "--json", str(cut))
    found = {p["code"] for p in json.loads(out)["problems"]}
    assert code == 1 and {"unfinished", "metadata_count"} <= found
    count = [p for p in json.loads(out)["problems"] if p["code"] == "metadata_count" and p["topic"]]
    assert count and all(p["expected"] < p["found"] for p in count)  # the .mcap holds fewer
    assert run_bag("check", str(tmp_path / "nowhere"))[0] == 1
    with pytest.raises(SystemExit) as exc:
        run_bag("check")
    assert exc.value.code == 2


# --------------------------------------------------------------------------- metadata.yaml

METADATA_DAMAGE = {
    "binary": (lambda text, other: b"\x00\xff" * 64, "metadata_unreadable"),
    "not_yaml": (lambda text, other: b"rosbag2_bagfile_information: [unclosed\n", "metadata_unreadable"),
    "list": (lambda text, other: b"- 1\n- 2\n", "metadata_shape"),
    "truncated": (lambda text, other: text[:len(text) // 2], None),
    "stale": (lambda text, other: other, "metadata_count"),
    "missing": (None, "metadata_missing"),
}


@pytest.mark.parametrize("damage", sorted(METADATA_DAMAGE))
@pytest.mark.parametrize("mcap_state", ["intact", "truncated"])
def test_metadata_yaml_damaged_the_mcap_wins(damage, mcap_state, tmp_path):
    """metadata.yaml binary, not YAML, a list, cut in half, stale (another run's) or missing,
    beside an intact or a truncated .mcap: check names it; the readers and `info` read the
    .mcap; repair rebuilds metadata.yaml (the intact .mcap byte-identical) so that rosbags
    reads the directory with every message of the .mcap."""
    bag = tmp_path / "run"
    write_sample_bag(bag, "zstd")
    other = tmp_path / "other"
    with BagWriter(other) as writer:
        writer.add_topic("/chaser/odom", "nav_msgs/msg/Odometry")
        writer.write("/chaser/odom", b"\x00\x01\x00\x00" + bytes(320), 1)
    mcap = mcap_path_of(bag)
    if mcap_state == "truncated":
        mcap.write_bytes(mcap.read_bytes()[:len(mcap.read_bytes()) // 2])
    mutate, code_expected = METADATA_DAMAGE[damage]
    meta = bag / "metadata.yaml"
    if mutate is None:
        meta.unlink()
    else:
        other_text = (other / "metadata.yaml").read_bytes().replace(b"other_0.mcap", b"run_0.mcap")
        meta.write_bytes(mutate(meta.read_bytes(), other_text))
    report = check_bag(bag)
    assert not report.ok
    if code_expected is not None:
        assert code_expected in report.codes(), report.codes()
    assert any(p.record == "metadata.yaml" for p in report.problems) or damage == "truncated"
    readable = sum(1 for _ in read_bag_messages(mcap))
    assert sum(1 for _ in read_bag_messages(bag)) == readable > 0
    assert run_bag("info", str(bag))[0] == 0
    mcap_bytes = mcap.read_bytes()
    code, out, err = run_bag("repair", "--json", str(bag))
    assert code == 0, err
    result = json.loads(out)
    if mcap_state == "intact":
        assert result["action"] == "metadata" and mcap.read_bytes() == mcap_bytes
    else:
        assert result["action"] == "rewritten"
    assert check_bag(bag).ok
    assert rosbags_count(bag) == rosbags_count(mcap) == readable


# --------------------------------------------------------------------------- the writer's target

def test_bag_writer_writes_into_a_run_directory(tmp_path):
    """A run directory with logs and a parameter file takes the bag (no attribute reassigned);
    a directory that holds a bag, a non-empty one without allow_other_files and a file refuse."""
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    (run / "logs" / "plant_sim.log").write_text("started\n")
    (run / "params.yaml").write_text("a: 1\n")
    with BagWriter(run, file_name="demo_0.mcap", allow_other_files=True) as writer:
        writer.add_topic("/chaser/odom", "nav_msgs/msg/Odometry")
        writer.write("/chaser/odom", b"\x00\x01\x00\x00" + bytes(320), 5)
    assert writer.path == run / "demo_0.mcap" and writer.bag_dir == run
    assert check_bag(run).ok and rosbags_count(run) == 1
    for kwargs in ({"allow_other_files": True}, {}):
        with pytest.raises(FileExistsError, match="already holds a bag"):
            BagWriter(run, file_name="again_0.mcap", **kwargs)
    with pytest.raises(FileExistsError, match="not empty"):
        BagWriter(run / "logs")
    (tmp_path / "plain").write_text("")
    with pytest.raises(NotADirectoryError):
        BagWriter(tmp_path / "plain")
