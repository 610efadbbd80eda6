"""An in-test ROS node on the test's domain: collects messages, publishes test input.

It lives in an rclpy context of its own, so every test gets a fresh one.
"""

from __future__ import annotations

import faulthandler
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from swarm_ros import ask

CLOSE_TIMEOUT = 60.0  # s


class Probe:
    def __init__(self, domain: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = defaultdict(list)

    def collect(self, msg_type: Any, topic: str, qos: Any = 10) -> list[Any]:
        box = self.messages[topic]
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def matched(self, topic: str) -> int:
        """How many publishers the probe's subscription(s) of `topic` are matched with."""
        return max((s.get_publisher_count() for s in self.node.subscriptions
                    if s.topic_name == topic), default=0)

    def publisher(self, msg_type: Any, topic: str, qos: Any = 10) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def spin_until(self, condition: Callable[[], bool], timeout: float,
                   what: str = "condition") -> None:
        """Spin until `condition()` holds; fail the test after `timeout` wall seconds."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def ask(self, send: Callable[[], Any], timeout: float, what: str) -> Any:
        """The answer to the service request `send()` makes, asked again each second until
        answered (`swarm_ros.ask`); fail the test after `timeout` wall seconds."""
        answer, made = ask.ask(send, lambda s: self.executor.spin_once(timeout_sec=s), timeout)
        if answer is None:
            raise AssertionError(f"no answer to {what} within {timeout} s ({made} requests)")
        return answer

    def parameter_client(self, node: str, timeout: float = 30) -> Any:
        """An `AsyncParameterClient` of `node` (e.g. "/world_server") once its parameter
        services are in the graph (ask with `ask`: the first request may still be lost)."""
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node)
        self.spin_until(client.services_are_ready, timeout, f"{node}'s parameter services")
        return client

    def close(self) -> None:
        """Tear the probe down, within `CLOSE_TIMEOUT` s: a teardown was once seen to wait
        forever inside Fast DDS (its event thread on a shared-memory port's lock, after other
        tests had killed processes), which would hang the whole suite. Past the deadline
        faulthandler writes every thread's stack to stderr and ends this worker (its test
        fails, naming the hang), as the nodes' watchdog does."""
        faulthandler.dump_traceback_later(CLOSE_TIMEOUT, exit=True)
        try:
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.context)
        finally:
            faulthandler.cancel_dump_traceback_later()
