"""Node settings as ROS parameters: what each setting is, and the command lines that set them.

A node's settings are split over several frozen dataclasses (e.g. the world model and the
server around it); `build_settings` hands each class the keys it owns and refuses any key
that no class owns, naming the known ones. `field_specs` reads what a ROS parameter needs to
know about each field (type, default, description, range) from the dataclass itself: the
description is the field's `metadata["description"]` or else its source comment (on its line,
or the comment lines right above it), the range the field's `check_range` call with constant
bounds in `__post_init__`. A field without either simply has none.

Parameter files are not read here: they go to rcl (`--ros-args --params-file FILE`), which
matches node names (`/**`, `world_server`, `/ns/node`, wildcards) the way every ROS tool does.
"""

from __future__ import annotations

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
from typing import Any, NamedTuple

import yaml

from swarm_common.config import ConfigError, from_mapping

__all__ = [
    "FieldSpec", "build_settings", "describe_table", "field_specs", "parse_overrides",
    "ros_arguments", "split_ros_args", "to_parameters_yaml", "type_name",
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


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`key=value` strings to a mapping; values are parsed as YAML scalars (1, 0.5, true)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"setting {item!r}: expected key=value, e.g. wheel_slip=0.05")
        out[key.strip()] = yaml.safe_load(value)
    return out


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
def ros_arguments(params_file: str | None, ros_args: Sequence[str]) -> list[str]:
    """The ROS arguments of a node: our `--params-file` handed to rcl, then `ros_args`.

    The file is checked here (exists, is YAML) for a one-line error; rcl matches its node
    names and merges it with the `-p` and `--params-file` arguments of `ros_args`.
    """
    if params_file is None:
        return list(ros_args)
    p = Path(params_file)
    if not p.is_file():
        raise ConfigError(f"parameters file {str(p)!r} does not exist")
    try:
        yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"parameters file {str(p)!r} is not valid YAML: {first}") from exc
    return ["--ros-args", "--params-file", str(p), *ros_args]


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
    comments = _source_comments(cls)
    ranges = _constant_ranges(cls)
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
