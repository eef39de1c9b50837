"""What the nodes that take messages in batches share (bag_recorder, scene_publisher, live_view).

A second node that no executor spins: the owner creates :func:`io_node`, subscribes there with
:func:`never` as the callback, and takes what the subscriptions hold with :func:`take_all` or
:func:`take_received` (rvd_ros.rclpy_private.take), so that no message wakes it. Also the
message class of a type name (:func:`import_message_type`) and the QoS of a subscription that
matches every publisher of a topic (:func:`subscription_qos`, :func:`offered_qos`).
"""

from __future__ import annotations

import importlib
import time

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rvd.recording.run_info import qos_from_names

from .rclpy_private import take


def io_node(owner):
    """``<owner>_io`` in the owner's namespace and context, without parameter services or
    rosout."""
    return rclpy.create_node(
        f'{owner.get_name()}_io',
        namespace=owner.get_namespace(),
        context=owner.context,
        start_parameter_services=False,
        enable_rosout=False,
    )


def never(_data) -> None:
    """The callback of an io node's subscriptions: never called (the node is never spun)."""


def take_all(sub) -> list[bytes]:
    """Every message a never-spun subscription holds, as bytes."""
    out = []
    while (taken := take(sub)) is not None:
        out.append(taken[0])
    return out


def take_received(sub, topic, batch: list) -> None:
    """Append (reception time [ns], topic, bytes, publication sequence) of every message the
    subscription holds (nothing once it is gone, at shutdown)."""
    while True:
        try:
            taken = take(sub)
        except Exception:  # noqa: BLE001 - the subscription is gone (shutdown): nothing more to take
            return
        if taken is None:
            return
        data, info = taken
        seq = info.get('publication_sequence_number') or 0
        batch.append(
            (info.get('received_timestamp') or time.time_ns(), topic, data, seq & 0xFFFFFFFF))


def import_message_type(type_name: str):
    """The rclpy message class of ``pkg/msg/Type``."""
    package, _, name = type_name.partition('/msg/')
    if not name:
        raise ValueError(f'not a message type: {type_name!r}')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def offered_qos(profile) -> dict:
    """An rclpy QoSProfile (from get_publishers_info_by_topic) in rosbag2 metadata-9 form."""
    return qos_from_names(
        history=profile.history.name, depth=profile.depth, reliability=profile.reliability.name,
        durability=profile.durability.name, deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds, liveliness=profile.liveliness.name,
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def subscription_qos(infos, depth: int) -> QoSProfile:
    """Reliable unless a publisher is best effort; transient-local only if every publisher is."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
