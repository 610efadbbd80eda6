"""The lockstep client's scan gate (`swarm_ros.lockstep.ScanGate`): what a robot's client does
with each scan that arrives, before any learner or environment sees it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from swarm_msgs.msg import ProximityScan

from swarm_ros.cdr import ScanWriter
from swarm_ros.lockstep import Scan, ScanGate


def _scan(step: int, proximity: list[float] | None = None, robot: int = 1) -> bytes:
    msg = ProximityScan(robot=robot, step=step)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 500 + step
    msg.header.frame_id = f"robot_{robot}"
    msg.proximity = np.asarray(proximity if proximity is not None else [0.25] * 9,
                               dtype=np.float32)
    return serialize_message(msg)


def test_new_scans_pass_with_their_stamp_and_proximities() -> None:
    gate = ScanGate(1)
    values = [0.0, 0.125, 0.25, 0.5, 1.0, 0.75, 0.375, 0.0625, 0.5]
    kind, scan = gate.sort(_scan(0, values))
    assert kind == "new" and scan == Scan(0, (3, 500), tuple(values))
    # The world's own writer and rclpy's serialisation read alike.
    raw = ScanWriter(1, "robot_1").pack(3, 501, 1, np.asarray(values))
    assert gate.sort(raw) == ("new", Scan(1, (3, 501), tuple(values)))
    assert gate.newest == 1 and gate.rejected == 0


def test_a_repeat_of_an_answered_step_is_answered_again_and_old_ones_are_not_new() -> None:
    gate = ScanGate(1)
    assert gate.sort(_scan(0))[0] == "new"
    assert gate.sort(_scan(0))[0] == "old"  # the world repeats step 0 before we answered
    gate.answered = 0
    assert gate.sort(_scan(0)) == ("repeat", None)  # it did not hear the answer: again
    assert gate.sort(_scan(2))[0] == "new"  # a step skipped: the newest is what counts
    assert gate.sort(_scan(1))[0] == "old"  # late and overtaken
    gate.reset()  # a new world: its step 0 is new
    assert gate.sort(_scan(0))[0] == "new"


@pytest.mark.parametrize(("raw", "why"), [
    (_scan(4, [0.5] * 8 + [math.nan]), "a scan of step 4 with proximities outside [0, 1]"),
    (_scan(4, [0.5] * 8 + [1.5]), "a scan of step 4 with proximities outside [0, 1]"),
    (_scan(4, [-0.25] + [0.5] * 8), "a scan of step 4 with proximities outside [0, 1]"),
    (_scan(4, robot=2), "a scan of step 4 for robot 2 on robot 1's topic"),
    (b"\x00\x01\x00\x00garbage", "a malformed scan (11 bytes: "),
])
def test_a_scan_that_is_not_the_worlds_is_refused_and_counted(raw: bytes, why: str) -> None:
    gate = ScanGate(1)
    kind, text = gate.sort(raw)
    assert kind == "refused" and isinstance(text, str) and text.startswith(why), text
    assert gate.rejected == 1 and gate.newest == -1  # nothing taken from it
    assert gate.sort(_scan(4))[0] == "new"  # the world's scan of that step still counts


def test_a_scan_rclpy_must_decode_passes_the_same_checks() -> None:
    # A frame_id that is not plain ASCII: not the struct fast path, decoded by rclpy.
    msg = ProximityScan(robot=1, step=7)
    msg.header.frame_id = "röbot_1"
    msg.proximity = np.full(9, 0.5, dtype=np.float32)
    assert ScanGate(1).sort(serialize_message(msg)) == ("new", Scan(7, (0, 0), (0.5,) * 9))
    msg.proximity[3] = np.float32(np.inf)
    kind, text = ScanGate(1).sort(serialize_message(msg))
    assert kind == "refused" and "outside [0, 1]" in str(text)
