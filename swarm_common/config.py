"""Frozen-dataclass configuration: build from mappings, refuse unknown keys and bad values.

Every component has one frozen dataclass whose defaults are the paper's values. This module
turns a mapping (YAML, ROS parameters, CLI flags) into such a dataclass and back, with errors
that name the bad key or value, what was expected, and what to do.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["ConfigError", "check_range", "from_mapping", "one_line", "to_mapping"]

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
    a value it names may hold a newline)."""

    def __init__(self, message: str) -> None:
        super().__init__(one_line(message))


def _coerce(cls_name: str, name: str, kind: Any, value: Any) -> Any:
    origin = typing.get_origin(kind)
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{cls_name}.{name} = {value!r}: expected true or false")
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{cls_name}.{name} = {value!r}: expected an integer")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{cls_name}.{name} = {value!r}: expected a number")
        try:
            return float(value)
        except OverflowError:  # an integer beyond every double (YAML reads 1e400 as inf)
            digits = int(int(value).bit_length() * math.log10(2)) + 1
            raise ConfigError(f"{cls_name}.{name} = an integer of {digits} digits: expected a "
                              f"number within +-1.8e308") from None
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{cls_name}.{name} = {value!r}: expected a string")
        return value
    if origin is typing.Literal:
        allowed = typing.get_args(kind)
        if value not in allowed:
            raise ConfigError(
                f"{cls_name}.{name} = {value!r}: expected one of {', '.join(map(repr, allowed))}"
            )
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{cls_name}.{name} = {value!r}: expected a list")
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
        raise ConfigError(f"{owner}.{name} = {value!r}: expected a value in {lb}{lo}, {hi}{hb}")
