"""Start-up shared by the node processes."""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import rclpy
from rclpy.duration import Duration

__all__ = ["init_node_process", "leave", "release_writers", "wait_acked"]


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


def release_writers(node: Any) -> None:
    """The last step of a node's shutdown: its publishers destroyed, so that every reader
    sees them leave (a clean exit, not a lapsed liveliness), and nothing else torn down.

    Destroying the node (`destroy_node`, its subscriptions' event handlers, the context's
    participant) has been seen to spin forever inside Fast DDS (`DomainParticipant::
    set_listener`, 100 % CPU, holding the GIL, so no Python timer can act): an agent that had
    finished its run ignored SIGINT and SIGTERM and was killed. The process ends with
    `leave` instead, and the operating system reclaims the rest; the others drop its
    remaining endpoints from the graph when its participant lease runs out."""
    for pub in list(node.publishers):
        node.destroy_publisher(pub)


def leave(code: int) -> None:
    """End the process now with exit code `code`, without Python's finalisation (which
    would destroy the ROS entities still held: see `release_writers`)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
