"""Who is who on a domain: agents in their robots' namespaces, one world, one agent per robot."""

from __future__ import annotations

import os
import subprocess

import pytest
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros import liveliness
from swarm_ros.topics import ALIVE, QOS, WORLD_ALIVE

pytestmark = pytest.mark.ros

AGENT = ["robot_agent", "--robots", "2", "--algorithm", "qlearn-table", "--episodes", "2",
         "--set", "evaluation_steps=20"]


def _node_names(probe) -> set[str]:
    return {f"{ns.rstrip('/')}/{name}" for name, ns in probe.node.get_node_names_and_namespaces()}


def test_an_agent_lives_in_its_robots_namespace_and_remaps(processes, probe) -> None:
    processes.spawn("agent_1", [*AGENT, "--robot", "1"])
    processes.spawn("moved", [*AGENT, "--robot", "0", "--ros-args", "-r", "__ns:=/elsewhere"])
    probe.spin_until(lambda: {"/robot_1/agent", "/elsewhere/agent"} <= _node_names(probe), 60,
                     "both agents in the graph")
    # Their topics may reach the graph after their nodes do.
    mine = {"/robot_1/wheels", "/elsewhere/wheels", "/elsewhere/evaluation"}
    probe.spin_until(lambda: mine <= dict(probe.node.get_topic_names_and_types()).keys(), 60,
                     "both agents' topics in the graph")
    topics = dict(probe.node.get_topic_names_and_types())
    assert topics["/robot_1/wheels"] == ["swarm_msgs/msg/WheelSpeeds"]
    assert "/elsewhere/wheels" in topics and "/elsewhere/evaluation" in topics
    assert "/robot_0/wheels" not in topics  # the remapped agent left robot 0's names


def test_a_second_agent_for_the_same_robot_is_refused(rival_window, processes, probe) -> None:
    first = processes.spawn("first", [*AGENT, "--robot", "0"])
    wheels = probe.collect(WheelSpeeds, "/robot_0/wheels", QOS)
    scans = probe.publisher(ProximityScan, "/robot_0/proximity", QOS)
    # The first agent answers a scan: it is past its start-up check.
    probe.spin_until(lambda: scans.get_subscription_count() > 0, 60, "the first agent")
    scan = ProximityScan(robot=0, step=0)

    def answered() -> bool:
        scans.publish(scan)  # step 0 again until it is answered, as the world does
        return bool(wheels)

    probe.spin_until(answered, 60, "an answer")
    second = processes.spawn("second", [*AGENT, "--robot", "0"], capture=True)
    _, err = second.popen.communicate(timeout=60)
    assert second.popen.returncode == 2
    lines = err.decode().strip().splitlines()
    assert len(lines) == 1 and "robot 0 is already driven" in lines[0], err.decode()
    assert "/robot_0/agent" in lines[0]
    assert first.popen.poll() is None  # the first one goes on


def test_a_second_world_on_the_domain_is_refused(rival_window, processes, probe) -> None:
    first = processes.spawn("world", ["sim_server", "--robots", "1"])
    assert first.log_path is not None
    probe.spin_until(lambda: "serving 1 robots" in first.log_path.read_text(), 60,
                     "the first world past its start-up check")
    second = processes.spawn("world2", ["sim_server", "--robots", "1"], capture=True)
    _, err = second.popen.communicate(timeout=60)
    assert second.popen.returncode == 2
    lines = [x for x in err.decode().strip().splitlines() if not x.startswith("pybullet build")]
    assert len(lines) == 1 and "another world already serves ROS domain" in lines[0], lines
    assert "/world_server is alive on /world/alive" in lines[0]
    assert first.popen.poll() is None


def test_the_rival_check_watches_from_the_nodes_own_participant(
        rival_window, processes, probe, monkeypatch) -> None:
    """No second participant, no child process: the check a node makes at its start, and an
    agents part's check of its robots, is a reader of its own (here the test's probe node
    stands in for a starting world and for a part's monitor)."""
    world = processes.spawn("world", ["sim_server", "--robots", "1"])
    assert world.log_path is not None
    probe.spin_until(lambda: "serving 1 robots" in world.log_path.read_text(), 60,
                     "the world past its start-up check")

    def no_child(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"the rival check started a process: {args}")

    monkeypatch.setattr(subprocess, "run", no_child)
    monkeypatch.setattr(subprocess, "Popen", no_child)
    monkeypatch.setattr(os, "fork", no_child)
    # As a starting world does, the probe announces itself first: the check counts on its
    # own writer (which DDS does not report to it) in telling a writer the graph shows but
    # whose liveliness has not come yet (on its way: wait on) from none.
    mine = liveliness.announce(probe.node, WORLD_ALIVE)
    assert liveliness.others_alive(probe.node, WORLD_ALIVE) == ["/world_server"]
    probe.node.destroy_publisher(mine)
    assert liveliness.others_alive(probe.node, ALIVE.format(7), window=1.0) == []
    assert liveliness.live_writers(probe.node, [WORLD_ALIVE, ALIVE.format(7)], window=1.0) == {
        WORLD_ALIVE: ["/world_server"]}
