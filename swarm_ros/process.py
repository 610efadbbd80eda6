"""Start-up shared by the node processes."""

from __future__ import annotations

import signal
from collections.abc import Sequence

import rclpy

__all__ = ["init_node_process"]


def init_node_process(ros_args: Sequence[str]) -> None:
    """`rclpy.init` with `ros_args`, so that SIGINT and SIGTERM stop the process cleanly.

    A shell starts background jobs with SIGINT ignored, and rclpy then leaves it ignored.
    It is un-ignored with a no-op: rclpy's handler shuts the context down and the loops end
    cleanly (a KeyboardInterrupt raised inside rclpy's C++ calls would not be clean).
    """
    signal.signal(signal.SIGINT, lambda *_: None)
    rclpy.init(args=["python", *ros_args])
