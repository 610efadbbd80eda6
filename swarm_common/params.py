"""Node settings as ROS parameters: what each setting is, and the command lines that set them.

A node's settings are split over several frozen dataclasses (e.g. the world model and the
server around it); `build_settings` hands each class the keys it owns and refuses any key
that no class owns, naming the known ones; an error about a value names what the user typed
for it (`Overrides.sources`: the `--set KEY=VALUE` or the flag). `field_specs` reads what a
ROS parameter needs to know about each field (type, default, description, range) from the
dataclass itself: its field's metadata, as `swarm_common.config.setting` writes it. A field
without a description or a range simply has none.

Parameter files are only checked here (`swarm_common.params_file`: size, depth, text, layout)
and then go to rcl (`--ros-args --params-file FILE`), which matches node names (`/**`,
`world_server`, `/ns/node`, wildcards) the way every ROS tool does.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import typing
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

import yaml

from swarm_common.config import ConfigError, Range, from_mapping, one_line
from swarm_common.params_file import load_yaml, read_params_file

__all__ = [
    "FieldSpec", "OneLineParser", "Overrides", "build_settings", "check_ros_args",
    "contradictions", "describe_table", "field_specs", "parse_overrides", "ros_arguments",
    "setting_of", "split_ros_args", "strict_int", "to_parameters_yaml", "type_name",
]


class FieldSpec(NamedTuple):
    """One setting of a configuration dataclass, as a ROS parameter sees it."""

    name: str
    owner: type
    hint: Any  # the resolved type annotation
    default: Any
    description: str  # "" when the field has neither metadata nor a comment
    low: float | None  # the closed bounds of its range (None: unbounded on that side)
    high: float | None
    interval: str  # the exact range, e.g. "(0.0, 3600.0]"; "" when there is none


class Overrides(dict[str, Any]):
    """Settings by key, and where each came from: `sources` maps a key to what the user
    typed for it ("--set wheel_slip=2", "--robots 0"), for errors that name it."""

    def __init__(self) -> None:
        super().__init__()
        self.sources: dict[str, str] = {}


def parse_overrides(items: Sequence[str], flag: str = "--set") -> Overrides:
    """`key=value` strings (the values of `flag`) to a mapping; values are parsed as YAML
    (1, 0.5, true, [1, 2]) within `load_yaml`'s limits. A key given twice with different
    values is refused: which one was meant is anyone's guess. So are an empty value (YAML
    would read it as null) and a value with spaces around it (YAML would drop them, so that
    `robots= 4` read as 4)."""
    out = Overrides()
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{flag} {_short(item)!r}: expected KEY=VALUE, e.g. "
                              f"wheel_slip=0.05")
        if not value.strip():
            raise ConfigError(f"{flag} {_short(item)}: expected a value after '=', got an "
                              f"empty value")
        if value != value.strip():
            raise ConfigError(f"{flag} {_short(item)!r}: the value {_short(value)!r} has "
                              f"spaces around it; expected it without, e.g. "
                              f"{key}={_short(value.strip())}")
        parsed = load_yaml(value, f"{flag} {_short(item)}")
        if key in out and out[key] != parsed:
            raise ConfigError(f"{flag} {key} is given twice ({_short(out[key])}, then "
                              f"{_short(parsed)}): give it once")
        out[key] = parsed
        out.sources[key] = f"{flag} {_short(item)}"
    return out


def contradictions(values: Mapping[str, Any], flags: Mapping[str, tuple[str, Any]],
                   flag: str = "--set") -> None:
    """ConfigError if a `flag KEY=VALUE` (`values`) says otherwise than the flag that sets the
    same key: `flags` maps a key to (that flag, its value; None if not given). On
    `Overrides`, a flag that is given becomes its key's source (the flag wins)."""
    for key, (name, given) in flags.items():
        if given is not None and key in values and values[key] != given:
            raise ConfigError(f"{flag} {key}={_short(values[key])} contradicts {name} "
                              f"{_short(given)}: give it once, with {name}")
    if isinstance(values, Overrides):
        values.sources.update({key: f"{name} {_short(given)}"
                               for key, (name, given) in flags.items() if given is not None})


def _short(value: Any, limit: int = 60) -> str:
    text = value if isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def build_settings(values: Mapping[str, Any], *classes: type) -> tuple[Any, ...]:
    """One instance of each dataclass in `classes`, from the keys of `values` it owns.

    An error about a setting whose source `values` knows (`Overrides.sources`) names that
    source, e.g. "--set wheel_slip=2: expected a value in [0.0, 1.0)", not the class."""
    owned = {c: {f.name for f in dataclasses.fields(c)} for c in classes}
    known = set().union(*owned.values())
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(
            f"unknown setting(s) {', '.join(unknown)}; known settings: {', '.join(sorted(known))}"
        )
    sources: Mapping[str, str] = getattr(values, "sources", {})
    out: list[Any] = []
    for c in classes:
        try:
            out.append(from_mapping(c, {k: v for k, v in values.items() if k in owned[c]}))
        except ConfigError as exc:
            setting = setting_of(exc, c.__name__, owned[c])
            if setting is None or setting not in sources:
                raise
            raise exc.named(sources[setting]) from None
    return tuple(out)


def setting_of(exc: ConfigError, owner: str, names: Collection[str]) -> str | None:
    """The setting `exc` is about: its `setting`, else the field of `names` that its message
    begins with (as "owner.name = ..." or "owner.name[3] ..."); None if neither."""
    if exc.setting is not None:
        return exc.setting
    text = str(exc)
    for name in sorted(names, key=len, reverse=True):
        head = f"{owner}.{name}"
        if text.startswith(head) and not (text[len(head):len(head) + 1].isidentifier()):
            return name
    return None


_INTEGER = re.compile(r"[+-]?[0-9]+")


def strict_int(text: str) -> int:
    """An integer written as one (ASCII digits, a sign at most): `int` also takes " 4",
    "1_000" and other scripts' digits. An argparse `type` (named "int" in its errors)."""
    if not _INTEGER.fullmatch(text):
        raise ValueError(f"invalid literal for an integer: {text!r}")
    return int(text)


strict_int.__name__ = "int"


def to_parameters_yaml(node_name: str, *configs: Any) -> str:
    """The `ros__parameters` YAML of the given configuration dataclasses."""
    params: dict[str, Any] = {}
    for c in configs:
        for f in dataclasses.fields(c):
            v = getattr(c, f.name)
            params[f.name] = list(v) if isinstance(v, tuple) else v
    return yaml.safe_dump({node_name: {"ros__parameters": params}}, sort_keys=False)


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(our arguments, ROS's `--ros-args ...` tail) of a node's command line."""
    args = list(argv)
    if "--ros-args" not in args:
        return args, []
    i = args.index("--ros-args")
    return args[:i], args[i:]


# --- command lines ----------------------------------------------------------------------------
class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (`one_line`: an argument it names may hold
    a newline): the problem, and where help is, headed like the program's other errors
    ("sim_server: ..." for `python -m sim_server`)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog.removeprefix('python -m ')}: {one_line(message)} (see "
                     f"{self.prog} --help)\n")

    def add_argument(self, *args: Any, **kwargs: Any) -> argparse.Action:
        """As ArgumentParser's; an integer option takes only integers written as such
        (`strict_int`: not " 4")."""
        if kwargs.get("type") is int:
            kwargs["type"] = strict_int
        return super().add_argument(*args, **kwargs)


def ros_arguments(params_file: str | None, ros_args: Sequence[str]) -> list[str]:
    """The ROS arguments of a node: our `--params-file` handed to rcl, then `ros_args`.

    Every parameters file (ours, and those of `--ros-args --params-file`) and every `-p` is
    checked here first (`check_ros_args`, `read_params_file`) for a one-line error; rcl
    matches the files' node names and merges them with the `-p` arguments.
    """
    check_ros_args(ros_args)
    if params_file is None:
        return list(ros_args)
    read_params_file(params_file)
    return ["--ros-args", "--params-file", str(Path(params_file)), *ros_args]


_ROS_ARGUMENT_VALUES = ("--log-level", "--log-config-file", "-e", "--enclave")


def check_ros_args(args: Sequence[str]) -> None:
    """ConfigError for a `--ros-args` tail that rcl would refuse at start, as far as it can
    be seen before: a parameters file (`read_params_file`), a `-p`/`-r` without NAME:=VALUE,
    a `-p` value that is not YAML within `load_yaml`'s limits, an option without its value."""
    inside = False
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg in ("--params-file", "-p", "--param", "-r", "--remap",
                                *_ROS_ARGUMENT_VALUES):
            if i + 1 >= len(args) or args[i + 1] in ("--", "--ros-args"):
                raise ConfigError(f"--ros-args {arg}: expected a value after it")
            value = args[i + 1]
            if arg == "--params-file":
                read_params_file(value)
            elif arg in ("-p", "--param", "-r", "--remap"):
                name, sep, text = value.partition(":=")
                if not sep or not name:
                    raise ConfigError(f"--ros-args {arg} {_short(value)!r}: expected "
                                      f"NAME:=VALUE, e.g. {arg} poses_every:=2")
                if arg in ("-p", "--param"):
                    load_yaml(text, f"--ros-args {arg} {_short(value)}")
            i += 1
        i += 1


# --- what each field is -------------------------------------------------------------------
def type_name(hint: Any) -> str:
    """The ROS parameter type of a field's annotation, in words."""
    origin = typing.get_origin(hint)
    if hint is bool:
        return "bool"
    if hint is int:
        return "integer"
    if hint is float:
        return "double"
    if hint is str:
        return "string"
    if origin is typing.Literal:
        return "string (" + " \\| ".join(map(str, typing.get_args(hint))) + ")"
    if origin is tuple:
        return f"{type_name(typing.get_args(hint)[0])} array"
    return str(hint)


_SPECS: dict[type, tuple[FieldSpec, ...]] = {}


def field_specs(cls: type) -> tuple[FieldSpec, ...]:
    """Every field of the dataclass `cls`, with its type, default, description and range."""
    if cls not in _SPECS:
        _SPECS[cls] = _field_specs(cls)
    return _SPECS[cls]


def _field_specs(cls: type) -> tuple[FieldSpec, ...]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        description = str(f.metadata.get("description", ""))
        span: Range | None = f.metadata.get("range")
        low = span.low if span is not None and not isinstance(span.low, str) else None
        high = span.high if span is not None and not isinstance(span.high, str) else None
        out.append(FieldSpec(f.name, cls, hints[f.name], default, description, low, high,
                             span.text() if span is not None else ""))
    return tuple(out)


# --- a table for people ----------------------------------------------------------------------
def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(_cell(v) for v in value) + "]"
    if isinstance(value, float) and math.isfinite(value):
        return repr(value)
    return str(value)


_SENTENCE_END = re.compile(r"(?<!\be\.g)(?<!\bi\.e)(?<!\.\.)\.\s+(?=[A-Z0-9(])")


def _first_sentence(text: str) -> str:
    """`text` up to its first full stop (not one of "e.g.", "i.e.", "...")."""
    parts = _SENTENCE_END.split(text, maxsplit=1)
    return parts[0] + "." if len(parts) > 1 else text


def describe_table(sections: Sequence[tuple[str, Sequence[type]]],
                   live: Mapping[str, Collection[str]]) -> str:
    """A markdown table of every parameter: (node label, its classes) per section.

    `live` maps a node label to the parameters it accepts while running.
    """
    rows = ["| parameter | node | type | default | range | set live | description |",
            "|---|---|---|---|---|---|---|"]
    for label, classes in sections:
        for cls in classes:
            for s in field_specs(cls):
                settable = "yes" if s.name in live.get(label, ()) else "no"
                description = _first_sentence(s.description).replace("|", "\\|")
                rows.append(f"| `{s.name}` | {label} | {type_name(s.hint)} | "
                            f"`{_cell(s.default)}` | {s.interval} | {settable} | "
                            f"{description} |")
    return "\n".join(rows) + "\n"
