"""Check a learner plug-in against the protocol, as Gymnasium's `check_env` checks an env.

`check_learner(spec)` builds the learner from its `LearnerSpec` as the agent does (its default
settings, shortened where the settings allow: `SHORTER`; an `AgentContext` of robot 0 of 1
whose `rng` is `swarm_common.rng.generator(seed, "agent.<name>", 0)`, as `robot_agent.configure`
makes it), drives it with seeded random scans of the world's shape and range (nine
proximities in [0, 1], float32 as `ProximityScan` carries them, most of them 0: nothing
within 10 cm) through a whole short run, step 0, 1, 2, ... as a world in lockstep sends them,
and reports every violation it finds, each once (with the first step and how often), one line
each naming the learner, what was expected and what was found (`CheckReport.lines`):

- the protocol: `done`, `total_evaluations`, `on_scan`; nothing raised;
- each answer: a `StepOutput` whose wheel speeds are finite numbers in [-1, 1] and whose
  evaluation id is an integer >= 0 that never goes back; `finished` a list of
  `EvaluationResult`s of the right types, finite fitness (and f_v, f_i, position), steps
  within the commands that carried its id, each id reported once, in increasing order, and
  only ids that commands carried; `share` `SharedBest`s of the channels it owns;
  whatever `output_problem` (the agent's own check) would refuse;
- the schedule: `done` within a generous bound of steps (else "never finishes"), every id
  the commands carried finished, `total_evaluations` constant and equal to the number
  reported, standing still (0, 0, no results) once done, and `done` staying true;
- determinism: a second build with the same seed, fed the same scans, answers bit for bit
  alike (unseeded randomness, e.g. `np.random.default_rng()`, fails it); numpy's global
  random state and the `random` module's are left as they were;
- checkpoints (`robot_agent.core.checkpoint`): a learner with all of the `Checkpointable`
  methods is checkpointed at a safe point mid-run (through the file format: `encode`,
  `decode`), restored into a fresh build, and fed the same scans: it must answer as the
  original did from there on; a learner with none of them gets a note (it cannot be
  resumed or restarted), one with some of them a violation;
- its settings: a frozen dataclass whose defaults build, every field of a type that becomes
  a ROS parameter with a description (`swarm_common.params.field_specs`), a default of that
  type, and no name of the agent's own settings; `settings_from` of the defaults' mapping
  (also through JSON, as a run records them) gives the defaults back;
- the rest of the spec: its name, curve, scoring, learning kinds, `channels` (an int >= 0;
  a `Sharing` learner's channels within it), `final` (a `FinalPerformance` of finite values,
  not partial, from the run's evaluations) and its batched form, if declared (it loads).

Parameter types: `swarm_ros.parameters` maps annotations to ROS parameter types, but it
imports rclpy (and this pure core may import no ROS package), so the check replicates only
its type check here: bool, int, float, str, a `Literal` of strings, a tuple of one of bool,
int, float, str (`tuple[float, ...]`): what `_parameter_type` there accepts.

`./swarm learners --check NAME...` runs it on installed learners (`swarmlab.learners`).
Pure: no ROS.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_agent.core.checkpoint import Checkpoint, capture, decode, encode, restore
from robot_agent.core.learner import (
    AgentContext,
    EvaluationResult,
    FinalPerformance,
    LearnerSpec,
    Scoring,
    StepOutput,
    best_limits,
    best_problem,
    output_problem,
)
from swarm_common.config import to_mapping
from swarm_common.params import field_specs
from swarm_common.rng import generator

__all__ = [
    "CHECKPOINT_METHODS",
    "EVALUATION_STEPS",
    "SHORTER",
    "CheckReport",
    "check_learner",
    "parameter_type_problem",
    "random_scans",
]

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


# --- settings -----------------------------------------------------------------------------------
def parameter_type_problem(hint: Any) -> str | None:
    """Why a settings field of annotation `hint` cannot be a ROS parameter (None: it can).

    The types `swarm_ros.parameters` declares (replicated: it imports rclpy): bool, int, float,
    str, a `Literal` of strings, a tuple of one of bool, int, float, str (`tuple[float, ...]`).
    """
    origin = typing.get_origin(hint)
    if any(hint is t for t in _SCALARS):
        return None
    if origin is typing.Literal:
        args = typing.get_args(hint)
        if args and all(type(a) is str for a in args):
            return None
        return f"a Literal of {', '.join(type(a).__name__ for a in args) or 'nothing'}"
    if origin is tuple:
        args = typing.get_args(hint)
        items = args[:1] if len(args) == 2 and args[1] is Ellipsis else args
        if items and all(any(a is t for t in _SCALARS) for a in items) and all(
                a is items[0] for a in items):
            return None
        return f"{_type_text(hint)} (a tuple of mixed or unsupported items)"
    return _type_text(hint)


def _type_text(hint: Any) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "")


def _default_problem(hint: Any, value: Any) -> str | None:
    """Why `value` is not a value of the parameter type `hint` (None: it is)."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return None if value in typing.get_args(hint) else f"{_short(value)}, not one of " \
            f"{', '.join(map(repr, typing.get_args(hint)))}"
    if origin is tuple:
        if not isinstance(value, tuple):
            return _a(value)
        inner = typing.get_args(hint)[0]
        bad = [v for v in value if _default_problem(inner, v) is not None]
        return f"a tuple with {_a(bad[0])}" if bad else None
    if hint is bool:
        ok = type(value) is bool
    elif hint is int:
        ok = type(value) is int
    elif hint is float:
        ok = type(value) in (float, int)
    else:
        ok = type(value) is str
    return None if ok else _a(value)


def _agent_setting_names() -> set[str]:
    """The agent's own settings (`robot_agent.settings.AgentConfig`): ROS parameters of the
    same node, and `--agent-set` keys, so a learner's setting may not reuse a name. Imported
    here, not at the top: that module imports this package's `learner`."""
    from robot_agent.settings import AgentConfig

    return {f.name for f in dataclasses.fields(AgentConfig)}


def _check_settings(spec: LearnerSpec, found: _Findings) -> Any:
    """The settings class's checks; returns its defaults (None if they do not build)."""
    cls = spec.settings
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        found.add("settings.class", "settings", "a frozen dataclass", _a(cls))
        return None
    if not cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        found.add("settings.frozen", "settings", "a frozen dataclass",
                  f"{cls.__name__}, not frozen")
    try:
        defaults = cls()
    except Exception as exc:
        found.add("settings.defaults", f"settings {cls.__name__}()",
                  "every field to have a valid default", f"it raised {_why(exc)}")
        return None
    try:
        specs = field_specs(cls)
    except Exception as exc:  # e.g. an annotation that does not resolve
        found.add("settings.specs", "settings", "annotations field_specs can read",
                  f"it raised {_why(exc)}")
        return defaults
    agent = _agent_setting_names()
    for s in specs:
        problem = parameter_type_problem(s.hint)
        if problem is not None:
            found.add(f"settings.{s.name}.type", f"setting {s.name}",
                      "a type that becomes a ROS parameter (bool, int, float, str, a Literal of "
                      "str, a tuple of one of those)", problem)
        else:
            wrong = _default_problem(s.hint, s.default)
            if wrong is not None:
                found.add(f"settings.{s.name}.default", f"setting {s.name}",
                          f"a default of its type {_type_text(s.hint)}", wrong)
        if not s.description.strip():
            found.add(f"settings.{s.name}.description", f"setting {s.name}",
                      "a description (swarm_common.config.setting(default, "
                      "\"description\"); it is the ROS parameter's)", "none")
        if s.name in agent:
            found.add(f"settings.{s.name}.agent", f"setting {s.name}",
                      "a name the agent's own settings do not use (they are parameters of "
                      "the same node)", f"{s.name!r}, an agent setting")
    mapping = to_mapping(defaults)
    for how, values in (("", lambda: mapping),
                        (" through JSON", lambda: json.loads(json.dumps(mapping)))):
        try:
            back = spec.settings_from(values())
        except Exception as exc:
            found.add(f"settings_from{how}", f"settings_from(the defaults' mapping{how})",
                      "the defaults back", f"it raised {_why(exc)}")
            continue
        if back != defaults:
            diff = [f"{k} = {_short(getattr(back, k, None))}" for k in mapping
                    if getattr(back, k, None) != getattr(defaults, k)]
            found.add(f"settings_from{how}", f"settings_from(the defaults' mapping{how})",
                      "the defaults back", ", ".join(diff) or _short(back))
    return defaults


def _shortened(spec: LearnerSpec, defaults: Any,
               overrides: Mapping[str, Any] | None) -> tuple[Any, dict[str, Any]]:
    """The run's settings: the defaults with `overrides` (None: those of `SHORTER` the
    settings have, that are smaller than their default and that the settings accept)."""
    if overrides is not None:
        return dataclasses.replace(defaults, **overrides), dict(overrides)
    names = {f.name for f in dataclasses.fields(defaults)}
    chosen: dict[str, Any] = {}
    for name, value in SHORTER.items():
        default = getattr(defaults, name, None)
        if name not in names or type(default) is not int or default <= value:
            continue
        try:
            dataclasses.replace(defaults, **chosen, **{name: value})
        except Exception:  # its settings refuse it (alone or with the others): keep the default
            continue
        chosen[name] = value
    return dataclasses.replace(defaults, **chosen), chosen


# --- the spec's other declarations ----------------------------------------------------------------
def _check_declarations(spec: LearnerSpec, found: _Findings, load_batched: bool) -> None:
    if not isinstance(spec.name, str) or not spec.name or spec.name != spec.name.strip():
        found.add("spec.name", "name", "a non-empty str without spaces around it", _a(spec.name))
    if not isinstance(spec.summary, str):
        found.add("spec.summary", "summary", "a str", _a(spec.summary))
    scoring = spec.scoring
    if not isinstance(scoring, Scoring):
        found.add("spec.scoring", "scoring", "a Scoring", _a(scoring))
        scoring = Scoring()
    if scoring.curve not in _CURVES:
        found.add("spec.scoring.curve", "scoring.curve",
                  f"one of {', '.join(map(repr, _CURVES))}", _short(scoring.curve))
    if scoring.rescore not in _RESCORES:
        found.add("spec.scoring.rescore", "scoring.rescore",
                  f"one of {', '.join(map(repr, _RESCORES))}", _short(scoring.rescore))
    if not isinstance(scoring.learning_kinds, tuple) or not all(
            isinstance(k, str) and k for k in scoring.learning_kinds):
        found.add("spec.scoring.learning_kinds", "scoring.learning_kinds",
                  "a tuple of non-empty str", _a(scoring.learning_kinds))
    if not callable(scoring.final):
        found.add("spec.scoring.final", "scoring.final", "a function", _a(scoring.final))
    for what in ("build", "channels"):
        if not callable(getattr(spec, what)):
            found.add(f"spec.{what}", what, "a function", _a(getattr(spec, what)))
    if spec.batched is not None and load_batched:
        try:
            spec.batched_form()
        except Exception as exc:
            found.add("spec.batched", "batched", "a function, or the import path of one",
                      _why(exc))


def _check_channels(spec: LearnerSpec, settings: Any, learner: Any, sharing: bool,
                    found: _Findings) -> int | None:
    try:
        channels = spec.channels(settings)
    except Exception as exc:
        found.add("channels", "channels(settings)", "an int >= 0", f"it raised {_why(exc)}")
        return None
    if not _is_int(channels) or channels < 0:
        found.add("channels", "channels(settings)", "an int >= 0", _a(channels))
        return None
    if sharing:
        try:
            owned = list(learner.owned_channels())
            heard = list(learner.heard_channels())
        except Exception as exc:
            found.add("channels.sharing", "owned_channels() and heard_channels()",
                      "lists of channels", f"they raised {_why(exc)}")
            return int(channels)
        bad = [j for j in owned + heard if not _is_int(j) or not 0 <= j < channels]
        if bad:
            found.add("channels.range", "owned_channels() and heard_channels()",
                      f"channels in [0, {channels}) (channels(settings) = {channels})",
                      ", ".join(map(_short, bad[:5])))
        both = sorted(set(owned) & set(heard), key=repr)
        if both:
            found.add("channels.both", "owned_channels() and heard_channels()",
                      "no channel both owned and heard", ", ".join(map(_short, both[:5])))
    return int(channels)


def _check_final(spec: LearnerSpec, settings: Any, evaluations: list[EvaluationResult],
                 total: Any, found: _Findings) -> None:
    """`spec.scoring.final` of a whole run's evaluations (its completeness only if the run reported
    as many as `total_evaluations` said: else that is the violation)."""
    whole = "total_evaluations.count" not in found and "total_evaluations.more" not in found
    subject = "final(the run's evaluations)"
    expected = total if _is_int(total) else len(evaluations)
    try:
        result = spec.scoring.final([evaluations], settings, [expected])
    except Exception as exc:
        found.add("final", subject, "a FinalPerformance", f"it raised {_why(exc)}")
        return
    if not isinstance(result, FinalPerformance):
        found.add("final", subject, "a FinalPerformance", _a(result))
        return
    values = result.values
    if not isinstance(values, list) or not all(_finite(v) for v in values):
        bad = values if not isinstance(values, list) else [v for v in values if not _finite(v)]
        found.add("final.values", f"{subject}.values", "a list of finite numbers", _short(bad))
    elif not values and whole:
        found.add("final.values", f"{subject}.values", "the values of a whole run", "none")
    if not _is_int(result.expected_n) or result.expected_n < 0:
        found.add("final.expected_n", f"{subject}.expected_n", "an int >= 0",
                  _a(result.expected_n))
    elif isinstance(values, list) and len(values) < result.expected_n and whole:
        found.add("final.partial", subject, f"all of the {result.expected_n} values it plans "
                  "after a whole run (not partial)", f"{len(values)}")
    if not isinstance(result.what, str) or not result.what:
        found.add("final.what", f"{subject}.what", "a non-empty str", _a(result.what))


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


# --- the run --------------------------------------------------------------------------------------
class _Run:
    """The checks of one learner's answers, step by step."""

    def __init__(self, found: _Findings, owned: set[int] | None, dimension: int | None,
                 total: int | None) -> None:
        self.found, self.owned, self.dimension, self.total = found, owned, dimension, total
        self.last_id: int | None = None  # the last command's evaluation id
        self.first_step: dict[int, int] = {}  # command id -> first step that carried it
        self.reported: list[EvaluationResult] = []
        self.reported_ids: set[int] = set()
        self.last_reported: int | None = None

    def check(self, out: Any, step: int) -> None:
        found = self.found
        before = found.added
        if type(out) is not StepOutput:
            found.add("output.type", "on_scan", "a StepOutput", _a(out), step)
            return
        for name in ("left", "right"):
            v = getattr(out, name)
            if not _is_number(v):
                found.add(f"command.{name}.type", f"command {name}",
                          "a float in [-1, 1]", _a(v), step)
            elif not math.isfinite(float(v)):
                found.add(f"command.{name}.finite", f"non-finite command {name}",
                          "a finite number in [-1, 1]", _short(v), step)
            elif not -1.0 <= float(v) <= 1.0:
                found.add(f"command.{name}.range", f"command {name}",
                          "a number in [-1, 1]", _short(v), step)
        evaluation = out.evaluation
        if not _is_int(evaluation) or evaluation < 0:
            found.add("command.evaluation", "command evaluation", "an integer >= 0",
                      _a(evaluation), step)
        else:
            evaluation = int(evaluation)
            if self.last_id is not None and evaluation < self.last_id:
                found.add("ids.commands", "command evaluation ids",
                          "ids that never go back (a new evaluation takes a larger id)",
                          f"{evaluation} after {self.last_id}", step)
            self.first_step.setdefault(evaluation, step)
            self.last_id = evaluation
        if not isinstance(out.finished, list):
            found.add("finished.type", "finished", "a list of EvaluationResult",
                      _a(out.finished), step)
        else:
            for r in out.finished:
                self._result(r, step)
        if not isinstance(out.share, list):
            found.add("share.type", "share", "a list of SharedBest", _a(out.share), step)
        else:
            for best in out.share:
                problem = best_problem(best, self.owned, self.dimension)
                if problem is not None:
                    found.add(f"share.{problem.split(' ', 1)[0]}", "share",
                              "SharedBests of the channels it owns (owned_channels()), "
                              "finite, of its dimension", problem, step)
        if found.added == before:  # the agent's own check, in case it refuses more than these
            problem = output_problem(out, self.owned, self.dimension)
            if problem is not None:
                found.add(f"agent.{problem.split(' ', 1)[0]}", "the agent's output_problem",
                          "no problem", problem, step)

    def _result(self, r: Any, step: int) -> None:
        found = self.found
        if type(r) is not EvaluationResult:
            found.add("result.type", "finished", "EvaluationResult records", _a(r), step)
            return
        if not isinstance(r.kind, str) or not r.kind:
            found.add("result.kind", "EvaluationResult kind", "a non-empty str", _a(r.kind), step)
        for name in ("iteration", "particle", "evaluation", "steps", "start_step", "end_step"):
            v = getattr(r, name)
            low = -1 if name == "particle" else 0
            if not _is_int(v) or v < low:
                found.add(f"result.{name}", f"EvaluationResult {name}",
                          f"an integer >= {low}", _a(v), step)
        for name in ("fitness", "f_v", "f_i"):
            v = getattr(r, name)
            if not _is_number(v):
                found.add(f"result.{name}.type", f"EvaluationResult {name}", "a float", _a(v),
                          step)
            elif not math.isfinite(float(v)):
                found.add(f"result.{name}.finite", f"non-finite {name} of an evaluation",
                          "a finite number", _short(v), step)
        p = r.position
        if not isinstance(p, np.ndarray) or p.ndim != 1 or p.dtype.kind not in "fiu":
            found.add("result.position", "EvaluationResult position",
                      "a 1-D array of numbers (empty if none)", _a(p), step)
        elif not np.isfinite(p).all():
            found.add("result.position.finite", "EvaluationResult position",
                      "finite numbers", "non-finite values", step)
        if not _is_int(r.evaluation):
            return
        e = int(r.evaluation)
        if e in self.reported_ids:
            found.add("ids.repeat", "reported evaluation ids", "each id reported once",
                      f"evaluation {e} reported again", step)
        elif self.last_reported is not None and e < self.last_reported:
            found.add("ids.results", "reported evaluation ids", "increasing ids",
                      f"{e} after {self.last_reported}", step)
        if e not in self.first_step:
            found.add("ids.unknown", f"evaluation {e}",
                      "the id of an evaluation the commands carried", "no command carried it",
                      step)
        elif all(_is_int(getattr(r, n)) for n in ("steps", "start_step", "end_step")):
            first = self.first_step[e]
            if not first <= r.start_step <= r.end_step <= step:
                found.add("result.span", f"evaluation {e} start_step and end_step",
                          f"{first} <= start_step <= end_step <= {step} (the steps of its "
                          f"commands, up to the step that reports it)",
                          f"{r.start_step} and {r.end_step}", step)
            elif r.steps > r.end_step - r.start_step + 1:
                found.add("result.steps", f"evaluation {e} steps",
                          f"at most end_step - start_step + 1 = "
                          f"{r.end_step - r.start_step + 1}", f"{r.steps}", step)
        self.reported_ids.add(e)
        if self.total is not None and len(self.reported) == self.total:
            found.add("total_evaluations.more", "total_evaluations",
                      f"at most {self.total} evaluations reported in a run",
                      f"evaluation {e}, number {len(self.reported) + 1}", step)
        self.last_reported = e if self.last_reported is None else max(e, self.last_reported)
        self.reported.append(r)


def _build(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int) -> Any:
    rng = generator(seed, f"agent.{spec.name}", ROBOT)
    return spec.build(AgentContext(ROBOT, ROBOTS, seed, evaluation_steps, rng), settings)


def _global_random_state() -> tuple[Any, ...]:
    state: Any = np.random.get_state()  # noqa: NPY002 - the legacy global state, to compare
    return (state[0], bytes(np.asarray(state[1]).tobytes()), *state[2:], random.getstate())


def check_learner(spec: LearnerSpec, *, seed: int = SEED,
                  evaluation_steps: int = EVALUATION_STEPS,
                  settings: Mapping[str, Any] | None = None, max_steps: int | None = None,
                  load_batched: bool = True) -> CheckReport:
    """Check the learner `spec` (see the module docstring): every violation found.

    `settings`: the settings to change for the run (None: `SHORTER`'s, where they apply);
    `max_steps`: the bound of the run (None: four times the steps its `total_evaluations`
    take, at least `MIN_BOUND`, at most `MAX_BOUND`); `load_batched`: import its batched
    form, if it names one, to see that it loads.
    """
    name = spec.name if isinstance(spec.name, str) else repr(spec.name)
    report = CheckReport(name)
    found = _Findings()
    checks = ["spec"]
    _check_declarations(spec, found, load_batched)
    defaults = _check_settings(spec, found)
    checks += ["parameters", "settings_from"]
    if defaults is not None:
        try:
            run_settings, report.settings = _shortened(spec, defaults, settings)
        except Exception as exc:
            found.add("settings.run", f"settings with {dict(settings or {})}",
                      "settings the learner takes", f"they raised {_why(exc)}")
        else:
            checks += _check_run(spec, run_settings, seed, evaluation_steps, max_steps,
                                 found, report)
    report.violations = found.lines()
    report.checks = checks
    if report.settings or defaults is not None:
        changed = ", ".join(f"{k}={v!r}" for k, v in report.settings.items())
        report.notes.insert(0, f"run with evaluation_steps={evaluation_steps}"
                               f"{', ' + changed if changed else ''} (robot {ROBOT} of "
                               f"{ROBOTS}, seed {seed})")
    return report


def _check_run(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
               max_steps: int | None, found: _Findings, report: CheckReport) -> list[str]:
    """Drive the learner through a whole run; the checks it made."""
    randomness = _global_random_state()
    try:
        learner = _build(spec, settings, seed, evaluation_steps)
    except Exception as exc:
        found.add("build", "build(context, settings)", "a learner", f"it raised {_why(exc)}")
        return []
    missing = [m for m in ("done", "total_evaluations", "on_scan") if not hasattr(learner, m)]
    if missing or not callable(getattr(learner, "on_scan", None)):
        found.add("protocol", "the learner", "done, total_evaluations and on_scan(step, "
                  "proximity) (robot_agent.core.learner.Learner)",
                  f"a {type(learner).__name__} without "
                  f"{', '.join(missing) or 'a callable on_scan'}")
        return []
    checks = ["protocol", "commands", "evaluations", "ids", "schedule", "total_evaluations",
              "stands still when done"]
    driver = _Driver(learner)
    try:
        total = learner.total_evaluations
    except Exception as exc:
        found.add("total_evaluations", "total_evaluations", "an int >= 0",
                  f"it raised {_why(exc)}")
        total = None
    if total is not None and (not _is_int(total) or total < 0):
        found.add("total_evaluations", "total_evaluations", "an int >= 0", _a(total))
        total = None
    if max_steps is None:
        expected = None if total is None else int(total) * (evaluation_steps + 2) + 10
        max_steps = MAX_BOUND if expected is None else min(MAX_BOUND, max(MIN_BOUND,
                                                                          4 * expected))
    limits = getattr(learner, "best_limits", None)
    try:
        dimension = (dict(limits()) if callable(limits)
                     else best_limits(settings)).get("dimension")
    except Exception:
        dimension = None
    owned: set[int] | None = None
    if driver.sharing:
        try:
            owned = set(learner.owned_channels())
        except Exception:
            owned = None
    run = _Run(found, owned, dimension if _is_int(dimension) else None,
               None if total is None else int(total))
    scans = random_scans(seed)
    has = [m for m in CHECKPOINT_METHODS if callable(getattr(learner, m, None))]
    full = len(has) == len(CHECKPOINT_METHODS) and hasattr(learner, "rng")
    checkpointing = full
    if has and not full:
        lack = [m for m in CHECKPOINT_METHODS if m not in has] + (
            [] if hasattr(learner, "rng") else ["rng"])
        found.add("checkpoint.methods", "checkpoint",
                  "all of the Checkpointable methods and rng (robot_agent.core.checkpoint), "
                  "or none", f"{', '.join(has)} but not {', '.join(lack)}")
    elif not has:
        report.notes.append("no checkpoint support (none of the Checkpointable methods of "
                            "robot_agent.core.checkpoint): --resume and --max-restarts "
                            "cannot restart it")
    threshold = max(1, int(total) // 3) if total else 1
    early: tuple[int, Checkpoint] | None = None  # (step, checkpoint) after the first result
    middle: tuple[int, Checkpoint] | None = None  # after a third of the results
    safe_seen = False
    recorded: list[Signature] = []
    step, done_at, after_done, failed = 0, None, 0, False
    while step < max_steps:
        try:
            out = driver.answer(step, scans(step))
            done = learner.done
        except Exception as exc:
            found.add("raised", "on_scan", "no exception", f"it raised {_why(exc)} (the agent "
                      "would stop; so does the check)", step)
            failed = True
            break
        recorded.append(_signature(out, done))
        if done_at is None:
            run.check(out, step)
        elif type(out) is not StepOutput or out.left != 0 or out.right != 0 or (
                out.finished != [] or out.share != [] or out.evaluation != run.last_id):
            found.add("after_done", "after done", "standing still: (0.0, 0.0), the last "
                      "id, nothing finished or shared", _short(out), step)
        if not isinstance(done, (bool, np.bool_)):
            found.add("done.type", "done", "a bool", _a(done), step)
        if done_at is not None and not done:
            found.add("done.back", "done", "to stay true once true", "false again", step)
        try:
            now = learner.total_evaluations
        except Exception as exc:
            now = f"raised {_why(exc)}"
        if total is not None and now != total:
            found.add("total_evaluations.change", "total_evaluations",
                      f"the same all run ({total} at the start)", _short(now), step)
        if checkpointing and done_at is None and middle is None:
            try:
                safe = learner.at_safe_point()
            except Exception as exc:
                found.add("checkpoint.safe", "at_safe_point()", "a bool",
                          f"it raised {_why(exc)}", step)
                checkpointing = False
                safe = False
            if not isinstance(safe, (bool, np.bool_)):
                found.add("checkpoint.safe", "at_safe_point()", "a bool", _a(safe), step)
                checkpointing = False
            elif safe and not done:
                safe_seen = True
                n = len(run.reported)
                if n >= 1 and (early is None or n >= threshold):
                    taken = _take_checkpoint(learner, run, step, found)
                    if taken is None:
                        checkpointing = False
                    elif n >= threshold:
                        middle = (step, taken)
                    else:
                        early = (step, taken)
        step += 1
        if done_at is not None:
            after_done += 1
            if after_done >= AFTER_DONE:
                break
        elif done:
            done_at = step
    report.steps = done_at if done_at is not None else step
    report.evaluations = len(run.reported)
    if not failed and done_at is None:
        found.add("never_done", "done", f"true within {max_steps} steps (total_evaluations "
                  f"{total} of {evaluation_steps} scored steps each, and their settling steps)",
                  "still false (never finishes)")
    if not failed:
        unfinished = sorted(e for e in run.first_step
                            if e != 0 and e not in run.reported_ids
                            and (done_at is not None or e != run.last_id))
        if unfinished:
            more = f" (and {len(unfinished) - 5} more)" if len(unfinished) > 5 else ""
            found.add("never_finished", f"evaluation{'s' if len(unfinished) > 1 else ''} "
                      f"{', '.join(map(str, unfinished[:5]))}{more}",
                      "an EvaluationResult for every id the commands carried",
                      "none by the end of the run (never finished)")
    if done_at is not None and total is not None and len(run.reported) < total:
        found.add("total_evaluations.count", "total_evaluations",
                  f"the number of evaluations reported in the whole run ({len(run.reported)})",
                  f"{total}")
    if _global_random_state() != randomness:
        found.add("randomness.global", "randomness", "only context.rng (numpy's global random "
                  "state and the random module's untouched)", "the global state changed")
    checks += ["determinism", "randomness"]
    _check_determinism(spec, settings, seed, evaluation_steps, scans, recorded, found)
    if full:
        chosen = middle or early
        if chosen is not None:
            checks.append("checkpoint round trip")
            at, checkpoint = chosen
            _check_restore(spec, settings, seed, evaluation_steps, scans, recorded, at,
                           checkpoint, found)
        elif "checkpoint.safe" not in found and "checkpoint.take" not in found:
            if safe_seen:
                report.notes.append("checkpoint round trip not tested: at_safe_point() was "
                                    "true only before the first evaluation was reported")
            elif done_at is not None:
                found.add("checkpoint.never_safe", "at_safe_point()",
                          "true at some step of a whole run (else it is never checkpointed)",
                          "never true")
    checks += ["final", "channels"]
    if done_at is not None:
        _check_final(spec, settings, run.reported, total, found)
    _check_channels(spec, settings, learner, driver.sharing, found)
    kinds = {r.kind for r in run.reported}
    learning = getattr(spec.scoring, "learning_kinds", ())
    unseen = [k for k in learning if k not in kinds] if isinstance(learning, tuple) else []
    if unseen and done_at is not None:
        report.notes.append(f"learning kind(s) {', '.join(unseen)} (scoring.learning_kinds) "
                            f"were never reported in this run")
    if spec.batched is not None:
        checks.append("batched form")
    return checks


def _take_checkpoint(learner: Any, run: _Run, step: int,
                     found: _Findings) -> Checkpoint | None:
    """The learner's checkpoint now, through the file format (None: it failed, said)."""
    try:
        checkpoint = decode(encode(capture(learner)), "<check>")
    except Exception as exc:
        found.add("checkpoint.take", "checkpoint at a safe point",
                  "capture, encode and decode to work", f"they raised {_why(exc)}", step)
        return None
    if run.last_reported is not None and checkpoint.reported != run.last_reported:
        found.add("checkpoint.reported", "last_reported() at a safe point",
                  f"the id of the last evaluation reported ({run.last_reported})",
                  _short(checkpoint.reported), step)
    return checkpoint


def _check_determinism(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
                       scans: Callable[[int], np.ndarray], recorded: Sequence[Signature],
                       found: _Findings) -> None:
    try:
        twin = _build(spec, settings, seed, evaluation_steps)
    except Exception as exc:
        found.add("determinism", "determinism", "a second build with the same seed",
                  f"it raised {_why(exc)}")
        return
    differs = _replay(twin, scans, 0, recorded)
    if differs is not None:
        step, how = differs
        found.add("determinism", "determinism", "a second build with the same seed and scans "
                  "to answer alike (randomness only from context.rng)",
                  f"{how} (the second build against the first)", step)


def _check_restore(spec: LearnerSpec, settings: Any, seed: int, evaluation_steps: int,
                   scans: Callable[[int], np.ndarray], recorded: Sequence[Signature],
                   at: int, checkpoint: Checkpoint, found: _Findings) -> None:
    try:
        fresh = _build(spec, settings, seed, evaluation_steps)
        restore(fresh, checkpoint)
    except Exception as exc:
        found.add("checkpoint.restore", "checkpoint", "its restore into a fresh build to work",
                  f"it raised {_why(exc)}", at)
        return
    differs = _replay(fresh, scans, at + 1, recorded[at + 1:])
    if differs is not None:
        step, how = differs
        found.add("checkpoint.round_trip", f"checkpoint of step {at}",
                  "a restored learner to answer as the original (a round trip)",
                  f"{how} (restored against original)", step)
