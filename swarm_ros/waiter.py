"""A lean wait on a fixed set of subscriptions, for the lockstep hot path.

rclpy's executors rebuild their wait set on every turn from every entity of the node,
including each publisher's and subscription's QoS event handlers; on this machine that costs
more than the message exchange itself. The lockstep loops wait on a few subscriptions known
in advance, so `Waiter` builds one wait set with just those (and the context's signal guard,
so Ctrl-C and SIGTERM still end a wait at once) and reuses it.
"""

from __future__ import annotations

from collections.abc import Iterable
from contextlib import ExitStack
from typing import Any

from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition

__all__ = ["Waiter"]


class Waiter:
    """Waits for messages on `subscriptions` of `node` and calls their callbacks."""

    def __init__(self, node: Node, subscriptions: Iterable[Any] | None = None) -> None:
        self.node = node
        self.context = node.context
        self.subscriptions = list(node.subscriptions if subscriptions is None else subscriptions)
        self._stack = ExitStack()
        self._sigint = SignalHandlerGuardCondition(self.context)
        for sub in self.subscriptions:
            self._stack.enter_context(sub.handle)
        self._stack.enter_context(self._sigint.handle)
        self._by_pointer = {sub.handle.pointer: sub for sub in self.subscriptions}
        self._wait_set = _rclpy.WaitSet(len(self.subscriptions), 1, 0, 0, 0, 0,
                                        self.context.handle)

    def wait(self, timeout_sec: float) -> int:
        """Wait up to `timeout_sec` for any message; dispatch all that are in; return how many.

        Raises ExternalShutdownException when the context is shut down (SIGINT, SIGTERM).
        """
        if not self.context.ok():
            raise ExternalShutdownException
        ws = self._wait_set
        ws.clear_entities()
        for sub in self.subscriptions:
            ws.add_subscription(sub.handle)
        ws.add_guard_condition(self._sigint.handle)
        ws.wait(max(0, int(timeout_sec * 1e9)))
        if not self.context.ok():
            raise ExternalShutdownException
        taken = 0
        try:
            for pointer in ws.get_ready_entities("subscription"):
                sub = self._by_pointer[pointer]
                while (info := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                    sub.callback(info[0])
                    taken += 1
        except RuntimeError:
            if not self.context.ok():  # a signal shut the context down under the take
                raise ExternalShutdownException from None
            raise
        return taken

    def close(self) -> None:
        self._stack.close()
        self._sigint.destroy()
