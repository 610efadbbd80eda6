"""Re-scoring: every evaluation's fitness again, from the recorded scans and commands alone.

Which steps an evaluation scores comes from its first and last step (inclusive; bags of older
lab versions give them through their stamps, see `series.load_evaluations`). How is the
learner's `Scoring.rescore`: "evaluation" (PSO, Eq. 1-3, `robot_agent.core.fitness`)
scores scan k with the command answering scan k; "reward" (Q-learning) rewards the action
answering scan k with the proximities of scan k + 1, and an episode's fitness is its mean
reward. Sums run in step order, as on board, so an agent that scores
what it sends agrees to the last bits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot_agent.core.learner import learner
from swarm_common.config import ConfigError
from swarmlab.bag.errors import MissingDataError
from swarmlab.bag.reader import Bag
from swarmlab.bag.series import (
    EvaluationRecord,
    StepSeries,
    load_evaluations,
    load_scans,
    load_wheels,
)

__all__ = ["RescoreReport", "Rescored", "format_report", "rescore"]

_FLOAT32_EPS = float(np.finfo(np.float32).eps)


@dataclass(frozen=True)
class Rescored:
    record: EvaluationRecord
    fitness: float
    f_v: float
    f_i: float
    steps: int

    @property
    def difference(self) -> float:
        """The largest absolute difference of fitness, f_v, f_i against the recorded ones."""
        r = self.record
        return float(max(abs(self.fitness - r.fitness), abs(self.f_v - r.f_v),
                         abs(self.f_i - r.f_i)))


@dataclass
class RescoreReport:
    rescored: list[Rescored] = field(default_factory=list)
    # Evaluations that could not be re-scored, with the reason (missing steps).
    unscorable: list[tuple[EvaluationRecord, str]] = field(default_factory=list)

    @property
    def max_difference(self) -> float:
        return max((r.difference for r in self.rescored), default=0.0)

    def ok(self, tolerance: float) -> bool:
        return not self.unscorable and self.max_difference <= tolerance


def _sequential_mean(values: np.ndarray) -> float:
    # cumsum adds strictly left to right, like the agent's running sums (np.sum is pairwise).
    return float(np.cumsum(values)[-1] / len(values)) if len(values) else float("nan")


def _rows(series: StepSeries, index: dict[int, int], steps: range) -> np.ndarray | None:
    try:
        rows = [index[k] for k in steps]
    except KeyError:
        return None
    return series.values[rows].astype(np.float64)


def _scoring(algorithm: str) -> str:
    """How the learner `algorithm` scores (`Scoring.rescore`); "" if not installed."""
    try:
        return learner(algorithm).scoring.rescore
    except ConfigError:
        return ""


def _rescore_one(e: EvaluationRecord, scans: StepSeries, scan_index: dict[int, int],
                 wheels: StepSeries, wheel_index: dict[int, int]) -> Rescored | str:
    scoring = _scoring(e.algorithm)
    if not scoring:
        return f"the learner {e.algorithm!r} does not declare how it scores (or is not installed)"
    start, end = e.first_step, e.last_step + 1
    steps = range(start, end)
    if len(steps) != e.steps:
        return f"steps {start}-{end - 1} are {len(steps)} steps, the Evaluation says {e.steps}"
    commands = _rows(wheels, wheel_index, steps)
    if scoring == "evaluation":
        proximity = _rows(scans, scan_index, steps)
    else:  # the reward of the action answering scan k is judged on scan k + 1
        proximity = _rows(scans, scan_index, range(start + 1, end + 1))
    if commands is None or proximity is None:
        return f"scans or commands of steps {start}-{end - 1} missing from the bag"
    speed = np.abs(commands[:, 0] + commands[:, 1]) * 0.5
    i_max = proximity.max(axis=1)
    f_v, f_i = _sequential_mean(speed), _sequential_mean(i_max)
    if scoring == "evaluation":
        fitness = f_v * (1.0 - f_i)
    else:
        fitness = _sequential_mean(speed * (1.0 - i_max))
    return Rescored(e, fitness, f_v, f_i, len(steps))


def rescore(bag: Bag) -> RescoreReport:
    """Re-score every Evaluation in `bag`; needs a bag recorded with `--record all`."""
    evaluations = load_evaluations(bag)
    if not evaluations:
        raise MissingDataError(f"{bag.path} has no Evaluation messages: nothing to re-score")
    scans, wheels = load_scans(bag), load_wheels(bag)
    if not scans or not wheels:
        raise MissingDataError(
            f"{bag.path} has no proximity scans or wheel commands (recorded with --record "
            f"learning?): re-scoring needs a bag recorded with --record all")
    report = RescoreReport()
    indexes = {r: (s.by_step(), wheels[r].by_step() if r in wheels else {})
               for r, s in scans.items()}
    for e in evaluations:
        if e.robot not in scans or e.robot not in wheels:
            report.unscorable.append((e, f"no scans or commands of robot {e.robot}"))
            continue
        scan_index, wheel_index = indexes[e.robot]
        out = _rescore_one(e, scans[e.robot], scan_index, wheels[e.robot], wheel_index)
        if isinstance(out, str):
            report.unscorable.append((e, out))
        else:
            report.rescored.append(out)
    return report


def format_report(report: RescoreReport, tolerance: float, worst: int = 5) -> str:
    rows = report.rescored
    robots = sorted({r.record.robot for r in rows})
    lines = [f"re-scored {len(rows)} evaluations of robots {robots} from their recorded scans "
             f"and commands"]
    kinds = sorted({r.record.kind for r in rows})
    lines.append(f"  {'kind':<14}{'n':>6}  max |difference| (fitness, f_v, f_i)")
    for kind in kinds:
        of_kind = [r for r in rows if r.record.kind == kind]
        lines.append(f"  {kind:<14}{len(of_kind):>6}  {max(r.difference for r in of_kind):.3g}")
    bad = sorted((r for r in rows if r.difference > tolerance), key=lambda r: -r.difference)
    for r in bad[:worst]:
        e = r.record
        lines.append(f"  differs: robot {e.robot} evaluation {e.evaluation} ({e.kind}, "
                     f"iteration {e.iteration}): recorded {e.fitness!r}, re-scored "
                     f"{r.fitness!r}")
    for e, why in report.unscorable[:worst]:
        lines.append(f"  not re-scored: robot {e.robot} evaluation {e.evaluation}: {why}")
    if len(report.unscorable) > worst:
        lines.append(f"  ... and {len(report.unscorable) - worst} more not re-scored")
    if bad and report.max_difference < _FLOAT32_EPS:
        lines.append("  (differences below float32 resolution: the agent scored its float64 "
                     "commands, the bag has the float32 ones WheelSpeeds carries)")
    verdict = "OK" if report.ok(tolerance) else "MISMATCH"
    lines.append(f"max abs difference: {report.max_difference:.3g} (tolerance {tolerance:g}); "
                 f"{len(report.unscorable)} not re-scored: {verdict}")
    return "\n".join(lines)
