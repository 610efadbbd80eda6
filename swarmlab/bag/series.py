"""A bag's messages as typed records and arrays: evaluations, bests, scans, commands, poses."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarmlab.bag.reader import Bag, stamp_ns

__all__ = ["PROXIMITY", "WHEELS", "BestRecord", "EvaluationRecord", "PoseSeries", "StepSeries",
           "load_bests", "load_evaluations", "load_poses", "load_scans", "load_wheels"]

EVALUATION = "swarm_msgs/msg/Evaluation"
PARTICLE_BEST = "swarm_msgs/msg/ParticleBest"
PROXIMITY = "swarm_msgs/msg/ProximityScan"
WHEELS = "swarm_msgs/msg/WheelSpeeds"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"


def skipped_ids(ids: Iterable[int]) -> list[int]:
    """The evaluation ids below the highest of `ids` that are not in it (an agent numbers
    its evaluations 1, 2, ...; one it interrupted is not reported)."""
    got = set(ids)
    return sorted(set(range(1, max(got, default=0))) - got)


@dataclass(frozen=True)
class EvaluationRecord:
    robot: int
    algorithm: str
    kind: str
    evaluation: int
    iteration: int
    particle: int
    fitness: float
    f_v: float
    f_i: float
    steps: int
    first_step: int  # the first and last control step scored, inclusive
    last_step: int
    start_ns: int  # the stamps of those steps' scans
    end_ns: int
    stamp_ns: int
    position: tuple[float, ...]
    duration_s: float  # steps x the run's control period: the evaluation time it took


@dataclass(frozen=True)
class BestRecord:
    particle: int
    iteration: int
    fitness: float
    evaluations: int
    stamp_ns: int
    position: tuple[float, ...]


@dataclass(frozen=True)
class StepSeries:
    """One robot's per-step data, in arrival order: steps (n,), stamps (n,) ns, values (n, k)."""

    steps: np.ndarray
    stamps: np.ndarray
    values: np.ndarray
    evaluation: np.ndarray  # WheelSpeeds' evaluation ids (empty for scans)

    def by_step(self) -> dict[int, int]:
        """step -> row of its last message (the world repeats step 0 until all agents answer)."""
        return {int(s): i for i, s in enumerate(self.steps)}


@dataclass(frozen=True)
class PoseSeries:
    """Ground truth: stamps (n,) ns, x/y (n, robots) m, heading (n, robots) rad."""

    stamps: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray


# Lab versions before Evaluation carried its steps stamped start/end as step x 32 ms whatever
# the world's period (start = first step, end = last step + 1): what their steps decode with.
_LEGACY_STAMP_NS = 32_000_000


def _steps(m: Any) -> tuple[int, int]:
    if hasattr(m, "first_step"):
        return int(m.first_step), int(m.last_step)
    return (round(stamp_ns(m.start) / _LEGACY_STAMP_NS),
            round(stamp_ns(m.end) / _LEGACY_STAMP_NS) - 1)


def load_evaluations(bag: Bag) -> list[EvaluationRecord]:
    out = []
    period = bag.control_period
    for _, _, m in bag.messages(msgtypes=[EVALUATION]):
        first, last = _steps(m)
        out.append(EvaluationRecord(
            int(m.robot), str(m.algorithm), str(m.kind), int(m.evaluation), int(m.iteration),
            int(m.particle), float(m.fitness), float(m.f_v), float(m.f_i), int(m.steps),
            first, last, stamp_ns(m.start), stamp_ns(m.end), stamp_ns(m.header.stamp),
            tuple(float(v) for v in m.position), int(m.steps) * period))
    return out


def load_bests(bag: Bag) -> list[BestRecord]:
    return [BestRecord(int(m.particle), int(m.iteration), float(m.fitness), int(m.evaluations),
                       stamp_ns(m.header.stamp), tuple(float(v) for v in m.position))
            for _, _, m in bag.messages(msgtypes=[PARTICLE_BEST])]


def _series(bag: Bag, msgtype: str) -> dict[int, StepSeries]:
    rows: dict[int, list[tuple[int, int, tuple[float, ...], int]]] = defaultdict(list)
    for _, t, m in bag.messages(msgtypes=[msgtype]):
        if msgtype == PROXIMITY:
            values = tuple(np.asarray(m.proximity, dtype=np.float32).tolist())
            rows[int(m.robot)].append((int(m.step), t, values, 0))
        else:
            rows[int(m.robot)].append((int(m.step), t, (m.left, m.right), int(m.evaluation)))
    out = {}
    width = 9 if msgtype == PROXIMITY else 2
    for robot, r in sorted(rows.items()):
        out[robot] = StepSeries(
            np.array([x[0] for x in r], dtype=np.int64), np.array([x[1] for x in r], np.int64),
            np.array([x[2] for x in r], dtype=np.float32).reshape(-1, width),
            np.array([x[3] for x in r], dtype=np.int64) if msgtype == WHEELS
            else np.zeros(0, np.int64))
    return out


def load_scans(bag: Bag) -> dict[int, StepSeries]:
    """robot -> its ProximityScans: values (n, 9) float32, exactly as the agent received them."""
    return _series(bag, PROXIMITY)


def load_wheels(bag: Bag) -> dict[int, StepSeries]:
    """robot -> its WheelSpeeds: values (n, 2) = (left, right) float32, as sent."""
    return _series(bag, WHEELS)


def load_poses(bag: Bag, start_s: float | None = None, end_s: float | None = None,
               max_points: int = 20_000) -> PoseSeries:
    """Ground-truth poses in [start_s, end_s] (simulated s), thinned to at most max_points."""
    start = None if start_s is None else round(start_s * 1e9)
    end = None if end_s is None else round(end_s * 1e9) + 1
    stamps, xs, ys, hs = [], [], [], []
    for _, t, m in bag.messages(msgtypes=[POSE_ARRAY], start_ns=start, end_ns=end):
        stamps.append(t)
        xs.append([p.position.x for p in m.poses])
        ys.append([p.position.y for p in m.poses])
        hs.append([2.0 * math.atan2(p.orientation.z, p.orientation.w) for p in m.poses])
    if not stamps:
        empty = np.zeros((0, 0))
        return PoseSeries(np.zeros(0, np.int64), empty, empty, empty)
    stride = max(1, math.ceil(len(stamps) / max_points))
    keep = slice(None, None, stride)
    return PoseSeries(np.array(stamps, np.int64)[keep], np.array(xs)[keep], np.array(ys)[keep],
                      np.array(hs)[keep])
