"""Frozen-dataclass configuration: build from mappings, refuse unknown keys and bad values.

Every component has one frozen dataclass whose defaults are the paper's values. This module
turns a mapping (YAML, ROS parameters, CLI flags) into such a dataclass and back, with errors
that name the bad key or value, what was expected, and what to do.

A field says what it is with `setting`: its default, a description and its range, kept in
the field's metadata, where the ROS parameters (`swarm_common.params.field_specs`), the docs
and `./swarm learners` read them; the class's `__post_init__` calls `check_ranges(self)`,
which refuses a value outside its field's range, and then checks what spans fields.

    @dataclass(frozen=True)
    class MySettings:
        sigma: float = setting(0.5, "initial step size", low=0.0, high=100.0, low_open=True)

        def __post_init__(self) -> None:
            check_ranges(self)
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["ConfigError", "Range", "check_range", "check_ranges", "from_mapping", "invalid",
           "one_line", "setting", "to_mapping"]

T = TypeVar("T")


def one_line(text: str) -> str:
    """`text` with each character that would break or hide its line on a terminal (a newline
    or other control or format character, a lone surrogate from undecodable argv bytes)
    written as its Python escape, e.g. `\\n`."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class ConfigError(ValueError):
    """A configuration key or value is not acceptable. The message is one line (`one_line`:
    a value it names may hold a newline).

    `setting` is the field the message is about (None: not one field), `problem` what is
    wrong with its value, without naming it ("expected a value in [0.0, 1.0)"); with both,
    `named` says the same of the flag that set the value."""

    def __init__(self, message: str, *, setting: str | None = None,
                 problem: str | None = None) -> None:
        super().__init__(one_line(message))
        self.setting = setting
        self.problem = None if problem is None else one_line(problem)

    def named(self, label: str) -> ConfigError:
        """The same error about `label` (what the user typed, e.g. "--robots 0" or
        "--set wheel_slip=2") instead of the setting's class and field; a message without a
        `problem` is kept whole after the label."""
        problem = str(self) if self.problem is None else self.problem
        return ConfigError(f"{label}: {problem}", setting=self.setting, problem=problem)


def invalid(owner: str, name: str, value: Any, problem: str) -> ConfigError:
    """The error "owner.name = value: problem" about the field `name`."""
    return ConfigError(f"{owner}.{name} = {value!r}: {problem}", setting=name, problem=problem)


def _coerce(cls_name: str, name: str, kind: Any, value: Any) -> Any:
    origin = typing.get_origin(kind)
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise invalid(cls_name, name, value, "expected true or false")
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise invalid(cls_name, name, value, "expected an integer")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise invalid(cls_name, name, value, "expected a number")
        try:
            return float(value)
        except OverflowError:  # an integer beyond every double (YAML reads 1e400 as inf)
            digits = int(int(value).bit_length() * math.log10(2)) + 1
            problem = "expected a number within +-1.8e308"
            raise ConfigError(f"{cls_name}.{name} = an integer of {digits} digits: {problem}",
                              setting=name, problem=f"an integer of {digits} digits: "
                                                    f"{problem}") from None
    if kind is str:
        if not isinstance(value, str):
            raise invalid(cls_name, name, value, "expected a string")
        return value
    if origin is typing.Literal:
        allowed = typing.get_args(kind)
        if value not in allowed:
            raise invalid(cls_name, name, value,
                          f"expected one of {', '.join(map(repr, allowed))}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise invalid(cls_name, name, value, "expected a list")
        inner = typing.get_args(kind)[0]
        return tuple(_coerce(cls_name, name, inner, v) for v in value)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(kind) if a is not type(None)]
        if value is None:
            return None
        return _coerce(cls_name, name, options[0], value)
    return value


def from_mapping(cls: type[T], values: Mapping[str, Any] | None = None, **overrides: Any) -> T:
    """Build the frozen dataclass `cls` from `values` (plus keyword overrides).

    Unknown keys and values of the wrong type raise `ConfigError`; range checks are the
    dataclass's own `__post_init__`.
    """
    merged: dict[str, Any] = dict(values or {})
    merged.update(overrides)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(merged) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown {cls.__name__} setting(s) {', '.join(unknown)}; "
            f"known settings: {', '.join(sorted(fields))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(cls.__name__, k, hints[k], v) for k, v in merged.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from exc


def to_mapping(config: Any) -> dict[str, Any]:
    """The plain-dict form of a configuration dataclass (tuples become lists), for YAML."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


@dataclasses.dataclass(frozen=True)
class Range:
    """The values a setting may take: `low` <= value <= `high` (< with `low_open` /
    `high_open`); a bound is a number, None (unbounded) or the name of another field of the
    same settings (e.g. ``high="alpha0"``)."""

    low: float | str | None = None
    high: float | str | None = None
    low_open: bool = False
    high_open: bool = False

    def bound(self, settings: Any, which: str) -> float | None:
        value = self.low if which == "low" else self.high
        return getattr(settings, value) if isinstance(value, str) else value

    def text(self) -> str:
        """The interval as the docs show it, e.g. "(0.0, 3600.0]" or "[0.0, alpha0]"."""
        low = "-inf" if self.low is None else f"{self.low}"
        high = "inf" if self.high is None else f"{self.high}"
        return f"{'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"


def setting(default: Any = dataclasses.MISSING, description: str = "", *,
            low: float | str | None = None, high: float | str | None = None,
            low_open: bool = False, high_open: bool = False,
            factory: Any = dataclasses.MISSING) -> Any:
    """A settings field with its `description` and range (see `Range`) in its metadata;
    `factory` instead of `default` for a mutable default."""
    metadata: dict[str, Any] = {"description": description}
    if low is not None or high is not None:
        metadata["range"] = Range(low, high, low_open, high_open)
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def check_ranges(settings: Any) -> None:
    """Raise `ConfigError` for the first field of the dataclass `settings` outside the range
    its metadata gives (`setting`)."""
    owner = type(settings).__name__
    for f in dataclasses.fields(settings):
        span = f.metadata.get("range")
        if span is not None:
            check_range(owner, f.name, getattr(settings, f.name), span.bound(settings, "low"),
                        span.bound(settings, "high"), low_open=span.low_open,
                        high_open=span.high_open)


def check_range(
    owner: str, name: str, value: float, low: float | None = None, high: float | None = None,
    *, low_open: bool = False, high_open: bool = False,
) -> None:
    """Raise `ConfigError` naming `owner.name` unless low <= value <= high (or strict)."""
    bad = False
    if low is not None:
        bad |= value <= low if low_open else value < low
    if high is not None:
        bad |= value >= high if high_open else value > high
    if bad or value != value:  # NaN fails every comparison
        lo = "-inf" if low is None else f"{low}"
        hi = "inf" if high is None else f"{high}"
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        raise invalid(owner, name, value, f"expected a value in {lb}{lo}, {hi}{hb}")
