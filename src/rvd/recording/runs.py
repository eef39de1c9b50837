"""Rebuild a sampled run (:class:`rvd.sim.series.RunSeries`) and its scenario from a recorded bag.

ROS-free: messages are decoded from their CDR bytes with ``mcap_ros2`` using the ``ros2msg``
schemas stored in the bag itself. The helpers that turn a message into controller inputs work
on any object with the ROS field names (a decoded message, an rclpy message, a rosbags one).
No controller code is imported: the diagnostic field names travel with the data (the numeric
keys of ``/rvd/controller/status``).

Wire conventions (:mod:`rvd.wire`, docs/interfaces.md):

* ``/rvd/relative/truth``, ``/rvd/relative/estimate`` (nav_msgs/msg/Odometry, frame
  ``target_lvlh``, child ``pursuer_body``): pose.position = relative position in target_lvlh
  components; pose.orientation = quaternion [x, y, z, w] of pursuer_body relative to
  target_lvlh, sigma = quat_to_mrp(q), R = mrp_to_dcm(sigma) maps target_lvlh components to
  pursuer_body ones, so the paper's r = R @ position; twist.linear = v, twist.angular = omega
  (pursuer_body). The state is x = [r, sigma, v, omega].
* ``/rvd/target/odom`` (frame ``eci``, child ``target_lvlh``): pose.position = target ECI
  position [m], twist.linear.x = r_dot, twist.angular.z = nu_dot.
* ``/rvd/wrench_cmd`` (geometry_msgs/msg/WrenchStamped): stamp = the stamp of the estimate it
  answers; u = [force, torque].
* ``/rvd/controller/status`` (diagnostic_msgs/msg/DiagnosticArray): key/values, ``h`` among
  them and, when the controller publishes them, its diagnostics.

header.stamp is simulated time t_k = k T. Sampling of :func:`load_run`: t = the stamps of the
state topic; u[k] (held over [t_k, t_k+1)) is the wrench stamped t_k, or when none is, the last
earlier one (zero before the first); h and the diagnostics likewise, NaN before the first.

Hostile data: a message that does not decode, has no valid stamp, carries a non-finite or
impossible value, or a status whose numeric values are not numbers (``h: 'oops'``) is skipped
and counted per topic and reason (:class:`rvd.recording.losses.Losses`, in ``info['skipped']``),
as are the messages the reader could not trust (:mod:`rvd.recording.reading`).
"""
from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from rvd.base.yamlio import YamlError, loads
from rvd.dynamics.orbit import TargetState
from rvd.params.scenario import ConfigError, ScenarioConfig, scenario_section
from rvd.recording.bag_writer import ROSBAG2_RECORD
from rvd.recording.chunks import why
from rvd.recording.losses import Losses
from rvd.recording.reading import BagReader
from rvd.recording.schemas import message_schema
from rvd.sim.series import RunSeries
from rvd.wire.fields import relative_state_fields, relative_state_from_fields, target_from_fields
from rvd.wire.names import (
    BODY_FRAME,
    ECI_FRAME,
    ESTIMATE_TOPIC,
    LVLH_FRAME,
    NS_PER_S,
    STATE_TOPICS,
    STATUS_TOPIC,
    TARGET_TOPIC,
    TRUTH_TOPIC,
    WRENCH_TOPIC,
    ns_to_seconds,
    seconds_to_ns,
)

SCENARIO_RECORD = "scenario"
SCENARIO_KEY = "yaml"
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
Bag = str | os.PathLike[str] | BagReader


# --------------------------------------------------------------------------- message helpers

def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (``sec``, ``nanosec``) -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec) of a builtin_interfaces/Time."""
    return divmod(int(t_ns), NS_PER_S)


def _xyz(v: Any) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def odometry_to_state(msg: Any) -> np.ndarray:
    """x = [r, sigma, v, omega] (12,) of a relative Odometry (truth or estimate), pursuer_body.

    ``msg`` is anything with nav_msgs/msg/Odometry's field names.
    """
    pose, twist = msg.pose.pose, msg.twist.twist
    o = pose.orientation
    return relative_state_from_fields(_xyz(pose.position), [float(o.x), float(o.y), float(o.z), float(o.w)],
                                      _xyz(twist.linear), _xyz(twist.angular))


@dataclass(frozen=True)
class RelativeOdometry:
    """The Odometry fields of a relative state (what a publisher puts on the wire)."""

    position: np.ndarray  # (3,) relative position, target_lvlh components [m]
    orientation: np.ndarray  # (4,) quaternion [x, y, z, w] of pursuer_body relative to target_lvlh
    linear: np.ndarray  # (3,) v, pursuer_body [m/s]
    angular: np.ndarray  # (3,) omega, pursuer_body [rad/s]


def state_to_odometry(x) -> RelativeOdometry:
    """Inverse of :func:`odometry_to_state`: the pose/twist fields that encode state x (12,)."""
    p, q, v, w = relative_state_fields(x)
    return RelativeOdometry(position=p, orientation=q, linear=np.array(v), angular=np.array(w))


def odometry_to_target(msg: Any, mu: float) -> TargetState:
    """The controller's :class:`TargetState` from a ``/rvd/target/odom`` Odometry."""
    tw = msg.twist.twist
    return target_from_fields(_xyz(msg.pose.pose.position), _xyz(tw.linear), _xyz(tw.angular), float(mu))


def wrench_to_array(msg: Any) -> np.ndarray:
    """u = [force, torque] (6,) of a WrenchStamped (or a Wrench)."""
    w = msg.wrench if hasattr(msg, "wrench") else msg
    return np.array(_xyz(w.force) + _xyz(w.torque))


def diagnostic_values(msg: Any) -> dict[str, str]:
    """All key/values of a DiagnosticArray (every status; a later status wins a repeated key)."""
    out: dict[str, str] = {}
    for status in getattr(msg, "status", []):
        for kv in getattr(status, "values", []):
            out[str(kv.key)] = str(kv.value)
    return out


def _to_float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


# --------------------------------------------------------------------------- reading a bag

@dataclass(frozen=True)
class Stamped:
    """One decoded message: header stamp [ns], log (receive) time [ns], the message, its value.

    ``value`` is what the loop uses of it, checked: the state x (12,) of a relative Odometry,
    the (position, linear, angular) fields of a target Odometry, u (6,) of a wrench, the
    key/values of a status; None for other topics.
    """

    stamp_ns: int
    log_time_ns: int
    msg: Any
    value: Any = None


class Refused(ValueError):
    """A decoded message that cannot be used; ``reason`` is a :data:`rvd.recording.losses.REASONS` key."""

    def __init__(self, reason: str, text: str):
        super().__init__(text)
        self.reason = reason


def _finite(values, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise Refused("invalid_value", f"non-finite {what}")
    return array


def _frames(msg: Any, frame: str, child: str) -> None:
    """The nodes refuse other frame ids (rvd.wire.codec): so do the readers of their bags."""
    got = (str(msg.header.frame_id), str(getattr(msg, "child_frame_id", child)))
    if got != (frame, child):
        raise Refused("wrong_frame", f"frames {got[0]!r} / {got[1]!r}, expected {frame!r} / {child!r}")


def _relative_value(msg: Any) -> np.ndarray:
    _frames(msg, LVLH_FRAME, BODY_FRAME)
    try:
        x = odometry_to_state(msg)
    except ValueError as exc:
        raise Refused("invalid_value", str(exc)) from None
    return _finite(x, "relative state")


def _target_value(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    _frames(msg, ECI_FRAME, LVLH_FRAME)
    tw = msg.twist.twist
    position = _finite(_xyz(msg.pose.pose.position), "target position")
    if not position @ position > 0.0:
        raise Refused("invalid_value", "target position at the origin")
    return position, _finite(_xyz(tw.linear), "target twist"), _finite(_xyz(tw.angular), "target twist")


def _wrench_value(msg: Any) -> np.ndarray:
    if str(msg.header.frame_id) != BODY_FRAME:
        raise Refused("wrong_frame", f"frame {msg.header.frame_id!r}, expected {BODY_FRAME!r}")
    return _finite(wrench_to_array(msg), "wrench")


#: The checked value of each loop topic's messages (topics not listed carry no value).
VALUES = {
    TRUTH_TOPIC: _relative_value,
    ESTIMATE_TOPIC: _relative_value,
    TARGET_TOPIC: _target_value,
    WRENCH_TOPIC: _wrench_value,
    STATUS_TOPIC: diagnostic_values,
}


def _header_stamp_ns(msg: Any) -> int:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is None:
        raise Refused("no_stamp", "no header stamp")
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0 or not 0 <= nanosec < NS_PER_S:
        raise Refused("no_stamp", f"invalid stamp {sec} s {nanosec} ns")
    return sec * NS_PER_S + nanosec


class _Decoders:
    """CDR decoders by type name, from the bag's own schemas (the installed ones as fallback)."""

    def __init__(self, schemas: Mapping[str, Schema]):
        self._schemas = dict(schemas)
        self._decoders: dict[str, Any] = {}

    def _decoder(self, type_name: str) -> Any:
        schema = self._schemas.get(type_name)
        if schema is None:
            ms = message_schema(type_name)
            schema = Schema(id=1, name=ms.name, encoding=ms.encoding, data=ms.text.encode())
        decoder = DecoderFactory().decoder_for("cdr", Schema(
            id=1, name=schema.name, encoding=schema.encoding, data=schema.data))
        if decoder is None:
            raise ValueError(f"cannot decode {type_name!r} (schema encoding {schema.encoding!r})")
        return decoder

    def __call__(self, type_name: str, data: bytes) -> Any:
        """The decoded message; Refused('undecodable') for bytes or a schema that do not decode."""
        try:
            decoder = self._decoders.get(type_name)
            if decoder is None:
                decoder = self._decoders[type_name] = self._decoder(type_name)
            return decoder(data)
        except Exception as exc:  # noqa: BLE001 - third-party decoding of hostile bytes: refuse any failure
            raise Refused("undecodable", f"{len(data)} bytes as {type_name}: {why(exc)}") from None


def _reader(bag: Bag) -> BagReader:
    return bag if isinstance(bag, BagReader) else BagReader(bag)


def read_stamped(bag: Bag, topics: Iterable[str], losses: Losses | None = None) -> dict[str, list[Stamped]]:
    """Decoded messages of ``topics`` (those with a header) in receive order, by topic.

    Messages of other topics are not decoded. A topic missing from the bag gives an empty list.
    A message that does not decode, has no valid stamp or whose value is refused (:data:`VALUES`)
    is skipped and counted in ``losses``, as is what the reader skipped.
    """
    reader = _reader(bag)
    wanted = set(topics)
    decode = _Decoders(reader.schemas())
    losses = Losses() if losses is None else losses
    out: dict[str, list[Stamped]] = {t: [] for t in wanted}
    for m in reader.messages(wanted, losses):
        try:
            msg = decode(m.type_name, m.data)
            stamp = _header_stamp_ns(msg)
            check = VALUES.get(m.topic)
            value = check(msg) if check is not None else None
        except Refused as exc:
            losses.add(m.topic, exc.reason, 1, str(exc))
            continue
        out[m.topic].append(Stamped(stamp, m.log_time_ns, msg, value))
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
    the others are counted in ``losses`` as ``non_numeric``."""
    fields = numeric_fields(s.value for s in statuses)
    kept = []
    for s in statuses:
        bad = [k for k in fields if k in s.value and not _is_number(s.value[k])]
        if bad:
            losses.add(STATUS_TOPIC, "non_numeric", 1, f"{bad[0]}: {s.value[bad[0]]!r}")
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
    "Bag", "RelativeOdometry", "Refused", "SCENARIO_RECORD", "Stamped", "VALUES", "WRENCH_AXES",
    "bag_name", "bag_scenario", "by_stamp", "diagnostic_values", "load_run", "ns_to_seconds",
    "ns_to_stamp", "numeric_fields", "numeric_statuses", "odometry_to_state", "odometry_to_target",
    "read_stamped", "scenario_from_yaml", "seconds_to_ns", "stamp_to_ns", "state_to_odometry",
    "wrench_to_array",
]
