"""The lean wait (`swarm_ros.waiter.Waiter`) answers ROS tools even when the middleware drops
a response.

Fast DDS drops a response when the service's response writer has not matched the new
client's response reader within 100 ms; rclpy only warns "failed to send response (timeout)".
That is a discovery race on a loaded machine, which no test can make happen on demand. Here
a real node's real parameter service, served by a Waiter, loses its first sends the same way
(its `send_response` warns and sends nothing), and a real client on the same domain must still
get its answer.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter_client import AsyncParameterClient

from swarm_ros import waiter as waiter_module
from swarm_ros.waiter import Waiter
from tests.ros.probe import Probe

pytestmark = pytest.mark.ros

TIMEOUT = 20.0  # s


class Server:
    """A node of its own context whose list_parameters loses its first `lose` responses."""

    def __init__(self, domain: int, lose: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("waiter_server", context=self.context)
        self.node.declare_parameter("answer", 42)
        self.lost = 0
        self.sent = 0
        (service,) = [s for s in self.node.services if s.srv_name.endswith("/list_parameters")]
        real_send = service.send_response

        def send(response: Any, header: Any) -> None:
            if self.lost < lose:  # what rclpy does when rmw_send_response times out
                self.lost += 1
                warnings.warn("failed to send response (timeout): client will not receive "
                              "response", RuntimeWarning, stacklevel=2)
                return
            self.sent += 1
            real_send(response, header)

        service.send_response = send
        self.waiter = Waiter(self.node)

    def close(self) -> None:
        self.waiter.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def serve(ros_env: dict[str, str]) -> Iterator[Callable[[int], tuple[Server, Probe]]]:
    made: list[Any] = []

    def make(lose: int) -> tuple[Server, Probe]:
        domain = int(ros_env["ROS_DOMAIN_ID"])
        server, probe = Server(domain, lose), Probe(domain)
        made.extend((server, probe))
        return server, probe

    try:
        yield make
    finally:
        for thing in reversed(made):
            thing.close()


def _turn_until(server: Server, probe: Probe, condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {TIMEOUT} s waiting for {what}"
        server.waiter.wait(0.01)
        probe.executor.spin_once(timeout_sec=0.01)


def _list(server: Server, probe: Probe) -> Any:
    client = AsyncParameterClient(probe.node, "/waiter_server")
    _turn_until(server, probe, client.services_are_ready, "the server's parameter services")
    future = client.list_parameters()
    _turn_until(server, probe, future.done, "the list_parameters answer")
    return future.result()


def test_a_response_the_middleware_dropped_is_sent_again(serve) -> None:
    server, probe = serve(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the Waiter takes the drop's warning itself
        result = _list(server, probe)
    assert "answer" in result.result.names
    assert (server.lost, server.sent, server.waiter.unsent) == (3, 1, 0)


def test_a_response_never_delivered_is_given_up(serve, monkeypatch) -> None:
    monkeypatch.setattr(waiter_module, "RESEND_FOR", 0.3)
    server, probe = serve(10**9)
    client = AsyncParameterClient(probe.node, "/waiter_server")
    _turn_until(server, probe, client.services_are_ready, "the server's parameter services")
    future = client.list_parameters()
    _turn_until(server, probe, lambda: server.lost >= 1, "the request")
    _turn_until(server, probe, lambda: server.waiter.unsent == 0, "the response given up")
    tries = server.lost
    assert 2 <= tries <= 0.3 / waiter_module.RESEND_EVERY + 2  # sent again, every RESEND_EVERY
    assert not future.done()
    for _ in range(20):  # given up: not sent again
        server.waiter.wait(0.01)
    assert server.lost == tries
