"""The checker's report and findings, its constants and its scans (part of
`robot_agent.core.check`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_common.rng import generator

# Settings that make a run short, where a learner's settings class has them (and takes the
# value: its own checks decide): counts of its schedule.
SHORTER: dict[str, int] = {"iterations": 3, "generations": 3, "episodes": 6, "evaluations": 6,
                           "population": 4, "particles": 4, "final_evaluations": 2}
EVALUATION_STEPS = 10  # scored steps of one evaluation in the check's run
SEED = 1
ROBOT, ROBOTS = 0, 1
SENSORS = 9  # ProximityScan.proximity: float32[9]
AFTER_DONE = 3  # scans fed after `done` (it must stand still)
MIN_BOUND, MAX_BOUND = 1_000, 200_000  # the bound of a run's steps
CHECKPOINT_METHODS = ("at_safe_point", "safe_point_label", "last_reported",
                      "checkpoint_settings", "checkpoint_state", "restore_state")
_SCALARS: tuple[type, ...] = (bool, int, float, str)
_CURVES = ("mean", "shared-best")
_RESCORES = ("evaluation", "reward", "")


# --- the report -------------------------------------------------------------------------------
@dataclass
class CheckReport:
    """What `check_learner` found: violations (one line each, without the learner's name),
    notes, the checks run, and the size of the run."""

    name: str
    violations: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    checks: list[str] = field(default_factory=list)
    steps: int = 0  # steps until done (or until the run stopped)
    evaluations: int = 0  # evaluations reported
    settings: dict[str, Any] = field(default_factory=dict)  # the settings changed for the run

    @property
    def ok(self) -> bool:
        return not self.violations

    def lines(self) -> list[str]:
        """The report: "NAME: ok (...)" or one line per violation and a summary, then notes."""
        size = f"{self.steps} steps, {self.evaluations} evaluations"
        if self.ok:
            out = [f"{self.name}: ok ({size}, checks: {', '.join(self.checks)})"]
        else:
            n = len(self.violations)
            out = [f"{self.name}: {v}" for v in self.violations]
            out.append(f"{self.name}: {n} violation{'s' if n != 1 else ''} ({size})")
        return out + [f"{self.name}: note: {note}" for note in self.notes]


class _Findings:
    """Violations by kind: each kind is reported once, with its first step and a count."""

    def __init__(self) -> None:
        self._found: dict[str, list[Any]] = {}  # key -> [text, first step, count]
        self.added = 0  # violations added, repeats included

    def add(self, key: str, subject: str, expected: str, found: str,
            step: int | None = None) -> None:
        self.added += 1
        if key in self._found:
            self._found[key][2] += 1
            return
        self._found[key] = [f"{subject}: expected {expected}, found {found}", step, 1]

    def __contains__(self, key: str) -> bool:
        return key in self._found

    def __len__(self) -> int:
        return len(self._found)

    def lines(self) -> list[str]:
        out = []
        for text, step, count in self._found.values():
            where = f" at step {step}" if step is not None else ""
            more = f" (and {count - 1} more time{'s' if count > 2 else ''})" if count > 1 else ""
            out.append(f"{text}{where}{more}")
        return out


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _a(value: Any) -> str:
    """"a str 'fast'": the type and the value, short."""
    return f"a {type(value).__name__} {_short(value)}"


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def _finite(value: Any) -> bool:
    return _is_number(value) and math.isfinite(float(value))


# --- scans --------------------------------------------------------------------------------------
def random_scans(seed: int) -> Callable[[int], np.ndarray]:
    """Scan `k` of a seeded stream: nine proximities as the world sends them (float32, in
    [0, 1], `clip(1 - d / 0.10, 0, 1)` of an obstacle distance d): each sensor sees nothing
    within 10 cm (0.0) half the time, else a distance uniform in [0, 10] cm, sometimes 0
    (touching: 1.0). The same `k` gives the same scan."""
    rng = generator(seed, "check.scans")
    made: list[np.ndarray] = []

    def scan(k: int) -> np.ndarray:
        while len(made) <= k:
            seen = rng.random(SENSORS) < 0.5
            distance = np.where(rng.random(SENSORS) < 0.05, 0.0, rng.uniform(0.0, 0.1, SENSORS))
            proximity = np.where(seen, np.clip(1.0 - distance / 0.1, 0.0, 1.0), 0.0)
            made.append(proximity.astype(np.float32).astype(np.float64))
        return made[k].copy()  # a fresh array for every call: a learner may keep or change it

    return scan
