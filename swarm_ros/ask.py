"""Asking a ROS service as a careful tool does: the request is made again until one is answered.

A client that sees a service in the ROS graph (`service_is_ready`) may write its first request
before DDS has matched the client's request writer with the server's request reader; the
request is volatile, so one written then reaches no one and its future never completes (seen
on a loaded CI machine: `list_parameters` on an agent mid-run, unanswered). The graph and the
DDS match are learnt separately, and rclpy offers no way to wait for the second, so the
request is made again every `again` seconds until an answer comes or `timeout` passes.
Only for idempotent requests (the parameter services, `get_type_description`): a request
made twice may be served twice. Written here because rclpy's clients have no retry.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["ASK_AGAIN", "ask"]

ASK_AGAIN = 1.0  # s: an unanswered request is made again after this long


def ask(send: Callable[[], Any], spin_once: Callable[[float], None], timeout: float,
        again: float = ASK_AGAIN) -> tuple[Any | None, int]:
    """(The answer to the request `send()` makes, how many requests were made), or (None, n)
    if none was answered within `timeout` s. `send` returns an rclpy future (e.g.
    `client.call_async(request)`, `AsyncParameterClient.get_parameters(names)`);
    `spin_once(seconds)` turns the executor of the client's node once."""
    start = time.monotonic()
    futures = [send()]
    while True:
        for future in futures:
            if future.done():
                return future.result(), len(futures)
        waited = time.monotonic() - start
        if waited > timeout:
            return None, len(futures)
        if waited > again * len(futures):
            futures.append(send())
        spin_once(min(0.05, max(0.0, timeout - waited)))
