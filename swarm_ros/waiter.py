"""A lean wait on a fixed set of subscriptions and services, for the lockstep hot path.

rclpy's executors rebuild their wait set on every turn from every entity of the node,
including each publisher's and subscription's QoS event handlers; on this machine that costs
more than the message exchange itself. The lockstep loops wait on a few subscriptions known
in advance, so `Waiter` builds one wait set with just those, the node's service servers (the
parameter services and `~/get_type_description`, so that ROS tools get their answers), and
the context's signal guard (so Ctrl-C and SIGTERM still end a wait at once), and reuses it.

The wait set is rclpy's private `_rclpy.WaitSet` (`rclpy.impl.implementation_singleton`):
rclpy 7 (Jazzy) has no public wait-set class (rclpy's own `wait_for_message` and executors
use the same private one), and the public alternative, an executor, is the per-turn rebuild
this module exists to avoid. Taking messages and requests goes through the entities' own
handles (`Subscription.handle`, `Service.handle`, `Service.send_response`) as the executors do.

Services are in the wait set at most once every `SERVICE_PERIOD` (each costs ~2 us of every
wait here, and a node has 7 of them: the parameter services and the type description): a
wait without them lasts at most `SERVICE_LATENCY`, and the next wait then has them, so a
request is answered within about `SERVICE_PERIOD` while messages flow and within
`SERVICE_LATENCY` when the node waits long.

A response Fast DDS would not deliver is sent again. Its service's response writer waits
only `max_blocking_time` (100 ms) for a new client's response reader to be discovered, and
otherwise drops the response with a warning, "failed to send response (timeout)"
(ros2/rmw_fastrtps#842). A loaded machine is slow to discover, and the client, a ROS tool
included, then waits for an answer that never comes: seen on CI, where an agent
did not answer `list_parameters` mid-run. So such a response is kept and sent again on later
waits, every `RESEND_EVERY` for up to `RESEND_FOR`; after that it is given up with a
warning naming the service.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterable
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription

__all__ = ["RESEND_EVERY", "RESEND_FOR", "SERVICE_LATENCY", "SERVICE_PERIOD", "Waiter"]

# As rclpy's executors do: a callback taking two arguments gets the message and its
# MessageInfo (Jazzy's: source and reception timestamps and sequence numbers; no publisher
# gid, so a subscriber cannot tell who sent a message).
_WITH_INFO = Subscription.CallbackType.WithMessageInfo

SERVICE_PERIOD = 0.01  # s: how often a busy node's waits include its services
SERVICE_LATENCY = 0.05  # s: the longest wait without them
RESEND_EVERY = 0.1  # s: how often an undelivered response is sent again
RESEND_FOR = 10.0  # s: how long it is sent again before it is given up
# rclpy's warning when rmw_send_response times out (the client's reader is not yet matched).
_UNDELIVERED = "failed to send response (timeout)"


@dataclass
class _Unsent:
    """A response the middleware did not deliver: sent again until `give_up` (monotonic)."""
    service: Any
    response: Any
    header: Any
    give_up: float


class Waiter:
    """Waits for messages on `subscriptions` and requests to `services` of `node` (default:
    all of the node's, as they are when the Waiter is made) and calls their callbacks."""

    def __init__(self, node: Node, subscriptions: Iterable[Any] | None = None,
                 services: Iterable[Any] | None = None) -> None:
        self.node = node
        self.context = node.context
        self.subscriptions = list(node.subscriptions if subscriptions is None else subscriptions)
        self.services = list(node.services if services is None else services)
        self._stack = ExitStack()
        self._sigint = SignalHandlerGuardCondition(self.context)
        for entity in (*self.subscriptions, *self.services):
            self._stack.enter_context(entity.handle)
        self._stack.enter_context(self._sigint.handle)
        # Held like the entities (rclpy then defers destroying it), so that `ok` may ask
        # the handle itself: rclpy's `Context.ok` takes a lock first, ~1.5 us a call here.
        context = self.context.handle
        assert context is not None, "the node's context is not initialised"
        self._stack.enter_context(context)
        self._context_ok = context.ok
        self._handles = [sub.handle for sub in self.subscriptions]
        self._service_handles = [srv.handle for srv in self.services]
        self._sigint_handle = self._sigint.handle
        self._by_pointer = {sub.handle.pointer: sub for sub in self.subscriptions}
        self._services_by_pointer = {srv.handle.pointer: srv for srv in self.services}
        self._wait_set = _rclpy.WaitSet(len(self.subscriptions), 1, 0, 0, len(self.services), 0,
                                        self.context.handle)
        self._services_due = 0.0  # monotonic time from which the next wait includes them
        self._unsent: list[_Unsent] = []
        self._resend_due = 0.0

    def ok(self) -> bool:
        """The node's context is not shut down (`rclpy.ok()` for it, in a fifth of the time)."""
        return self._context_ok()

    def wait(self, timeout_sec: float) -> int:
        """Wait up to `timeout_sec` for any message or request; dispatch all that are in.

        Returns how many messages were taken (service requests are answered, not counted).
        Raises ExternalShutdownException when the context is shut down (SIGINT, SIGTERM).
        """
        if not self._context_ok():
            raise ExternalShutdownException
        ws = self._wait_set
        ws.clear_entities()
        for handle in self._handles:
            ws.add_subscription(handle)
        serve = False
        if self._service_handles:
            now = time.monotonic()
            serve = now >= self._services_due
            if serve:
                self._services_due = now + SERVICE_PERIOD
                for handle in self._service_handles:
                    ws.add_service(handle)
            else:
                timeout_sec = min(timeout_sec, SERVICE_LATENCY)
        ws.add_guard_condition(self._sigint_handle)
        ws.wait(max(0, int(timeout_sec * 1e9)))
        if not self._context_ok():
            raise ExternalShutdownException
        taken = 0
        try:
            for pointer in ws.get_ready_entities("subscription"):
                sub = self._by_pointer[pointer]
                with_info = sub._callback_type is _WITH_INFO
                while (info := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                    if with_info:  # a callback of two arguments gets the MessageInfo too
                        sub.callback(info[0], info[1])
                    else:
                        sub.callback(info[0])
                    taken += 1
            if serve:
                for pointer in ws.get_ready_entities("service"):
                    self._serve(self._services_by_pointer[pointer])
                if self._unsent:
                    self._resend()
        except RuntimeError:
            if not self.context.ok():  # a signal shut the context down under the take
                raise ExternalShutdownException from None
            raise
        return taken

    def _serve(self, srv: Any) -> None:
        """Answer every request waiting at `srv`; a failing callback is logged, not raised:
        a bad request from a ROS tool must never stop the node."""
        while True:
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
            if header is None:
                return
            try:
                response = srv.callback(request, srv.srv_type.Response())
                if not self._send(srv, response, header):
                    self._unsent.append(_Unsent(srv, response, header,
                                                time.monotonic() + RESEND_FOR))
            except Exception as exc:  # see the docstring
                self.node.get_logger().error(
                    f"service {srv.srv_name}: request not answered ({type(exc).__name__}: "
                    f"{exc})", throttle_duration_sec=2.0)

    @staticmethod
    def _send(srv: Any, response: Any, header: Any) -> bool:
        """Send `response`; False if the middleware timed out on it (not delivered). Any
        other warning is passed on."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            srv.send_response(response, header)
        undelivered = False
        for w in caught:
            if _UNDELIVERED in str(w.message):
                undelivered = True
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return not undelivered

    def _resend(self) -> None:
        """Send the undelivered responses again (at most every `RESEND_EVERY`); give up on
        those past their `RESEND_FOR`, with a warning."""
        now = time.monotonic()
        if now < self._resend_due:
            return
        self._resend_due = now + RESEND_EVERY
        kept: list[_Unsent] = []
        for unsent in self._unsent:
            try:
                if self._send(unsent.service, unsent.response, unsent.header):
                    continue
            except Exception as exc:  # the client went away or the node is closing
                self.node.get_logger().warning(
                    f"service {unsent.service.srv_name}: response not sent again "
                    f"({type(exc).__name__}: {exc})")
                continue
            if now < unsent.give_up:
                kept.append(unsent)
            else:
                self.node.get_logger().warning(
                    f"service {unsent.service.srv_name}: a response was not delivered in "
                    f"{RESEND_FOR:g} s (the middleware never matched the client's reader); "
                    f"given up")
        self._unsent = kept

    @property
    def unsent(self) -> int:
        """Responses not yet delivered (being sent again)."""
        return len(self._unsent)

    def close(self) -> None:
        self._stack.close()
        self._sigint.destroy()
