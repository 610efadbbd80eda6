"""Comparing two runs of a learner answer by answer (part of `robot_agent.core.check`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from robot_agent.core.learner import (
    StepOutput,
)

from ._report import (
    _short,
    _why,
)

# --- comparing two runs -------------------------------------------------------------------------
Signature = tuple[tuple[str, Any], ...]


def _value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        data = repr(v.tolist()) if v.dtype.kind == "O" else v.tobytes()
        return ("array", v.dtype.str, v.shape, data)
    return (type(v).__name__, repr(v))


def _signature(out: Any, done: Any) -> Signature:
    """Everything of an answer (and `done` after it), exactly: two answers are alike if
    their signatures are equal."""
    if type(out) is not StepOutput:
        return (("output", _value(out)), ("done", _value(done)))
    items: list[tuple[str, Any]] = [("left", _value(out.left)), ("right", _value(out.right)),
                                    ("evaluation", _value(out.evaluation))]
    for name, seq in (("finished", out.finished), ("share", out.share)):
        if not isinstance(seq, list):
            items.append((name, _value(seq)))
            continue
        items.append((f"len({name})", len(seq)))
        for k, r in enumerate(seq):
            if dataclasses.is_dataclass(r) and not isinstance(r, type):
                items += [(f"{name}[{k}].{f.name}", _value(getattr(r, f.name)))
                          for f in dataclasses.fields(r)]
            else:
                items.append((f"{name}[{k}]", _value(r)))
    items.append(("done", _value(done)))
    return tuple(items)


def _shown(v: Any) -> str:
    if isinstance(v, tuple) and v and v[0] == "array":
        return f"an array {v[1]} {v[2]}"
    if isinstance(v, tuple) and len(v) == 2 and isinstance(v[1], str):
        return v[1] if len(v[1]) <= 40 else v[1][:37] + "..."  # the repr
    return _short(v, 40)


def _difference(a: Signature, b: Signature) -> str:
    for (label_a, va), (label_b, vb) in zip(a, b, strict=False):
        if label_a != label_b:
            return f"{label_a} against {label_b}"
        if va != vb:
            return f"{label_a} = {_shown(va)} against {_shown(vb)}"
    return f"{len(a)} items against {len(b)}"


class _Driver:
    """Feeds one learner its scans the way the agent node does (a `Sharing` learner that
    waits for missing bests goes on without them: robot 0 of 1 hears no one)."""

    def __init__(self, learner: Any) -> None:
        self.learner = learner
        self.sharing = all(callable(getattr(learner, m, None)) for m in (
            "owned_channels", "heard_channels", "receive_best", "missing_bests",
            "proceed_without_missing"))

    def answer(self, step: int, scan: np.ndarray) -> Any:
        if self.sharing and not self.learner.done and self.learner.missing_bests():
            self.learner.proceed_without_missing()
        return self.learner.on_scan(step, scan)


def _replay(learner: Any, scans: Callable[[int], np.ndarray], start: int,
            recorded: Sequence[Signature]) -> tuple[int, str] | None:
    """Feed `learner` the scans from step `start` on and compare its answers with
    `recorded` (those of steps start, start + 1, ...): the first step that differs and how,
    or None if every answer is alike."""
    driver = _Driver(learner)
    for k, expected in enumerate(recorded):
        step = start + k
        try:
            out = driver.answer(step, scans(step))
            got = _signature(out, learner.done)
        except Exception as exc:
            return step, f"it raised {_why(exc)}"
        if got != expected:
            return step, _difference(got, expected)
    return None
