"""Subscriptions no executor dispatches: the node takes their samples itself (private rclpy API).

Measured here (rclpy 7.1.6, EventsExecutor, Float64): handing one message to a subscription
callback costs 40-100 us of CPU (DDS listener -> executor queue -> wake-up -> Python), a direct
``take`` of a waiting serialized message 5-6 us and an empty ``take`` about 1 us. A periodic
node that only needs the newest inputs once per period therefore takes them at its period.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.qos import QoSProfile


class PolledSubscription:
    """A subscription of ``node`` that no executor sees: its owner takes the samples itself.

    The endpoint belongs to ``node`` (same node name in the ROS graph, names resolved and remapped
    by rcl as for ``create_subscription``), but it is not in ``node.subscriptions``, so executors
    never dispatch it. :meth:`destroy` must be called before ``node.destroy_node()``.
    """

    def __init__(self, node: Any, msg_type: Any, topic: str, qos_profile: QoSProfile) -> None:
        from rclpy.type_support import check_is_valid_msg_type

        check_is_valid_msg_type(msg_type)  # also imports the type support, as create_subscription does
        self.msg_type = msg_type
        with node.handle:
            self._handle = _rclpy_impl.Subscription(node.handle, msg_type, topic, qos_profile.get_c_qos_profile())
        self.topic_name: str = self._handle.get_topic_name()

    def take_raw(self) -> bytes | None:
        """The oldest waiting message, serialized (CDR), or None if none is waiting."""
        taken = self._handle.take_message(self.msg_type, True)
        return None if taken is None else taken[0]

    def take_raw_with_info(self) -> tuple[bytes, dict[str, Any]] | None:
        """The oldest waiting message, serialized, with its message info (``source_timestamp`` in ns
        of the writer's system clock, ``publication_sequence_number``), or None if none is waiting."""
        taken = self._handle.take_message(self.msg_type, True)
        return None if taken is None else (taken[0], taken[1])

    def get_publisher_count(self) -> int:
        """Matched publishers, reader side (the name of rclpy's ``Subscription`` method)."""
        return int(self._handle.get_publisher_count())

    def destroy(self) -> None:
        self._handle.destroy_when_not_in_use()


class InputWaiter:
    """Block until one of a node's :class:`PolledSubscription` s has a message waiting, or a timeout.

    An rcl wait set over the polled endpoints (the ones no executor sees): the calling thread sleeps
    in the middleware and is woken by the arrival of a message, so a stage that needs the inputs of
    the sample in progress reacts within microseconds of their arrival instead of polling on a
    timer (one wake-up per arriving message, none while nothing arrives).
    """

    def __init__(self, context: Any, subscriptions: Iterable[PolledSubscription]) -> None:
        self._handles = [sub._handle for sub in subscriptions]
        self._wait_set = _rclpy_impl.WaitSet(len(self._handles), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` seconds for a message; True if one is waiting."""
        wait_set = self._wait_set
        wait_set.clear_entities()
        for handle in self._handles:
            wait_set.add_subscription(handle)
        wait_set.wait(max(0, int(timeout_s * 1e9)))
        return bool(wait_set.get_ready_entities("subscription"))
