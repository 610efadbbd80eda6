"""Node settings as ROS parameters: what each setting is, and the command lines that set them.

A node's settings are split over several frozen dataclasses (e.g. the world model and the
server around it); `build_settings` hands each class the keys it owns and refuses any key
that no class owns, naming the known ones. `field_specs` reads what a ROS parameter needs to
know about each field (type, default, description, range) from the dataclass itself: the
description is the field's `metadata["description"]` or else its source comment (on its line,
or the comment lines right above it), the range the field's `check_range` call with constant
bounds in `__post_init__`. A field without either simply has none.

Parameter files are only checked here (`swarm_common.params_file`: size, depth, text, layout)
and then go to rcl (`--ros-args --params-file FILE`), which matches node names (`/**`,
`world_server`, `/ns/node`, wildcards) the way every ROS tool does.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import math
import operator
import re
import textwrap
import tokenize
import typing
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

import yaml

from swarm_common.config import ConfigError, from_mapping, one_line
from swarm_common.params_file import load_yaml, read_params_file

__all__ = [
    "FieldSpec", "OneLineParser", "build_settings", "check_ros_args", "contradictions",
    "describe_table", "field_specs", "parse_overrides", "ros_arguments", "split_ros_args",
    "to_parameters_yaml", "type_name",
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


def parse_overrides(items: Sequence[str], flag: str = "--set") -> dict[str, Any]:
    """`key=value` strings (the values of `flag`) to a mapping; values are parsed as YAML
    (1, 0.5, true, [1, 2]) within `load_yaml`'s limits. A key given twice with different
    values is refused: which one was meant is anyone's guess."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{flag} {_short(item)!r}: expected KEY=VALUE, e.g. "
                              f"wheel_slip=0.05")
        parsed = load_yaml(value, f"{flag} {_short(item)}")
        if key in out and out[key] != parsed:
            raise ConfigError(f"{flag} {key} is given twice ({_short(out[key])}, then "
                              f"{_short(parsed)}): give it once")
        out[key] = parsed
    return out


def contradictions(values: Mapping[str, Any], flags: Mapping[str, tuple[str, Any]],
                   flag: str = "--set") -> None:
    """ConfigError if a `flag KEY=VALUE` (`values`) says otherwise than the flag that sets the
    same key: `flags` maps a key to (that flag, its value; None if not given)."""
    for key, (name, given) in flags.items():
        if given is not None and key in values and values[key] != given:
            raise ConfigError(f"{flag} {key}={_short(values[key])} contradicts {name} "
                              f"{_short(given)}: give it once, with {name}")


def _short(value: Any, limit: int = 60) -> str:
    text = value if isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def build_settings(values: Mapping[str, Any], *classes: type) -> tuple[Any, ...]:
    """One instance of each dataclass in `classes`, from the keys of `values` it owns."""
    owned = {c: {f.name for f in dataclasses.fields(c)} for c in classes}
    known = set().union(*owned.values())
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(
            f"unknown setting(s) {', '.join(unknown)}; known settings: {', '.join(sorted(known))}"
        )
    return tuple(
        from_mapping(c, {k: v for k, v in values.items() if k in owned[c]}) for c in classes
    )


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
    comments: dict[str, str] = {}
    ranges: dict[str, tuple[float | None, float | None, str]] = {}
    for base in reversed(cls.__mro__):  # a subclass's settings extend (or restate) its bases'
        if dataclasses.is_dataclass(base):
            comments.update(_source_comments(base))
            ranges.update(_constant_ranges(base))
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        description = str(f.metadata.get("description", "")) or comments.get(f.name, "")
        low, high, interval = ranges.get(f.name, (None, None, ""))
        out.append(FieldSpec(f.name, cls, hints[f.name], default, description, low, high,
                             interval))
    return tuple(out)


def _class_source(cls: type) -> tuple[str, ast.ClassDef] | None:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return None
    tree = ast.parse(source)
    node = tree.body[0] if tree.body else None
    return (source, node) if isinstance(node, ast.ClassDef) else None


def _source_comments(cls: type) -> dict[str, str]:
    """Field name -> its comment: the one on its line, else the comment lines right above."""
    found = _class_source(cls)
    if found is None:
        return {}
    source, node = found
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = source.splitlines()
    out: dict[str, str] = {}
    for stmt in node.body:
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        end = stmt.end_lineno or stmt.lineno
        own = [comments[n] for n in range(stmt.lineno, end + 1) if n in comments]
        if own:
            out[stmt.target.id] = " ".join(own)
            continue
        above: list[str] = []
        n = stmt.lineno - 1
        while n in comments and lines[n - 1].lstrip().startswith("#"):
            above.insert(0, comments[n])
            n -= 1
        if above:
            out[stmt.target.id] = " ".join(above)
    return out


_OPERATORS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Pow: operator.pow, ast.Div: operator.truediv,
}


def _constant(node: ast.expr | None) -> float | None:
    """The value of a constant arithmetic expression (1e9, 2**63 - 1, -1.0), else None."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
            and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        v = _constant(node.operand)
        return None if v is None else -v
    if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
        a, b = _constant(node.left), _constant(node.right)
        if a is None or b is None:
            return None
        return _OPERATORS[type(node.op)](a, b)  # type: ignore[no-any-return]
    return None


def _constant_ranges(cls: type) -> dict[str, tuple[float | None, float | None, str]]:
    """Field -> (low, high, "[low, high)") from `check_range` calls with constant bounds."""
    post_init = cls.__dict__.get("__post_init__")
    if post_init is None:
        return {}
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(post_init)))
    except (OSError, TypeError, SyntaxError):
        return {}
    out: dict[str, tuple[float | None, float | None, str]] = {}
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and getattr(call.func, "id", None) == "check_range"):
            continue
        if len(call.args) < 3 or not isinstance(call.args[1], ast.Constant):
            continue
        keywords = {k.arg: k.value for k in call.keywords}
        bound = {i: call.args[i] if len(call.args) > i else keywords.get(key)
                 for i, key in ((3, "low"), (4, "high"))}
        low, high = _constant(bound[3]), _constant(bound[4])
        if low is None and high is None:
            continue
        low_open = _is_true(keywords.get("low_open"))
        high_open = _is_true(keywords.get("high_open"))
        text = (("(" if low_open else "[") + _bound_text(bound[3], low, "-inf") + ", "
                + _bound_text(bound[4], high, "inf") + (")" if high_open else "]"))
        out[str(call.args[1].value)] = (low, high, text)
    return out


def _bound_text(node: ast.expr | None, value: float | None, missing: str) -> str:
    if value is not None:
        return f"{value}"
    if node is None:
        return missing
    return ast.unparse(node).replace("self.", "")  # another field, e.g. alpha0


def _is_true(node: ast.expr | None) -> bool:
    return isinstance(node, ast.Constant) and node.value is True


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
