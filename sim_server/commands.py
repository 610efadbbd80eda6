"""The world's gate for wheel commands: what it accepts, and why it rejects the rest.

Pure (no ROS): the node hands every received command here; a rejected command never moves a
robot, and each rejection is counted by reason so that it can be reported and tested.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass

__all__ = ["REASONS", "CommandGate", "Verdict", "wheel_speeds_wire_size"]

REASONS = (
    "malformed",  # could not be decoded, or its size is not a WheelSpeeds' size
    "unknown_robot",  # the robot field names no robot of this world, or not this topic's
    "stale_step",  # answers a step that is already done
    "future_step",  # answers a step that has not been published
    "not_finite",  # NaN or infinite speed
    "out_of_range",  # a speed outside [-1, 1]
    "duplicate",  # a second command for the same step
)


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""
    detail: str = ""


_OK = Verdict(True)


def _align(offset: int, n: int) -> int:
    return (offset + n - 1) // n * n


def wheel_speeds_wire_size(raw: bytes) -> int | None:
    """The exact CDR size of a serialised WheelSpeeds whose frame_id is the one in `raw`.

    Layout after the 4-byte encapsulation: stamp (2 x u32), frame_id (u32 length incl. NUL +
    chars), robot u32, step u64, left f32, right f32, evaluation u64, each naturally aligned.
    None if `raw` is too short to hold the frame_id length.
    """
    if len(raw) < 16:
        return None
    little = raw[1] == 1
    (length,) = struct.unpack_from("<I" if little else ">I", raw, 12)
    offset = 12 + length
    offset = _align(offset, 4) + 4  # robot
    offset = _align(offset, 8) + 8  # step
    offset += 8  # left, right
    offset = _align(offset, 8) + 8  # evaluation
    return 4 + offset


class CommandGate:
    """Decides, for the command of one robot, whether the world may apply it."""

    def __init__(self, robots: int) -> None:
        self.robots = robots
        self.rejected: Counter[str] = Counter()
        self.accepted = 0

    def check_size(self, raw: bytes) -> Verdict:
        size = wheel_speeds_wire_size(raw)
        if size is None or size != len(raw):
            return self.reject(
                "malformed", f"{len(raw)} bytes, expected {size if size else 'at least 16'}"
            )
        return _OK

    def check(self, topic_robot: int, robot: int, step: int, expected_step: int | None,
              left: float, right: float, already: bool) -> Verdict:
        """Verdict on a decoded command received on robot `topic_robot`'s topic.

        `expected_step` is the step the world waits for (None: any step, real-time mode);
        `already` says whether a command for that step is already in.
        """
        if robot != topic_robot or not 0 <= robot < self.robots:
            return self.reject(
                "unknown_robot", f"robot {robot} on the topic of robot {topic_robot} "
                f"(this world has robots 0-{self.robots - 1})"
            )
        if expected_step is not None and step < expected_step:
            return self.reject("stale_step", f"step {step}, the world is at step {expected_step}")
        if expected_step is not None and step > expected_step:
            return self.reject("future_step", f"step {step}, the world is at step {expected_step}")
        if not (math.isfinite(left) and math.isfinite(right)):
            return self.reject("not_finite", f"left {left}, right {right}")
        if not (-1.0 <= left <= 1.0 and -1.0 <= right <= 1.0):
            return self.reject("out_of_range", f"left {left}, right {right}: expected [-1, 1]")
        if already:
            return self.reject("duplicate", f"a second command for step {step}")
        self.accepted += 1
        return _OK

    def reject(self, reason: str, detail: str) -> Verdict:
        self.rejected[reason] += 1
        return Verdict(False, reason, detail)
