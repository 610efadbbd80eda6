"""Checks at the agent's boundaries: what a learner returns and what a robot shares, each
value checked before it is sent or fed to a learner (pure; the node, the monitor and the
checker use them).

Part of the learner API; import it from `robot_agent.core.learner`.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

import numpy as np

from ._protocol import EvaluationResult, SharedBest, StepOutput

__all__ = ["LearnerFailed", "best_limits", "best_problem", "output_problem"]


class LearnerFailed(Exception):
    """The learner returned what cannot be sent, or raised: the agent stops (exit code 4)."""


_EXPECT_SPEED = "expected a finite number in [-1, 1]"
_MAX_ID = 2**63 - 1


def _int_problem(name: str, value: Any, low: int = 0, high: int = _MAX_ID) -> str | None:
    if type(value) is int or (isinstance(value, (int, np.integer))
                              and not isinstance(value, (bool, np.bool_))):
        if low <= value <= high:
            return None
    return f"{name} = {value!r} (expected an integer in [{low}, {high}])"


def _finite(value: Any) -> bool:
    if type(value) is float:
        return math.isfinite(value)
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)) and math.isfinite(float(value)))


def _position_problem(name: str, position: Any, dimension: int | None) -> str | None:
    if not isinstance(position, np.ndarray) or position.ndim != 1 or (
            position.dtype.kind not in "fiu"):
        shape = getattr(position, "shape", None)
        return (f"{name} = a {type(position).__name__}"
                f"{f' of shape {shape}' if shape is not None else ''} (expected a 1-D array "
                f"of numbers)")
    if dimension is not None and len(position) != dimension:
        return f"{name} of {len(position)} values (expected {dimension})"
    if not np.isfinite(position).all():
        return f"{name} with non-finite values (expected finite numbers)"
    return None


def output_problem(out: Any, owned: Collection[int] | None = None,
                   dimension: int | None = None) -> str | None:
    """What is wrong with a learner's answer to a scan ("field = value (expected ...)"), or
    None if it can be sent: a `StepOutput` whose `left`, `right` are finite numbers in
    [-1, 1] (a number that is not a Python float, e.g. numpy's, is replaced by its float in
    `out`), `evaluation` an integer >= 0, `finished` `EvaluationResult`s with integer ids
    and steps and finite scores, `share` `SharedBest`s of the channels in `owned` (if
    given) with `dimension` values (if given). Cheap for the usual answer (two floats, no
    results): it runs every step."""
    if type(out) is not StepOutput:
        return f"a {type(out).__name__} {_short(out)} (expected a StepOutput)"
    left, right = out.left, out.right
    if not (type(left) is float and -1.0 <= left <= 1.0):  # NaN fails the comparison
        if not (_finite(left) and -1.0 <= float(left) <= 1.0):
            return f"left = {_short(left)} ({_EXPECT_SPEED})"
        out.left = float(left)
    if not (type(right) is float and -1.0 <= right <= 1.0):
        if not (_finite(right) and -1.0 <= float(right) <= 1.0):
            return f"right = {_short(right)} ({_EXPECT_SPEED})"
        out.right = float(right)
    if not (type(out.evaluation) is int and 0 <= out.evaluation <= _MAX_ID):
        problem = _int_problem("evaluation", out.evaluation)
        if problem:
            return problem
        out.evaluation = int(out.evaluation)
    if out.finished:
        if not isinstance(out.finished, list):
            return f"finished = a {type(out.finished).__name__} (expected a list)"
        for k, r in enumerate(out.finished):
            problem = _result_problem(r)
            if problem:
                return f"finished[{k}].{problem}" if not problem.startswith("a ") else \
                    f"finished[{k}] = {problem}"
    if out.share:
        if not isinstance(out.share, list):
            return f"share = a {type(out.share).__name__} (expected a list)"
        for k, best in enumerate(out.share):
            problem = best_problem(best, owned, dimension)
            if problem:
                return f"share[{k}] = {problem}" if problem.startswith("a ") else \
                    f"share[{k}].{problem}"
    return None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _result_problem(r: Any) -> str | None:
    if type(r) is not EvaluationResult:
        return f"a {type(r).__name__} {_short(r)} (expected an EvaluationResult)"
    if not isinstance(r.kind, str) or not r.kind:
        return f"kind = {_short(r.kind)} (expected a non-empty str)"
    for name in ("iteration", "particle", "evaluation", "steps", "start_step", "end_step"):
        problem = _int_problem(name, getattr(r, name), -1 if name == "particle" else 0)
        if problem:
            return problem
    for name in ("fitness", "f_v", "f_i"):
        if not _finite(getattr(r, name)):
            return f"{name} = {_short(getattr(r, name))} (expected a finite number)"
    return _position_problem("position", r.position, None)


def best_limits(settings: Any) -> dict[str, Any]:
    """The bounds of a shared best under a learner's `settings` (`best_problem`'s
    keywords), from the fields it has: `dimensions`; `iterations` (the last is
    iterations - 1) and `reevaluations` (a personal best averages at most
    iterations * (1 + reevaluations) evaluations)."""
    iterations = getattr(settings, "iterations", None)
    reevaluations = getattr(settings, "reevaluations", None)
    if not isinstance(iterations, int):
        return {"dimension": getattr(settings, "dimensions", None)}
    return {"dimension": getattr(settings, "dimensions", None), "iterations": iterations - 1,
            "evaluations": iterations * (1 + reevaluations)
            if isinstance(reevaluations, int) else None}


def best_problem(best: Any, channels: Collection[int] | None = None,
                 dimension: int | None = None, iterations: int | None = None,
                 evaluations: int | None = None) -> str | None:
    """What is wrong with a shared best ("field = value (expected ...)"), or None: a
    `SharedBest` of a channel in `channels` (if given), a finite position of `dimension`
    values (if given), a finite fitness, an iteration in [0, `iterations`] and an evaluation
    count in [0, `evaluations`] (if given; unbounded but sane otherwise). The node checks
    every best it hears and every best its learner shares with it, the learner's
    `receive_best` and the run's monitor too."""
    if type(best) is not SharedBest:
        return f"a {type(best).__name__} {_short(best)} (expected a SharedBest)"
    problem = _int_problem("particle", best.particle, 0, 2**32 - 1)
    if problem:
        return problem
    if channels is not None and best.particle not in channels:
        return f"particle = {best.particle} (expected one of the channels {sorted(channels)})"
    problem = (_int_problem("iteration", best.iteration, 0,
                            2**32 - 1 if iterations is None else iterations)
               or _int_problem("evaluations", best.evaluations, 0,
                               2**32 - 1 if evaluations is None else evaluations))
    if problem:
        return problem
    if not _finite(best.fitness):
        return f"fitness = {_short(best.fitness)} (expected a finite number)"
    return _position_problem("position", best.position, dimension)
