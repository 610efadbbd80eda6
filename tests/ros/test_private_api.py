"""The two rclpy internals the lab leans on fail loudly, never silently, if rclpy changes.

The liveliness watch takes its status through rclpy's EventHandler Waitable protocol; the
parameter overrides come from `Node._parameter_overrides`. Both are checked on a real node
(this rclpy: they work) and with the internal taken away (they raise, naming the cause),
where before a changed rclpy meant no robot ever lost and no override ever applied.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from swarm_ros.liveliness import LivelinessWatch, WatchBroken, announce
from swarm_ros.parameters import parameter_overrides

pytestmark = pytest.mark.ros


@pytest.fixture
def node(ros_env: dict[str, str]) -> Iterator[Node]:
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    made = rclpy.create_node("private_api", context=context,
                             parameter_overrides=[Parameter("wheel_slip", value=0.05)])
    try:
        yield made
    finally:
        made.destroy_node()
        rclpy.shutdown(context=context)


def test_the_liveliness_watch_sees_a_writer_and_breaks_loudly(node: Node,
                                                             ros_env: dict[str, str]) -> None:
    watch = LivelinessWatch(node, {0: "/robot_0/alive"}, interval=0.0)
    other = Context()  # a participant of its own: DDS tracks no liveliness within one
    rclpy.init(context=other, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    writer = rclpy.create_node("writer", context=other)
    try:
        announce(writer, "/robot_0/alive")
        deadline = time.monotonic() + 15
        while not watch.state[0].alive and time.monotonic() < deadline:
            time.sleep(0.05)  # polling interval of the loop, not a synchronisation
            watch.poll(force=True)
    finally:
        writer.destroy_node()
        rclpy.shutdown(context=other)
    assert watch.state[0].alive == 1, "the watch never saw the live writer"
    _, handler = watch._handlers[0]
    handler.take_data = lambda: None  # what a changed rclpy's protocol would give
    with pytest.raises(WatchBroken, match="took no status for /robot_0/alive"):
        watch.poll(force=True)


def test_parameter_overrides_are_read_or_refused_loudly(node: Node) -> None:
    assert parameter_overrides(node) == {"wheel_slip": 0.05}
    del node._parameter_overrides  # what a renamed internal would leave
    with pytest.raises(RuntimeError, match="_parameter_overrides"):
        parameter_overrides(node)
