"""Rebuild a sampled run (:class:`rvd.sim.series.RunSeries`) and its scenario from a recorded bag.

ROS-free. The recorded CDR bytes of each loop message are decoded with the nodes' own codec
(:mod:`rvd.wire.codec`): the same decoders, the same checks and the same refusal reasons
(:data:`rvd.wire.codec.REASONS`) as the node that took the message live. No controller code is
imported: the diagnostic field names travel with the data (the numeric keys of
``/rvd/controller/status``).

Wire conventions: docs/interfaces.md (``/rvd/relative/*`` in ``target_lvlh`` / ``pursuer_body``,
``/rvd/target/odom`` in ``eci`` / ``target_lvlh``, ``/rvd/wrench_cmd`` stamped with the estimate it
answers, statuses as key/values). header.stamp is simulated time t_k = k T. Sampling of
:func:`load_run`: t = the stamps of the state topic; u[k] (held over [t_k, t_k+1)) is the wrench
stamped t_k, or when none is, the last earlier one (zero before the first); h and the diagnostics
likewise, NaN before the first.

Hostile data: a message the codec refuses, or a status whose numeric values are not numbers
(``h: 'oops'``, ``bad_value``) is skipped and counted per topic and reason
(:class:`rvd.recording.losses.Losses`, in ``info['skipped']``), as are the messages the reader
could not trust (:mod:`rvd.recording.reading`).
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvd.base.yamlio import YamlError, loads
from rvd.params.scenario import ConfigError, ScenarioConfig, scenario_section
from rvd.recording.bag_writer import ROSBAG2_RECORD
from rvd.recording.losses import Losses
from rvd.recording.reading import BagReader
from rvd.sim.series import RunSeries
from rvd.wire.codec import (WireError, check_target, decode_applicable_wrench, decode_diagnostic_values,
                            decode_relative_state)
from rvd.wire.names import ESTIMATE_TOPIC, STATE_TOPICS, STATUS_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC
from rvd.wire.names import ns_to_seconds

SCENARIO_RECORD = "scenario"
SCENARIO_KEY = "yaml"
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
Bag = str | os.PathLike[str] | BagReader


def _to_float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


# --------------------------------------------------------------------------- reading a bag

@dataclass(frozen=True)
class Stamped:
    """One decoded message: header stamp [ns], log (receive) time [ns] and what the codec made of it
    (the state x (12,) of a relative Odometry, the 13 fields of a target Odometry, u (6,) of a
    wrench, the key/values of a status)."""

    stamp_ns: int
    log_time_ns: int
    value: Any = None
    order: int = 0          # its place among the messages read (the order they were recorded)


#: The codec of each loop topic, as its node decodes it (``(stamp, value)``; WireError to refuse).
DECODERS: dict[str, Callable[[bytes], tuple[int, Any]]] = {
    TRUTH_TOPIC: decode_relative_state,
    ESTIMATE_TOPIC: decode_relative_state,
    TARGET_TOPIC: check_target,
    WRENCH_TOPIC: decode_applicable_wrench,
    STATUS_TOPIC: decode_diagnostic_values,
}


def _reader(bag: Bag) -> BagReader:
    return bag if isinstance(bag, BagReader) else BagReader(bag)


def read_stamped(bag: Bag, topics: Iterable[str], losses: Losses | None = None,
                 decoders: Mapping[str, Callable[[bytes], tuple[int, Any]]] | None = None
                 ) -> dict[str, list[Stamped]]:
    """The messages of ``topics`` in receive order, by topic, decoded from their recorded bytes.

    ``decoders``: the codec per topic (default :data:`DECODERS`, what the nodes apply). A topic
    missing from the bag gives an empty list. A message the codec refuses is skipped and counted
    in ``losses`` with the codec's reason, as is what the reader skipped.
    """
    reader = _reader(bag)
    table = {**DECODERS, **(decoders or {})}
    wanted = set(topics)
    unknown = wanted - set(table)
    if unknown:
        raise ValueError(f"no decoder for {sorted(unknown)}")
    losses = Losses() if losses is None else losses
    out: dict[str, list[Stamped]] = {t: [] for t in wanted}
    for order, m in enumerate(reader.messages(wanted, losses)):
        try:
            stamp, value = table[m.topic](m.data)
        except WireError as exc:
            losses.add(m.topic, exc.reason, 1, str(exc))
            continue
        out[m.topic].append(Stamped(stamp, m.log_time_ns, value, order))
    return out


def by_stamp(messages: Iterable[Stamped]) -> dict[int, Stamped]:
    """Messages keyed by stamp (the last received wins a repeated stamp), in stamp order."""
    table: dict[int, Stamped] = {}
    for s in messages:
        table[s.stamp_ns] = s
    return dict(sorted(table.items()))


def first_by_stamp(messages: Iterable[Stamped]) -> dict[int, Stamped]:
    """Messages keyed by stamp, the first received of a stamp kept (what the nodes keep), in stamp order."""
    table: dict[int, Stamped] = {}
    for s in messages:
        table.setdefault(s.stamp_ns, s)
    return dict(sorted(table.items()))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def numeric_fields(statuses: Iterable[Mapping[str, str]]) -> list[str]:
    """The status keys whose values are numbers in most of the statuses that carry them, in the
    order they first appear (a poisoned minority does not change which keys are numeric)."""
    tally: dict[str, list[int]] = {}
    for values in statuses:
        for key, text in values.items():
            counts = tally.setdefault(key, [0, 0])
            counts[0] += _is_number(text)
            counts[1] += 1
    return [k for k, (numeric, seen) in tally.items() if 2 * numeric > seen]


def numeric_statuses(statuses: list[Stamped], losses: Losses) -> tuple[list[Stamped], list[str]]:
    """The statuses whose numeric keys (:func:`numeric_fields`) all hold numbers, and those keys;
    the others are counted in ``losses`` as ``bad_value`` (the plant's reason for such a status)."""
    fields = numeric_fields(s.value for s in statuses)
    kept = []
    for s in statuses:
        bad = [k for k in fields if k in s.value and not _is_number(s.value[k])]
        if bad:
            losses.add(STATUS_TOPIC, "bad_value", 1, f"{bad[0]}: {s.value[bad[0]]!r}")
        else:
            kept.append(s)
    return kept, fields


def scenario_from_yaml(text: str) -> ScenarioConfig:
    """A scenario from ``ScenarioConfig.to_yaml()`` text (ROS parameter shape) or a bare mapping."""
    try:
        doc = loads(text, "the scenario record") or {}
    except YamlError as exc:
        raise ConfigError(str(exc)) from None
    if isinstance(doc, Mapping) and doc and all(
            isinstance(v, Mapping) and "ros__parameters" in v for v in doc.values()):
        return ScenarioConfig.from_dict(scenario_section(dict(doc)))
    if isinstance(doc, Mapping) and set(doc) == {"scenario"}:
        doc = doc["scenario"]
    if not isinstance(doc, Mapping):
        raise ConfigError(f"the scenario record is a {type(doc).__name__}, not a mapping")
    return ScenarioConfig.from_dict(dict(doc))


def bag_scenario(bag: Bag, metadata: Mapping[str, Mapping[str, str]] | None = None) -> ScenarioConfig | None:
    """The scenario of the bag's ``scenario`` metadata record (None if it has none)."""
    meta = _reader(bag).metadata() if metadata is None else metadata
    record = meta.get(SCENARIO_RECORD)
    if not record or SCENARIO_KEY not in record:
        return None
    try:
        return scenario_from_yaml(record[SCENARIO_KEY])
    except ConfigError as exc:
        path = bag.path if isinstance(bag, BagReader) else bag
        raise ConfigError(f"{path}: scenario record: {exc}") from exc


def bag_name(bag: Bag) -> str:
    """The bag's name: its directory name, or the .mcap file name without ``_0.mcap``."""
    path = Path(bag.path if isinstance(bag, BagReader) else bag).resolve()
    if path.is_file():
        stem = path.stem
        return stem[:-2] if stem.endswith("_0") else stem
    return path.name


def _held_index(stamps: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the last of ``stamps`` (sorted) at or before each of ``at``; -1 if none."""
    return np.searchsorted(stamps, at, side="right") - 1


def _sample_wrenches(wrenches: dict[int, Stamped], steps: np.ndarray) -> tuple[np.ndarray, int]:
    u = np.zeros((len(steps), 6))
    if not wrenches:
        return u, 0
    w_stamps = np.array(list(wrenches), dtype=np.int64)
    w_vals = np.array([s.value for s in wrenches.values()])
    idx = _held_index(w_stamps, steps)
    ok = idx >= 0
    u[ok] = w_vals[idx[ok]]
    return u, int(np.sum(ok & (w_stamps[np.maximum(idx, 0)] == steps)))


def _sample_statuses(statuses: dict[int, Stamped], fields: list[str], steps: np.ndarray):
    """(h, diag or None, diag field names, statuses matched, variants seen)."""
    h = np.full(len(steps), np.nan)
    if not statuses:
        return h, None, (), 0, set()
    s_stamps = np.array(list(statuses), dtype=np.int64)
    values = [s.value for s in statuses.values()]
    idx = _held_index(s_stamps, steps)
    ok = idx >= 0
    matched = int(np.sum(ok & (s_stamps[np.maximum(idx, 0)] == steps)))
    h_vals = np.array([_to_float(v.get("h", "nan")) for v in values])
    h[ok] = h_vals[idx[ok]]
    diag, names = None, ()
    if fields and all(all(f in v for f in fields) for v in values):
        d_vals = np.array([[_to_float(v[f]) for f in fields] for v in values])
        diag = np.full((len(steps), len(fields)), np.nan)
        diag[ok] = d_vals[idx[ok]]
        names = tuple(fields)
    return h, diag, names, matched, {v["variant"] for v in values if "variant" in v}


def load_run(bag: Bag, *, state: str = "truth", label: str | None = None,
             cfg: ScenarioConfig | None = None) -> tuple[RunSeries, ScenarioConfig, dict]:
    """The sampled run, its scenario and a summary ``info`` dict, rebuilt from a bag.

    ``bag``: a path or an open :class:`~rvd.recording.reading.BagReader`. ``state``:
    ``"truth"`` (``/rvd/relative/truth``, what metrics are meant for) or ``"estimate"``
    (``/rvd/relative/estimate``). ``cfg`` replaces the bag's ``scenario`` record (needed when
    the bag has none). ``label`` defaults to the bag's name.

    x, t: every accepted message of the state topic, t = stamp seconds. u[k]: the wrench
    stamped t_k, else the last earlier one (zero before the first). h[k], diag[k] likewise from
    the status (h NaN when absent, and for the ``nominal`` variant, as in the in-process loop);
    diag holds the numeric status keys (``diag_fields``, in the order of the first status),
    only when every status carries all of them. ``info['skipped']`` counts the skipped messages
    per topic and reason, ``info['problems']`` lists what the bag check found.
    """
    if state not in STATE_TOPICS:
        raise ValueError(f"state must be one of {', '.join(STATE_TOPICS)}, not {state!r}")
    reader = _reader(bag)
    state_topic = STATE_TOPICS[state]
    metadata = reader.metadata()
    if cfg is None:
        cfg = bag_scenario(reader, metadata)
        if cfg is None:
            raise ValueError(f"{reader.path}: no '{SCENARIO_RECORD}' metadata record; pass a scenario")
    losses = Losses()
    msgs = read_stamped(reader, (state_topic, WRENCH_TOPIC, STATUS_TOPIC), losses)
    states = by_stamp(msgs[state_topic])
    if len(states) < 2:
        raise ValueError(f"{reader.path}: {state_topic} has {len(states)} usable distinct stamps, need >= 2"
                         + (f" ({losses.summary()})" if losses else ""))
    stamps = np.array(list(states), dtype=np.int64)
    t = np.array([ns_to_seconds(s) for s in stamps])
    x = np.array([s.value for s in states.values()])
    steps = stamps[:-1]
    u, w_matched = _sample_wrenches(by_stamp(msgs[WRENCH_TOPIC]), steps)
    # the controller's step statuses carry h; its counters statuses (no h) describe the node, not a step
    kept, fields = numeric_statuses([s for s in msgs[STATUS_TOPIC] if "h" in s.value], losses)
    h, diag, diag_fields, s_matched, variants = _sample_statuses(by_stamp(kept), fields, steps)
    variant = variants.pop() if len(variants) == 1 else cfg.controller.variant
    if variant == "nominal":
        h[:] = np.nan

    name = bag_name(reader)
    info = {
        "bag": str(reader.path),
        "name": name,
        "files": [str(p) for p in reader.files],
        "state_topic": state_topic,
        "variant": variant,
        "steps": int(len(steps)),
        "t_start_s": float(t[0]),
        "t_end_s": float(t[-1]),
        "message_counts": {topic: len(v) for topic, v in msgs.items()},
        "wrench_matched": w_matched,
        "wrench_held": int(len(steps) - w_matched),
        "status_matched": s_matched,
        "has_diagnostics": diag is not None,
        "skipped": losses.by_topic(),
        "skipped_total": losses.total,
        "skipped_lines": losses.lines(),
        "problems": [p.text for p in reader.check().problems],
        "metadata": {k: dict(v) for k, v in metadata.items()
                     if k not in (ROSBAG2_RECORD, SCENARIO_RECORD)},
        "scenario_yaml": metadata.get(SCENARIO_RECORD, {}).get(SCENARIO_KEY) or cfg.to_yaml(),
    }
    meta = {"bag": str(reader.path), "state": state, "variant": variant}
    run = RunSeries(t=t, x=x, u=u, h=h, label=name if label is None else label, diag=diag,
                    diag_fields=diag_fields, meta=meta)
    return run, cfg, info


__all__ = [
    "Bag", "DECODERS", "SCENARIO_RECORD", "Stamped", "WRENCH_AXES", "bag_name", "bag_scenario", "by_stamp",
    "first_by_stamp", "load_run", "numeric_fields", "numeric_statuses", "read_stamped", "scenario_from_yaml",
]
