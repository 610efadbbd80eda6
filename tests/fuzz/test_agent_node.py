"""A real PSO agent process fed Hypothesis-made scans and personal bests: it keeps answering.

The test's node plays the world for robot 0 of two (it publishes the scans and takes the
commands) and the owner of particle 1 (robot 1). Between two valid scans it publishes one
fuzzed message on each topic the agent subscribes to: on /robot_0/proximity a scan that
must not be answered (bytes that do not decode, or proximities outside [0, 1], NaN, inf),
on /pso/particle_1/best any bytes (a ParticleBest of any field values, damaged, or random).
Every valid scan must be answered with a command for its step, in range; the agent must not
die, must not log a traceback, and its checkpoint (taken at each iteration boundary, with the
bests it heard) must load.

Examples in the ci profile: 30 rounds, one agent.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import ParticleBest, ProximityScan, WheelSpeeds

from robot_agent.core.checkpoint import load_checkpoint
from swarm_ros.topics import QOS, QOS_LIVE, particle_topic, proximity_topic, wheels_topic
from tests.fuzz.profiles import examples, note_examples
from tests.fuzz.wire import damage
from tests.ros.conftest import probe, processes, ros_env

__all__ = ["probe", "processes", "ros_env"]

pytestmark = pytest.mark.ros

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _scan(step: int, proximity: list[float]) -> ProximityScan:
    msg = ProximityScan(robot=0, step=step, proximity=proximity)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(step * 32_000_000, 10**9)
    msg.header.frame_id = "robot_0"
    return msg


def _unanswerable(raw: bytes) -> bool:
    """A scan the agent must refuse: it does not decode, or a proximity is not in [0, 1]."""
    try:
        msg = deserialize_message(raw, ProximityScan)
    except Exception:
        return True
    return not all(0.0 <= p <= 1.0 for p in msg.proximity)


@st.composite
def bad_scans(draw: st.DrawFn, step: int) -> bytes:
    values = draw(st.lists(st.floats(0.0, 1.0, width=32), min_size=9, max_size=9))
    at = draw(st.integers(0, 8))
    values[at] = draw(st.sampled_from([math.nan, math.inf, -math.inf, -0.5, 1.5, 1e30]))
    raw = serialize_message(_scan(step + draw(st.integers(-3, 3)), values))
    return damage(draw, raw, ("cut", "random"))


@st.composite
def any_bests(draw: st.DrawFn) -> bytes:
    msg = ParticleBest(particle=draw(st.just(1) | st.integers(0, 2**32 - 1)),
                       iteration=draw(st.integers(0, 2**32 - 1)),
                       position=draw(st.lists(FLOATS, min_size=20, max_size=20)
                                     | st.lists(FLOATS, max_size=25)),
                       fitness=draw(FLOATS), evaluations=draw(st.integers(0, 2**32 - 1)))
    raw = serialize_message(msg)
    return damage(draw, raw, ("cut", "padded", "overwritten", "big", "random"))


def test_agent_answers_every_valid_scan_among_fuzzed_scans_and_bests(
        processes, probe, tmp_path) -> None:
    checkpoints = tmp_path / "checkpoints"
    agent = processes.spawn("agent", [
        "robot_agent", "--robot", "0", "--robots", "2", "--algorithm", "pso", "--particles",
        "2", "--iterations", "30", "--seed", "4", "--set", "evaluation_steps=5",
        "--set", "neighbour_timeout=0.2", "--checkpoint-dir", str(checkpoints)])
    commands: dict[int, WheelSpeeds] = {}
    probe.node.create_subscription(WheelSpeeds, wheels_topic(0),
                                   lambda m: commands.__setitem__(m.step, m), QOS_LIVE)
    scans = probe.publisher(ProximityScan, proximity_topic(0), QOS_LIVE)
    bests = probe.publisher(ParticleBest, particle_topic(1), QOS)
    probe.spin_until(lambda: scans.get_subscription_count() > 0
                     and bests.get_subscription_count() > 0, 90, "the agent to subscribe")
    state = {"step": 0}

    def valid(step: int) -> None:
        """Publish scan `step` until the agent answers it (discovery is not delivery)."""
        def answered() -> bool:
            if step not in commands:
                scans.publish(_scan(step, [0.05 * (step % 7)] * 9))
            return step in commands
        probe.spin_until(answered, 30, f"the agent's command for step {step}")

    valid(0)

    @settings(max_examples=examples(30))
    @given(st.data())
    def round_(data: st.DataObject) -> None:
        step = state["step"] + 1
        scan = data.draw(bad_scans(step).filter(_unanswerable))
        scans.publish(scan)
        bests.publish(data.draw(any_bests()).ljust(4, b"\0"))  # never empty: see wire.py
        valid(step)
        state["step"] = step

    round_()
    note_examples("test_agent_node::test_agent_answers_every_valid_scan_among_fuzzed_scans_"
                  "and_bests", state["step"])
    assert state["step"] == examples(30)
    for step in range(state["step"] + 1):
        cmd = commands[step]
        assert -1.0 <= cmd.left <= 1.0 and -1.0 <= cmd.right <= 1.0, (step, cmd)
    assert agent.popen.poll() is None
    log = agent.log_path.read_text(errors="replace")
    assert "Traceback" not in log, log[-3000:]
    assert "rejected" in log  # the refused scans (and bests) are said, rate-limited
    saved = checkpoints / "robot_0.npz"
    assert saved.is_file(), "no checkpoint after an iteration's boundary"
    assert load_checkpoint(saved).label["iteration"] >= 1
