"""What the world applied against what the agents sent: the bag's check that its commands are
what drove the robots.

The world records on /world/applied (swarm_msgs/AppliedCommands) the speeds it applied to
every robot at every step and where they came from; the agents' commands are on
/robot_<i>/wheels. A step applied from a command must have the agent's command for that step
in the bag, equal to the float32; one that differs was sent by someone else (an intruder whose
command came first) and the evaluation built on it does not describe what the robot did.
Missed and lost steps (the robot stood still) are counted, not compared.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarmlab.bag.reader import Bag
from swarmlab.bag.series import load_wheels

__all__ = ["APPLIED", "AppliedReport", "compare_applied"]

APPLIED = "swarm_msgs/msg/AppliedCommands"
_COMMAND, _MISSED, _LOST = 0, 1, 2


@dataclass
class AppliedReport:
    """`present`: the bag holds /world/applied (bags of older lab versions do not)."""

    present: bool = False
    compared: int = 0  # robot-steps applied from a command and compared with the agent's
    # (robot, step, applied (left, right), the agent's (left, right)) where they differ
    differing: list[tuple[int, int, tuple[float, float], tuple[float, float]]] = field(
        default_factory=list)
    unsent: int = 0  # robot-steps applied from a command the bag has no agent command for
    missed: int = 0  # robot-steps the robot stood still without a command
    lost: int = 0  # robot-steps the robot was lost

    @property
    def ok(self) -> bool:
        return not self.differing

    def format(self, worst: int = 5) -> str:
        if not self.present:
            return ("applied commands: not in this bag (recorded before the world recorded "
                    "them, or with --record learning): not checked")
        head = (f"applied commands: {self.compared} robot-steps compared with the agents' "
                f"commands, {len(self.differing)} differ; {self.missed} missed, {self.lost} "
                f"lost, {self.unsent} without an agent command in the bag")
        if not self.differing:
            return head
        lines = [head + ": the robots did not do what the agents sent (another participant "
                 "commanded them?)"]
        for robot, step, (al, ar), (sl, sr) in self.differing[:worst]:
            lines.append(f"  robot {robot} step {step}: applied ({al:.4g}, {ar:.4g}), its "
                         f"agent sent ({sl:.4g}, {sr:.4g})")
        return "\n".join(lines)


def compare_applied(bag: Bag) -> AppliedReport:
    report = AppliedReport()
    wheels = load_wheels(bag)
    sent = {robot: (series.by_step(), series.values) for robot, series in wheels.items()}
    for _, _, msg in bag.messages(msgtypes=[APPLIED]):
        report.present = True
        step = int(msg.step)
        left = np.asarray(msg.left, dtype=np.float32)
        right = np.asarray(msg.right, dtype=np.float32)
        for robot, source in enumerate(np.asarray(msg.source)):
            if source == _MISSED:
                report.missed += 1
                continue
            if source == _LOST:
                report.lost += 1
                continue
            index, values = sent.get(robot, ({}, None))
            row = index.get(step)
            if row is None or values is None:
                report.unsent += 1
                continue
            report.compared += 1
            applied = (float(left[robot]), float(right[robot]))
            agent = (float(values[row, 0]), float(values[row, 1]))
            if applied != agent:
                report.differing.append((robot, step, applied, agent))
    return report
