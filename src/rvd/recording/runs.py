"""Rebuild a sampled run (:class:`rvd.simulation.RunSeries`) and its scenario from a recorded bag.

ROS-free: messages are decoded from their CDR bytes with ``mcap_ros2`` using the ``ros2msg``
schemas stored in the bag itself. The helpers that turn a message into controller inputs work
on any object with the ROS field names (a decoded message, an rclpy message, a rosbags one).

Wire conventions (see the topic list of the recorder):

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
  them (and, when the controller publishes them, every name of ``DIAG_FIELDS``).

header.stamp is simulated time t_k = k T. Sampling of :func:`load_run`: t = the stamps of the
state topic; u[k] (held over [t_k, t_k+1)) is the wrench stamped t_k, or when none is, the last
earlier one (zero before the first); h and the diagnostics likewise, NaN before the first.
"""
from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from rvd.backstepping import DIAG_FIELDS
from rvd.config import ConfigError, ScenarioConfig, scenario_section
from rvd.orbit import TargetState
from rvd.recording.bag_writer import ROSBAG2_RECORD
from rvd.recording.repair import is_finalized, mcap_files, read_bag_messages, read_bag_metadata, \
    recover_records
from rvd.recording.schemas import message_schema
from rvd.runseries import RunSeries
from rvd.wire import (NS_PER_S, ns_to_seconds, relative_state_fields, relative_state_from_fields,  # noqa: F401
                      seconds_to_ns, target_from_fields)

TOPIC_CLOCK = "/clock"
TOPIC_TARGET = "/rvd/target/odom"
TOPIC_TRUTH = "/rvd/relative/truth"
TOPIC_ESTIMATE = "/rvd/relative/estimate"
TOPIC_WRENCH = "/rvd/wrench_cmd"
TOPIC_STATUS = "/rvd/controller/status"
STATE_TOPICS = {"truth": TOPIC_TRUTH, "estimate": TOPIC_ESTIMATE}

SCENARIO_RECORD = "scenario"
SCENARIO_KEY = "yaml"
WRENCH_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")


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
    """One decoded message: header stamp [ns], log (receive) time [ns], the message."""

    stamp_ns: int
    log_time_ns: int
    msg: Any


def _file_schemas(mcap_path: Path) -> list[Schema]:
    if is_finalized(mcap_path):
        with open(mcap_path, "rb") as handle:
            summary = make_reader(handle).get_summary()
        if summary is not None:
            return list(summary.schemas.values())
    return list(recover_records(mcap_path).schemas.values())


class _Decoders:
    """CDR decoders by type name, from the bag's own schemas (the installed ones as fallback)."""

    def __init__(self, bag: str | os.PathLike[str]):
        self._schemas: dict[str, Schema] = {}
        for path in mcap_files(bag):
            for schema in _file_schemas(path):
                self._schemas.setdefault(schema.name, schema)
        self._decoders: dict[str, Any] = {}

    def __call__(self, type_name: str, data: bytes) -> Any:
        decoder = self._decoders.get(type_name)
        if decoder is None:
            schema = self._schemas.get(type_name)
            if schema is None:
                ms = message_schema(type_name)
                schema = Schema(id=1, name=ms.name, encoding=ms.encoding, data=ms.text.encode())
            decoder = DecoderFactory().decoder_for("cdr", Schema(
                id=1, name=schema.name, encoding=schema.encoding, data=schema.data))
            if decoder is None:
                raise ValueError(f"cannot decode {type_name!r} (schema encoding {schema.encoding!r})")
            self._decoders[type_name] = decoder
        return decoder(data)


def read_stamped(bag: str | os.PathLike[str], topics: Iterable[str]) -> dict[str, list[Stamped]]:
    """Decoded messages of ``topics`` (those with a header) in receive order, by topic.

    Messages of other topics are not decoded. A topic missing from the bag gives an empty list.
    """
    wanted = set(topics)
    decode = _Decoders(bag)
    out: dict[str, list[Stamped]] = {t: [] for t in wanted}
    for m in read_bag_messages(bag):
        if m.topic not in wanted:
            continue
        msg = decode(m.type_name, m.data)
        out[m.topic].append(Stamped(stamp_to_ns(msg.header.stamp), m.log_time_ns, msg))
    return out


def by_stamp(messages: Iterable[Stamped]) -> dict[int, Stamped]:
    """Messages keyed by stamp (the last received wins a repeated stamp), in stamp order."""
    table: dict[int, Stamped] = {}
    for s in messages:
        table[s.stamp_ns] = s
    return dict(sorted(table.items()))


def scenario_from_yaml(text: str) -> ScenarioConfig:
    """A scenario from ``ScenarioConfig.to_yaml()`` text (ROS parameter shape) or a bare mapping."""
    doc = yaml.safe_load(text) or {}
    if isinstance(doc, Mapping) and doc and all(
            isinstance(v, Mapping) and "ros__parameters" in v for v in doc.values()):
        return ScenarioConfig.from_dict(scenario_section(dict(doc)))
    if isinstance(doc, Mapping) and set(doc) == {"scenario"}:
        doc = doc["scenario"]
    return ScenarioConfig.from_dict(dict(doc) if isinstance(doc, Mapping) else doc)


def bag_scenario(bag: str | os.PathLike[str],
                 metadata: Mapping[str, Mapping[str, str]] | None = None) -> ScenarioConfig | None:
    """The scenario of the bag's ``scenario`` metadata record (None if it has none)."""
    meta = read_bag_metadata(bag) if metadata is None else metadata
    record = meta.get(SCENARIO_RECORD)
    if not record or SCENARIO_KEY not in record:
        return None
    try:
        return scenario_from_yaml(record[SCENARIO_KEY])
    except yaml.YAMLError as exc:
        raise ConfigError(f"{bag}: scenario record is not valid YAML: {exc}") from exc


def bag_name(bag: str | os.PathLike[str]) -> str:
    """The bag's name: its directory name, or the .mcap file name without ``_0.mcap``."""
    path = Path(bag).resolve()
    if path.is_file():
        stem = path.stem
        return stem[:-2] if stem.endswith("_0") else stem
    return path.name


def _held_index(stamps: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the last of ``stamps`` (sorted) at or before each of ``at``; -1 if none."""
    return np.searchsorted(stamps, at, side="right") - 1


def load_run(bag: str | os.PathLike[str], *, state: str = "truth", label: str | None = None,
             cfg: ScenarioConfig | None = None) -> tuple[RunSeries, ScenarioConfig, dict]:
    """The sampled run, its scenario and a summary ``info`` dict, rebuilt from a bag.

    ``state``: ``"truth"`` (``/rvd/relative/truth``, what metrics are meant for) or
    ``"estimate"`` (``/rvd/relative/estimate``). ``cfg`` replaces the bag's ``scenario``
    record (needed when the bag has none). ``label`` defaults to the bag's name.

    x, t: every message of the state topic, t = stamp seconds. u[k]: the wrench stamped t_k,
    else the last earlier one (zero before the first). h[k], diag[k] likewise from the status
    (h NaN when absent, and for the ``nominal`` variant, as in :func:`run_closed_loop`); diag
    only when the status carries every name of ``DIAG_FIELDS``.
    """
    if state not in STATE_TOPICS:
        raise ValueError(f"state must be one of {', '.join(STATE_TOPICS)}, not {state!r}")
    state_topic = STATE_TOPICS[state]
    metadata = read_bag_metadata(bag)
    if cfg is None:
        cfg = bag_scenario(bag, metadata)
        if cfg is None:
            raise ValueError(f"{bag}: no '{SCENARIO_RECORD}' metadata record; pass a scenario")
    msgs = read_stamped(bag, (state_topic, TOPIC_WRENCH, TOPIC_STATUS))
    states = by_stamp(msgs[state_topic])
    if len(states) < 2:
        raise ValueError(f"{bag}: {state_topic} has {len(states)} distinct stamps, need >= 2")
    stamps = np.array(list(states), dtype=np.int64)
    t = np.array([ns_to_seconds(s) for s in stamps])
    x = np.array([odometry_to_state(s.msg) for s in states.values()])
    steps = stamps[:-1]

    wrenches = by_stamp(msgs[TOPIC_WRENCH])
    u = np.zeros((len(steps), 6))
    w_matched = 0
    if wrenches:
        w_stamps = np.array(list(wrenches), dtype=np.int64)
        w_vals = np.array([wrench_to_array(s.msg) for s in wrenches.values()])
        idx = _held_index(w_stamps, steps)
        ok = idx >= 0
        u[ok] = w_vals[idx[ok]]
        w_matched = int(np.sum(ok & (w_stamps[np.maximum(idx, 0)] == steps)))

    statuses = by_stamp(msgs[TOPIC_STATUS])
    h = np.full(len(steps), np.nan)
    diag = None
    s_matched = 0
    variant = cfg.controller.variant
    if statuses:
        s_stamps = np.array(list(statuses), dtype=np.int64)
        values = [diagnostic_values(s.msg) for s in statuses.values()]
        idx = _held_index(s_stamps, steps)
        ok = idx >= 0
        s_matched = int(np.sum(ok & (s_stamps[np.maximum(idx, 0)] == steps)))
        h_vals = np.array([_to_float(v.get("h", "nan")) for v in values])
        h[ok] = h_vals[idx[ok]]
        if all(all(f in v for f in DIAG_FIELDS) for v in values):
            d_vals = np.array([[_to_float(v[f]) for f in DIAG_FIELDS] for v in values])
            diag = np.full((len(steps), len(DIAG_FIELDS)), np.nan)
            diag[ok] = d_vals[idx[ok]]
        variants = {v["variant"] for v in values if "variant" in v}
        if len(variants) == 1:
            variant = variants.pop()
    if variant == "nominal":
        h[:] = np.nan

    name = bag_name(bag)
    info = {
        "bag": str(bag),
        "name": name,
        "files": [str(p) for p in mcap_files(bag)],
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
        "metadata": {k: dict(v) for k, v in metadata.items()
                     if k not in (ROSBAG2_RECORD, SCENARIO_RECORD)},
        "scenario_yaml": metadata.get(SCENARIO_RECORD, {}).get(SCENARIO_KEY) or cfg.to_yaml(),
    }
    run = RunSeries(t=t, x=x, u=u, h=h, label=name if label is None else label, diag=diag,
                    diag_fields=tuple(DIAG_FIELDS) if diag is not None else (),
                    meta={"bag": str(bag), "state": state, "variant": variant})
    return run, cfg, info


__all__ = [
    "RelativeOdometry", "STATE_TOPICS", "Stamped", "TOPIC_CLOCK", "TOPIC_ESTIMATE", "TOPIC_STATUS",
    "TOPIC_TARGET", "TOPIC_TRUTH", "TOPIC_WRENCH", "WRENCH_AXES", "bag_name", "bag_scenario",
    "by_stamp", "diagnostic_values", "load_run", "ns_to_seconds", "ns_to_stamp",
    "odometry_to_state", "odometry_to_target", "read_stamped", "scenario_from_yaml",
    "seconds_to_ns", "stamp_to_ns", "state_to_odometry", "wrench_to_array",
]
