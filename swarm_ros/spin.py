"""Executor turns that end cleanly when the context is shut down (SIGINT, SIGTERM)."""

from __future__ import annotations

from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException

__all__ = ["spin_once"]


def spin_once(executor: Any, timeout_sec: float) -> None:
    """One executor turn; raises ExternalShutdownException once the context is shut down
    (calling the executor then would raise an RCLError about an invalid context)."""
    if not rclpy.ok():
        raise ExternalShutdownException
    try:
        executor.spin_once(timeout_sec=timeout_sec)
    except Exception:
        if not rclpy.ok():  # shut down while waiting
            raise ExternalShutdownException from None
        raise
