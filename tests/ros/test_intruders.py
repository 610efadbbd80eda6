"""A foreign participant on a robot's command topic: the bag records what the world applied,
and a publisher with default QoS (`ros2 topic pub`) matches every reader there.

A recorded `./swarm run` on a domain handed to it, and an intruder in this test (a probe node
on the same domain) that answers each of robot 1's scans: with well-formed commands that
differ from the agent's, the world applies whichever came first, reports the intruder and
the conflicts, and `bag rescore` fails the bag (the robots did not do what the agents sent);
with invalid commands only, every one is refused and the run's numbers are the baseline's.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from swarm_ros.topics import QOS_LIVE, STATUS, proximity_topic, wheels_topic
from swarmlab import toolchain
from swarmlab.procs import DomainLease
from tests.ros.probe import Probe
from tests.ros.test_restarts import swarm_run

pytestmark = pytest.mark.ros

RUN = ["--algorithm", "pso", "--robots", "2", "--particles", "4", "--iterations", "2",
       "--evaluation-steps", "30", "--final-evaluations", "2", "--seed", "11"]
# What `ros2 topic pub` offers: reliable, volatile.
FOREIGN = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)


def _numbers(result: dict[str, Any]) -> dict[str, Any]:
    return {"iterations": result["iterations"], "final": result["final"],
            "best": result["best_position"]}


def _run(out: Path, answer: Callable[[ProximityScan], WheelSpeeds] | None,
         rival: bool = False) -> dict[str, Any]:
    """A recorded run; with `answer`, an intruder sends answer(scan) for each of robot 1's;
    with `rival`, a node named like the world joins too."""
    with DomainLease() as lease:
        lease.share()
        args = [*RUN, "--domain", str(lease.domain), "--discovery", "localhost"]
        if answer is not None:
            # The world steps once the intruder reads every scan topic too, as the recorder
            # does: the run is a few seconds, which a loaded machine's discovery once outlasted.
            args += ["--world-set", "extra_subscribers=2"]
        probe = Probe(lease.domain)
        try:
            if rival:  # a node, not a world: it publishes no /clock
                probe.executor.add_node(rclpy.create_node("world_server",
                                                          context=probe.context))
            if answer is not None:
                pub = probe.publisher(WheelSpeeds, wheels_topic(1), FOREIGN)
                probe.node.create_subscription(ProximityScan, proximity_topic(1),
                                               lambda scan: pub.publish(answer(scan)), QOS_LIVE)
                # Counted by the world, never taken: a node of its own, not spun (the
                # probe's executor takes one message a turn, and the intruder must keep up).
                reader = rclpy.create_node("intruder_reader", context=probe.context)
                reader.create_subscription(ProximityScan, proximity_topic(0),
                                           lambda _m: None, QOS_LIVE)
            with swarm_run(out, args) as runner:
                probe.spin_until(lambda: runner.poll() is not None, 240, "the run to end")
                _, err = runner.communicate()
        finally:
            probe.close()
    assert runner.returncode == 0, err.decode(errors="replace")
    return json.loads((out / "result.json").read_text())


def _rescore(bag: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(toolchain.venv_dir() / "bin" / "python"), "-m", "swarmlab", "bag",
                           "rescore", str(bag)], env=toolchain.environment(),
                          capture_output=True, text=True, timeout=120)


def test_an_intruder_is_recorded_and_its_commands_fail_the_bag(tmp_path: Path) -> None:
    baseline = _run(tmp_path / "baseline", None)
    assert baseline["intruders"] == [] and "conflict" not in baseline["incidents"]
    clean = _rescore(tmp_path / "baseline" / "bag")
    assert clean.returncode == 0, clean.stdout + clean.stderr
    assert "0 differ" in clean.stdout

    # Only invalid commands: each refused where it arrives; the numbers are the baseline's.
    invalid = _run(tmp_path / "invalid", lambda scan: WheelSpeeds(
        robot=1, step=scan.step, left=math.nan, right=0.0, evaluation=1))
    assert _numbers(invalid) == _numbers(baseline)
    assert invalid["incidents"].get("rejected_not_finite", 0) > 0
    assert invalid["intruders"] == ["/test_probe"]

    # Well-formed commands that differ from the agent's.
    taken = _run(tmp_path / "taken", lambda scan: WheelSpeeds(
        robot=1, step=scan.step, left=0.125, right=-0.125, evaluation=1), rival=True)
    assert taken["intruders"] == ["/test_probe", "/world_server"]
    assert taken["incidents"].get("world_rival", 0) >= 1
    assert taken["incidents"].get("conflict", 0) > 0
    report = _rescore(tmp_path / "taken" / "bag")
    assert report.returncode == 1, report.stdout + report.stderr
    assert "the robots did not do what the agents sent" in report.stdout
    assert "applied (0.125, -0.125)" in report.stdout


def test_a_default_qos_publisher_matches_every_reader_of_a_command_topic(processes,
                                                                        probe: Probe) -> None:
    # `ros2 topic pub /robot_0/wheels ...` offers no liveliness lease (the default: infinite).
    # Every reader the world has on the topic must match it: none is told "incompatible QoS
    # ... LIVELINESS" (the world watches its agents' liveliness on /robot_<i>/alive instead).
    incompatible: list[Any] = []
    pub = probe.node.create_publisher(
        WheelSpeeds, wheels_topic(0), FOREIGN,
        event_callbacks=PublisherEventCallbacks(incompatible_qos=incompatible.append))
    status = probe.collect(DiagnosticStatus, STATUS)
    processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "1"])
    processes.spawn("agent_0", ["robot_agent.scripted", "--robot", "0"])

    def world_readers() -> list[Any]:
        return [i for i in probe.node.get_subscriptions_info_by_topic(wheels_topic(0))
                if i.node_name == "world_server"]

    def settled() -> bool:  # stepping: its readers made long since, all of them discovered
        return bool(incompatible) or (len(status) > 2 and bool(world_readers())
                                      and pub.get_subscription_count() == len(world_readers()))

    probe.spin_until(settled, 60, "the world stepping, its command readers matched")
    assert not incompatible, [(e.total_count, e.last_policy_kind) for e in incompatible]
    leases = [i.qos_profile.liveliness_lease_duration.nanoseconds for i in world_readers()]
    assert min(leases) > 10**12, leases  # the default, infinite: any publisher is compatible
