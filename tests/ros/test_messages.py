"""Every swarm_msgs type crosses a process boundary intact."""

from __future__ import annotations

import json

import pytest

from tests.ros.msg_peers import filled, to_plain

pytestmark = pytest.mark.ros

TYPES = ["ProximityScan", "WheelSpeeds", "ParticleBest", "Evaluation", "RunInfo"]


@pytest.mark.parametrize("name", TYPES)
def test_round_trip_between_processes(name: str, processes) -> None:
    processes.spawn("publisher", ["tests.ros.msg_peers", "publish", name])
    receiver = processes.spawn("receiver", ["tests.ros.msg_peers", "receive", name], capture=True)
    out, err = receiver.popen.communicate(timeout=60)
    assert receiver.popen.returncode == 0, err.decode()
    received = json.loads(out.decode().strip().splitlines()[-1])
    expected = json.loads(json.dumps(to_plain(filled(name))))
    assert received == expected
    # Every field carries a non-default value, so a dropped field would show.
    assert all(v not in (0, "", [], None) for v in expected.values())


def test_ros_env_is_isolated(ros_env: dict[str, str]) -> None:
    assert ros_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(ros_env["ROS_DOMAIN_ID"]) <= 101
