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


def _private(obj, path: str, where: str):
    """``obj.<path>`` (a dotted path of rclpy's private attributes); RuntimeError naming
    ``where`` when rclpy no longer has it."""
    try:
        for name in path.split("."):
            obj = getattr(obj, name)
    except AttributeError as exc:  # pragma: no cover - a new rclpy
        raise RuntimeError(f"rclpy changed: {where} is gone (see rvd_ros.rclpy_private)") from exc
    return obj


def parameter_overrides(node) -> dict:
    """{name: value} of every parameter override the node was started with (lists as given)."""
    from rclpy.parameter import Parameter

    overrides = _private(node, "_parameter_overrides", "Node._parameter_overrides")
    return {
        name: ([] if p.type_ == Parameter.Type.NOT_SET else p.value)
        for name, p in overrides.items()
    }


def take(subscription):
    """(raw bytes, message info dict) of the next message the subscription holds, or None."""
    where = "Subscription.handle.take_message"
    take_message = _private(subscription, "handle.take_message", where)
    return take_message(subscription.msg_type, True)


def lifecycle_state(node) -> str:
    """The label of the lifecycle node's current state (what ``~/get_state`` answers)."""
    machine = _private(node, "_state_machine", "LifecycleNode._state_machine")
    return _private(machine, "current_state", "LifecycleNode._state_machine.current_state")[1]


def release_lifecycle(node) -> None:
    """Destroy a destroyed lifecycle node's state machine (nothing for another node)."""
    from rclpy.lifecycle import LifecycleNode

    if isinstance(node, LifecycleNode):
        _private(node, "_state_machine", "LifecycleNode._state_machine").destroy_when_not_in_use()
