"""The four things this package needs that rclpy 7.1.6 offers no public API for, in one place.

* :func:`parameter_overrides`: the parameters given to a node (its parameter files and ``-p``)
  before it declares them. Reading them first is what lets a node report an unknown name
  instead of ignoring it; rclpy keeps them in ``Node._parameter_overrides``.
* :func:`take`: take one message from a subscription without spinning it (the recorder takes
  what its subscriptions hold in batches, with no wake-up per message): ``Subscription.handle
  .take_message``.
* :func:`lifecycle_state`: the label of a lifecycle node's current state (``active``,
  ``inactive``, ``activating``, ...), which the node answers ``~/get_state`` with:
  ``LifecycleNode._state_machine.current_state``.
* :func:`release_lifecycle`: destroy a lifecycle node's state machine with the node.
  ``LifecycleNode.destroy_node`` leaves ``_state_machine`` (its transition-event publisher
  and services) holding the node, and so the context and its DDS participant, until the
  garbage collector takes it.

``tests/test_codec.py::test_private_rclpy_adapter`` exercises them on a real node and
fails loudly when a new rclpy changes them.
"""

from __future__ import annotations


def parameter_overrides(node) -> dict:
    """{name: value} of every parameter override the node was started with (lists as given)."""
    from rclpy.parameter import Parameter

    try:
        overrides = node._parameter_overrides
    except AttributeError as exc:  # pragma: no cover - a new rclpy
        raise RuntimeError(
            "rclpy changed: Node._parameter_overrides is gone (see rvd_ros.rclpy_private)"
        ) from exc
    return {
        name: ([] if p.type_ == Parameter.Type.NOT_SET else p.value)
        for name, p in overrides.items()
    }


def take(subscription):
    """(raw bytes, message info dict) of the next message the subscription holds, or None."""
    try:
        take_message = subscription.handle.take_message
    except AttributeError as exc:  # pragma: no cover - a new rclpy
        raise RuntimeError(
            "rclpy changed: Subscription.handle.take_message is gone (see rvd_ros.rclpy_private)"
        ) from exc
    return take_message(subscription.msg_type, True)


def lifecycle_state(node) -> str:
    """The label of the lifecycle node's current state (what ``~/get_state`` answers)."""
    try:
        return node._state_machine.current_state[1]
    except AttributeError as exc:  # pragma: no cover - a new rclpy
        raise RuntimeError(
            "rclpy changed: LifecycleNode._state_machine.current_state is gone "
            "(see rvd_ros.rclpy_private)"
        ) from exc


def release_lifecycle(node) -> None:
    """Destroy a destroyed lifecycle node's state machine (nothing for another node)."""
    machine = getattr(node, "_state_machine", None)
    if machine is not None:
        machine.destroy_when_not_in_use()
