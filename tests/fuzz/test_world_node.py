"""A real world process fed Hypothesis-made commands: it keeps stepping and counts each one.

One world (1 robot, lockstep) and a scripted agent run on a leased ROS domain; the test's
node publishes each example, the raw bytes of a WheelSpeeds (any field values; cut, padded,
overwritten, or random bytes: `test_command_gate.raw_commands`; or, half of the time, one
for robot 0 within two steps of the world's, any speeds), on /robot_0/wheels, then
waits until the world has stepped twice more. What the world must make of each message is
worked out here (rclpy decodes it the same way): refused as malformed (wrong size, does not
decode), or as unknown_robot (any robot but 0), always; stale or future, when its step is
one the world is past or cannot be at for a million steps; the rest depend on timing, or
on the transport (DDS carries whole 4-byte words: it pads a payload of any other length,
so a command cut by 1-3 bytes may arrive whole; and after an empty payload Fast DDS
delivers nothing more of that writer, so none is sent). At the end
the world's /world/status must show as many malformed and unknown_robot rejections as were
sent (at most the padded payloads more), at least as many stale and future ones, no missed
command, and the world still stepping.

Examples in the ci profile: 40 messages, one world.
"""

from __future__ import annotations

from collections import Counter

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import ProximityScan, WheelSpeeds

from sim_server.commands import wheel_speeds_wire_size
from swarm_ros.topics import QOS, QOS_LIVE
from tests.fuzz.profiles import examples, note_examples
from tests.fuzz.test_command_gate import raw_commands, wheel_speeds
from tests.ros.conftest import probe, processes, ros_env

__all__ = ["probe", "processes", "ros_env"]

pytestmark = pytest.mark.ros

SURE = ("malformed", "unknown_robot")  # counted exactly (but for padded payloads)
AT_LEAST = ("stale_step", "future_step")  # counted at least (a message of unsure fate may add)


def _fate(raw: bytes, seen_step: int) -> str:
    """What the world does with `raw` when the newest scan it published is `seen_step`.

    DDS carries a payload in whole 4-byte words (padding the last), so a payload of another
    length is not the world's to judge exactly ("transport")."""
    if len(raw) % 4:
        return "transport"
    if wheel_speeds_wire_size(raw) != len(raw):
        return "malformed"
    try:
        msg = deserialize_message(raw, WheelSpeeds)
    except Exception:
        return "malformed"
    if msg.robot != 0:
        return "unknown_robot"
    if msg.step < seen_step:  # the world waits for seen_step or a later one
        return "stale_step"
    if msg.step > seen_step + 10**6:
        return "future_step"
    return "timing"


def _counts(status: list[DiagnosticStatus]) -> dict[str, int]:
    values = {kv.key: kv.value for kv in status[-1].values} if status else {}
    return {k: int(v) for k, v in values.items() if k.startswith("rejected_") or k in (
        "step", "misses", "accepted")}


def test_world_counts_every_fuzzed_command_and_keeps_stepping(processes, probe) -> None:
    world = processes.spawn("world", ["sim_server", "--robots", "1", "--seed", "5",
                                      "--set", "extra_subscribers=1"])
    scans = probe.collect(ProximityScan, "/robot_0/proximity", QOS)
    status = probe.collect(DiagnosticStatus, "/world/status")
    processes.spawn("agent", ["robot_agent.scripted", "--robot", "0", "--left", "0.3",
                              "--right", "0.3"])
    pub = probe.publisher(WheelSpeeds, "/robot_0/wheels", QOS_LIVE)
    probe.spin_until(lambda: pub.get_subscription_count() > 0 and _counts(status).get(
        "step", 0) > 5, 60, "the world to step and hear us")
    base = _counts(status)  # the agent's own start-up rejections (repeated step 0) are in
    sent: Counter[str] = Counter()

    @settings(max_examples=examples(40))
    @given(st.data())
    def send(data: st.DataObject) -> None:
        step = scans[-1].step
        # Not an empty payload: Fast DDS delivers nothing more of the writer after one (its
        # reliable stream stalls there), which would silence this test, not the world.
        raw = data.draw(raw_commands(robots=1).filter(bool))
        if data.draw(st.booleans()):  # one for about the step the world is at
            msg = data.draw(wheel_speeds(robots=1))
            msg.robot, msg.step = 0, step + data.draw(st.integers(-2, 2))
            raw = serialize_message(msg)
        sent[_fate(raw, step)] += 1
        pub.publish(raw)
        probe.spin_until(lambda: scans[-1].step >= step + 2, 30, f"step {step + 2}")

    send()
    note_examples("test_world_node::test_world_counts_every_fuzzed_command_and_keeps_stepping",
                  sum(sent.values()))
    print(f"{sum(sent.values())} commands sent: {dict(sent)}")
    assert sum(sent.values()) == examples(40)
    assert any(sent[k] for k in SURE), sent  # the examples do exercise the gate
    last = scans[-1].step

    def delta(reason: str) -> int:
        return _counts(status).get(f"rejected_{reason}", 0) - base.get(f"rejected_{reason}", 0)

    try:
        probe.spin_until(lambda: _counts(status).get("step", 0) > last
                         and all(delta(k) >= sent[k] for k in (*SURE, *AT_LEAST)), 30,
                         f"the world's status to count {dict(sent)}")
    except AssertionError as exc:
        raise AssertionError(f"{exc}: it says {_counts(status)} ({len(status)} statuses; "
                             f"{base} before); the last scan is of step {scans[-1].step} "
                             f"(of {last} when we stopped sending); world exit code "
                             f"{world.popen.poll()}") from None
    # exactly as worked out here, but for what the transport padded (it may add to either)
    assert all(sent[k] <= delta(k) for k in SURE), _counts(status)
    assert sum(delta(k) for k in SURE) <= sum(sent[k] for k in SURE) + sent["transport"], \
        _counts(status)
    assert _counts(status)["misses"] == 0
    probe.spin_until(lambda: scans[-1].step > last + 50, 30, "the world to step on")
    assert world.popen.poll() is None
