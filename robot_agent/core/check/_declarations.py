"""The checks of a learner's settings and of its spec's other declarations (part of
`robot_agent.core.check`)."""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping
from typing import Any

from robot_agent.core.learner import (
    EvaluationResult,
    FinalPerformance,
    LearnerSpec,
    Scoring,
)
from swarm_common.config import to_mapping
from swarm_common.params import field_specs

from ._report import (
    _CURVES,
    _RESCORES,
    _SCALARS,
    SHORTER,
    _a,
    _Findings,
    _finite,
    _is_int,
    _short,
    _why,
)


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
