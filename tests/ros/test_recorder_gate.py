"""The recorder reads the world's scans only once it sees every agent's publishers.

The world starts stepping when its scan topics have all their readers, the recorder's
included; so this ordering is what guarantees that a recorded bag holds every command from
step 0 (a short run can be over before a late discovery would catch up).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from swarm_msgs.msg import Evaluation, WheelSpeeds

from swarm_ros.topics import QOS, evaluation_topic, proximity_topic, wheels_topic

pytestmark = pytest.mark.ros


def test_scan_subscription_waits_for_the_agents(processes, probe, tmp_path: Path) -> None:
    processes.spawn("recorder", ["swarmlab.recorder", "--bag", str(tmp_path / "bag"),
                                 "--robots", "1", "--record", "all"])
    node = probe.node
    # /clock is the last topic subscribed to before the gate: once it shows, the recorder is up.
    probe.spin_until(lambda: node.count_subscribers("/clock") > 0, 60, "the recorder")
    probe.spin_until(lambda: node.count_subscribers(wheels_topic(0)) > 0, 10, "its readers")
    assert node.count_subscribers(proximity_topic(0)) == 0  # no agent yet: the gate is shut
    keep = [probe.publisher(WheelSpeeds, wheels_topic(0), QOS),
            probe.publisher(Evaluation, evaluation_topic(0), QOS)]
    probe.spin_until(lambda: node.count_subscribers(proximity_topic(0)) > 0, 30,
                     "the scan subscription once the agent's publishers exist")
    assert len(keep) == 2
