"""Start-up shared by the node processes."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterable, Sequence
from typing import Any

import rclpy
from rclpy.duration import Duration

__all__ = ["init_node_process", "wait_acked"]


def init_node_process(ros_args: Sequence[str]) -> None:
    """`rclpy.init` with `ros_args`, so that SIGINT and SIGTERM stop the process cleanly.

    A shell starts background jobs with SIGINT ignored, and rclpy then leaves it ignored.
    It is un-ignored with a no-op: rclpy's handler shuts the context down and the loops end
    cleanly (a KeyboardInterrupt raised inside rclpy's C++ calls would not be clean).
    """
    signal.signal(signal.SIGINT, lambda *_: None)
    rclpy.init(args=["python", *ros_args])


def wait_acked(publishers: Iterable[Any], timeout: float) -> list[str]:
    """Before a node exits: wait (`timeout` wall seconds in all) until every reader has
    acknowledged what `publishers` sent; the topics still unacknowledged."""
    deadline = time.monotonic() + timeout
    late = []
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        if not pub.wait_for_all_acked(Duration(seconds=left)):
            late.append(pub.topic_name)
    return late
