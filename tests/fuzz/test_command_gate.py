"""The world's command gate and its message handlers, with any field values and any bytes.

`sim_server.commands.CommandGate` is pure; the world node's handlers (`WorldServer._on_wheels`
for the raw CDR of a WheelSpeeds, `_on_twist` for a Twist) are called here unbound, on a
stand-in that holds only the state they touch, so no ROS node is made. Properties:

- the size check accepts every WheelSpeeds rclpy serialises (any frame_id, any field value)
  and refuses it with a byte more or less; on any bytes at all it gives a verdict, never an
  exception, and counts each refusal once as "malformed";
- the gate's verdict on any decoded command is the first of the documented reasons that
  applies (robot, step, finite, range, duplicate), with a one-line detail naming the value;
- the handlers, fed any sequence of raw messages (serialised, then cut, padded, overwritten
  or replaced by random bytes) or any Twist, never raise; a command is either applied
  (finite speeds in [-1, 1]) or rejected and counted, and nothing else changes then.

Examples per property in the ci profile: 300 (serialised sizes), 200 (any bytes, up to
10 messages each), 250 (verdicts), 120 sequences of up to 12 raw messages (wheels
handler), 300 (Twist).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
from geometry_msgs.msg import Twist
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from swarm_msgs.msg import WheelSpeeds

from sim_server.commands import REASONS, CommandGate, Verdict, wheel_speeds_wire_size
from sim_server.node import WorldServer
from sim_server.world.khepera import KHEPERA
from tests.fuzz.profiles import examples
from tests.fuzz.wire import damage

U32, U64 = 2**32 - 1, 2**64 - 1
float32s = st.floats(width=32)  # every float32: NaN, +-inf, subnormals, the extremes
frame_ids = st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=40)


@st.composite
def wheel_speeds(draw: st.DrawFn, robots: int = 4) -> WheelSpeeds:
    """A WheelSpeeds with any field values, often plausible ones (robot and step near
    what a world of `robots` robots at step 0-20 expects)."""
    msg = WheelSpeeds(
        robot=draw(st.integers(0, robots) | st.integers(0, U32)),
        step=draw(st.integers(0, 20) | st.integers(0, U64)),
        left=draw(st.floats(-1, 1, width=32) | float32s),
        right=draw(st.floats(-1, 1, width=32) | float32s),
        evaluation=draw(st.integers(0, 3) | st.integers(0, U64)))
    msg.header.frame_id = draw(frame_ids)
    msg.header.stamp.sec = draw(st.integers(-(2**31), 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, U32))
    return msg


@st.composite
def raw_commands(draw: st.DrawFn, robots: int = 4) -> bytes:
    """Bytes on a wheels topic: a serialised WheelSpeeds, as it is or damaged, or any bytes."""
    return damage(draw, serialize_message(draw(wheel_speeds(robots))),
                  ("cut", "padded", "overwritten", "random"))


def _one_line(v: Verdict) -> None:
    assert v.detail and "\n" not in v.detail, v


# --- the size check ------------------------------------------------------------------------
@settings(max_examples=examples(300))
@given(wheel_speeds(), st.integers(1, 8), st.booleans())
def test_size_check_accepts_every_serialised_command_and_nothing_else(
        msg: WheelSpeeds, extra: int, longer: bool) -> None:
    raw = serialize_message(msg)
    gate = CommandGate(4)
    assert wheel_speeds_wire_size(raw) == len(raw)
    assert gate.check_size(raw).accepted
    other = raw + b"\0" * extra if longer else raw[:max(0, len(raw) - extra)]
    verdict = gate.check_size(other)
    assert not verdict.accepted and verdict.reason == "malformed"
    _one_line(verdict)
    assert f"{len(other)} bytes" in verdict.detail
    assert gate.rejected == {"malformed": 1} and gate.accepted == 0


@settings(max_examples=examples(200))
@given(st.lists(raw_commands(), min_size=1, max_size=10))
def test_size_check_of_any_bytes_is_a_verdict(raws: list[bytes]) -> None:
    gate = CommandGate(4)
    refused = 0
    for raw in raws:
        verdict = gate.check_size(raw)
        size = wheel_speeds_wire_size(raw)
        assert verdict.accepted == (size == len(raw)), (raw, size)
        if not verdict.accepted:
            refused += 1
            assert verdict.reason == "malformed"
            _one_line(verdict)
    assert gate.rejected == ({"malformed": refused} if refused else {})


# --- the verdict on a decoded command -------------------------------------------------------
def _expected_reason(robots: int, topic_robot: int, robot: int, step: int,
                     expected: int | None, left: float, right: float, already: bool) -> str:
    """The documented order of the checks (sim_server.commands.REASONS), independently."""
    if robot != topic_robot or robot >= robots:
        return "unknown_robot"
    if expected is not None and step < expected:
        return "stale_step"
    if expected is not None and step > expected:
        return "future_step"
    if any(math.isnan(v) or math.isinf(v) for v in (left, right)):
        return "not_finite"
    if abs(left) > 1 or abs(right) > 1:
        return "out_of_range"
    return "duplicate" if already else ""


@settings(max_examples=examples(250))
@given(st.data())
def test_gate_verdict_is_the_first_documented_reason(data: st.DataObject) -> None:
    robots = data.draw(st.integers(1, 20))
    gate = CommandGate(robots)
    calls = data.draw(st.integers(1, 6))
    for _ in range(calls):
        topic_robot = data.draw(st.integers(0, robots - 1))
        robot = data.draw(st.just(topic_robot) | st.integers(0, U32))
        expected = data.draw(st.none() | st.integers(0, U64))
        step = data.draw(st.just(expected or 0) | st.integers(0, U64))
        left, right = data.draw(float32s), data.draw(float32s)
        already = data.draw(st.booleans())
        reason = _expected_reason(robots, topic_robot, robot, step, expected, left, right,
                                  already and expected is not None)
        before = gate.accepted + sum(gate.rejected.values())
        verdict = gate.check(topic_robot, robot, step, expected, left, right,
                             already and expected is not None)
        assert gate.accepted + sum(gate.rejected.values()) == before + 1
        assert verdict.reason == reason and verdict.accepted == (reason == "")
        if not verdict.accepted:
            assert reason in REASONS
            _one_line(verdict)
            named = {"unknown_robot": f"robot {robot}", "stale_step": f"step {step}",
                     "future_step": f"step {step}", "not_finite": f"left {left}",
                     "out_of_range": f"left {left}", "duplicate": f"step {step}"}[reason]
            assert named in verdict.detail, verdict


# --- the node's handlers, on a stand-in for the node -----------------------------------------
def _stand_in(robots: int, expected_step: int | None) -> Any:
    """The state `WorldServer._on_wheels` and `_on_twist` read and write, and nothing else."""
    node = SimpleNamespace(
        gate=CommandGate(robots), expected_step=expected_step,
        wheels=np.zeros((robots, 2)), received=np.zeros(robots, dtype=bool),
        lost=np.zeros(robots, dtype=bool), pending_eval=[None] * robots,
        last_command_time=np.full(robots, -math.inf), warnings=[], taken_back=[],
        accepted_at=[None] * robots, silent=np.zeros(robots, dtype=int), conflicts=[])
    node._check_conflict = lambda *args: node.conflicts.append(args)
    node._warn = lambda robot, reason, detail, topic="wheels": node.warnings.append(
        (robot, reason, detail))

    def take_back(robot: int) -> None:
        node.taken_back.append(robot)
        node.lost[robot] = False

    node._take_back = take_back
    return node


def _decoded(raw: bytes) -> WheelSpeeds | None:
    try:
        return deserialize_message(raw, WheelSpeeds)
    except Exception:
        return None


@settings(max_examples=examples(120))
@given(st.integers(1, 4), st.none() | st.integers(0, 20), st.data())
def test_wheels_handler_applies_or_counts_every_message(
        robots: int, expected_step: int | None, data: st.DataObject) -> None:
    node = _stand_in(robots, expected_step)
    node.lost[:] = data.draw(st.lists(st.booleans(), min_size=robots, max_size=robots))
    raws = data.draw(st.lists(raw_commands(robots), min_size=1, max_size=12))
    for n, raw in enumerate(raws, start=1):
        topic_robot = data.draw(st.integers(0, robots - 1))
        wheels, received = node.wheels.copy(), node.received.copy()
        was_lost = bool(node.lost[topic_robot])
        accepted_before = node.gate.accepted
        WorldServer._on_wheels(node, topic_robot, raw)  # never raises
        assert node.gate.accepted + sum(node.gate.rejected.values()) == n
        assert set(node.gate.rejected) <= set(REASONS)
        msg = _decoded(raw) if len(raw) == wheel_speeds_wire_size(raw) else None
        if node.gate.accepted > accepted_before:  # applied: exactly what it says
            assert msg is not None
            assert node.wheels[topic_robot].tolist() == [msg.left, msg.right]
            assert np.isfinite(node.wheels).all() and (np.abs(node.wheels) <= 1).all()
            assert node.received[topic_robot] and node.pending_eval[topic_robot] == \
                msg.evaluation
            if was_lost:  # a lost robot's first valid command takes it back
                assert node.taken_back[-1] == topic_robot
        else:  # rejected: counted, warned about in one line, nothing else changed
            assert (node.wheels == wheels).all() and (node.received == received).all()
            robot, reason, detail = node.warnings[-1]
            assert robot == topic_robot and reason in REASONS and "\n" not in detail
            if msg is None:
                assert reason == "malformed"
        assert len(node.warnings) == sum(node.gate.rejected.values())


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=examples(300))
@given(finite_or_not, finite_or_not, st.floats(-3, 3), st.floats(-100, 100))
def test_twist_handler_drives_within_limits_or_rejects(
        v: float, w: float, plausible_v: float, plausible_w: float) -> None:
    for linear, angular in ((v, w), (plausible_v, plausible_w), (v, plausible_w)):
        node = _stand_in(2, None)
        twist = Twist()
        twist.linear.x, twist.angular.z = linear, angular
        WorldServer._on_twist(node, 1, twist)
        if not (math.isfinite(linear) and math.isfinite(angular)):
            assert node.gate.rejected == {"not_finite": 1}
            assert (node.wheels == 0).all()
            continue
        assert not node.gate.rejected
        left, right = node.wheels[1].tolist()
        assert all(math.isfinite(x) and -1 <= x <= 1 for x in (left, right))
        # the differential-drive inverse, clipped (no overflow to NaN at the extremes)
        half = 0.5 * angular * KHEPERA.wheel_separation
        with np.errstate(over="ignore"):
            want = np.clip(np.array([linear - half, linear + half]) / KHEPERA.max_speed, -1, 1)
        assert [left, right] == want.tolist()
        assert (node.wheels[0] == 0).all()

