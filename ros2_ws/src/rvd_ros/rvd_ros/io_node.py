"""A second node that no executor spins: its raw subscriptions are taken in batches by a timer
of the owner.

What bag_recorder, scene_publisher and live_view do to wake for no message: the owner creates
:func:`io_node`, subscribes there with :func:`never` as the callback, and takes what the
subscriptions hold with :func:`take_all` (rvd_ros.rclpy_private.take).
"""

from __future__ import annotations

import rclpy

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
