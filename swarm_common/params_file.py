"""YAML from outside (ROS parameters files, `--set` values), checked before anything trusts it.

Text is refused, with a one-line `ConfigError` naming it and what was expected, if it nests
deeper than `MAX_DEPTH` (measured on the parser's events, before any recursive step could
overflow the stack), holds more than one document, uses an alias (rcl refuses them), or
repeats a key within one mapping (YAML would keep the last silently). A parameters file must
also be a regular UTF-8 text file of at most `MAX_BYTES`, in ROS 2's layout: node (or
namespace) sections, each with a `ros__parameters` mapping from names to a boolean, an
integer, a double, a string, or a list of one of these kinds; rcl refuses the rest too, but
only once the node starts, and not in words that name the key.
"""

from __future__ import annotations

import os
import stat
from typing import Any

import yaml

from swarm_common.config import ConfigError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "load_yaml", "read_params_file"]

MAX_BYTES = 1_000_000
MAX_DEPTH = 100

_Base: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser when built


class _StrictLoader(_Base):  # type: ignore[misc]
    """The safe loader, refusing a key repeated within one mapping."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: the base class names it
                    continue
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {key!r} is given twice (first on line {first}); "
                                    f"give it once", key_node.start_mark)
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep)


def _first_line(exc: BaseException) -> str:
    lines = [s.strip() for s in str(exc).splitlines() if s.strip()]
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
    return lines[0] if lines else type(exc).__name__


def load_yaml(text: str, what: str) -> Any:
    """`text` as one YAML document (None if empty), or ConfigError naming `what`."""
    if len(text) > MAX_BYTES:
        raise ConfigError(f"{what}: {len(text)} characters; expected at most {MAX_BYTES}")
    try:
        depth = documents = 0
        for event in yaml.parse(text, Loader=_StrictLoader):
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_DEPTH:
                    raise ConfigError(
                        f"{what}: nested deeper than {MAX_DEPTH} levels (line "
                        f"{event.start_mark.line + 1}); expected at most {MAX_DEPTH}")
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
            elif isinstance(event, yaml.AliasEvent):
                raise ConfigError(f"{what}: the alias *{event.anchor} (line "
                                  f"{event.start_mark.line + 1}); expected plain values "
                                  f"(rcl refuses aliases): write the value out")
            elif isinstance(event, yaml.DocumentStartEvent):
                documents += 1
                if documents > 1:
                    raise ConfigError(f"{what}: a second YAML document (line "
                                      f"{event.start_mark.line + 1}); expected one")
        return yaml.load(text, Loader=_StrictLoader)
    except ConfigError:
        raise
    except UnicodeError as exc:  # a lone surrogate (argv bytes that are not UTF-8): libyaml
        raise ConfigError(f"{what} is not UTF-8 text ({exc}); expected text") from None
    except yaml.YAMLError as exc:
        if "nesting depth" in str(exc):  # libyaml's own limit, met while scanning ahead
            raise ConfigError(f"{what}: nested too deeply; expected at most {MAX_DEPTH} "
                              f"levels") from None
        raise ConfigError(f"{what} is not valid YAML: {_first_line(exc)}") from None
    except RecursionError:  # not reached within MAX_DEPTH; a last guard all the same
        raise ConfigError(f"{what}: nested too deeply; expected at most {MAX_DEPTH} "
                          f"levels") from None
    except Exception as exc:  # PyYAML's constructors on a value they cannot build: a tag on
        # the wrong text (`!!int` of nothing: IndexError; `!!bool x`: KeyError), an integer
        # of more digits than Python converts (ValueError)
        raise ConfigError(f"{what}: a value YAML cannot build ({type(exc).__name__}: "
                          f"{_first_line(exc).split(';')[0]})") from None


def read_params_file(path: str) -> dict[str, Any]:
    """The ROS 2 parameters file `path`, checked (see the module); ConfigError otherwise."""
    what = f"parameters file {path!r}"
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(f"{what} does not exist") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{what} cannot be read: {_reason(exc)}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"{what} is a folder; expected a YAML file")
    if not stat.S_ISREG(info.st_mode):
        raise ConfigError(f"{what} is not a regular file; expected a YAML file")
    if info.st_size > MAX_BYTES:
        raise ConfigError(f"{what} is {info.st_size} bytes; expected at most {MAX_BYTES} "
                          f"(1 MB)")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{what} cannot be read: {_reason(exc)}") from None
    if len(data) > MAX_BYTES:
        raise ConfigError(f"{what} is over {MAX_BYTES} bytes; expected at most 1 MB")
    nul = data.find(b"\0")
    if nul >= 0:
        raise ConfigError(f"{what} is binary (a NUL byte at offset {nul}); expected a YAML "
                          f"text file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                          f"{exc.start}); expected a YAML text file") from None
    doc = load_yaml(text, what)
    if doc is None:
        raise ConfigError(f"{what} is empty; expected node sections, e.g. "
                          f"'world_server: {{ros__parameters: {{poses_every: 2}}}}'")
    _check_sections(doc, [], what)
    return dict(doc)


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_sections(value: Any, keys: list[str], what: str) -> None:
    """Node and namespace sections down to each `ros__parameters`."""
    where = ".".join(keys) or "the top level"
    if not isinstance(value, dict):
        raise ConfigError(f"{what}: {where} = {_short(value)}; expected a mapping of node "
                          f"names to sections with ros__parameters, e.g. "
                          f"'world_server: {{ros__parameters: {{poses_every: 2}}}}'")
    if not value:
        raise ConfigError(f"{what}: {where} is empty; expected a ros__parameters section")
    for key, sub in value.items():
        if not isinstance(key, str):
            raise ConfigError(f"{what}: {where} has the key {_short(key)}; expected a node "
                              f"name or namespace (a string)")
        if key == "ros__parameters":
            _check_parameters(sub, [*keys, key], what)
        else:
            _check_sections(sub, [*keys, key], what)


_KINDS = {bool: "boolean", int: "integer", float: "double", str: "string"}


def _check_parameters(value: Any, keys: list[str], what: str) -> None:
    """A `ros__parameters` mapping (or a parameter namespace within it)."""
    where = ".".join(keys)
    if not isinstance(value, dict):
        raise ConfigError(f"{what}: {where} = {_short(value)}; expected a mapping of "
                          f"parameter names to values")
    for key, v in value.items():
        if not isinstance(key, str):
            raise ConfigError(f"{what}: {where} has the key {_short(key)}; expected a "
                              f"parameter name (a string)")
        name = f"{where}.{key}"
        if isinstance(v, dict):
            _check_parameters(v, [*keys, key], what)
            continue
        if v is None:
            raise ConfigError(f"{what}: {name} has no value; expected a boolean, integer, "
                              f"double or string, or a list of one of these")
        items = v if isinstance(v, list) else [v]
        kinds = {type(x) for x in items}
        if not kinds <= set(_KINDS):
            raise ConfigError(f"{what}: {name} = {_short(v)}; expected a boolean, integer, "
                              f"double or string, or a list of one of these")
        if len(kinds) > 1:
            found = ", ".join(sorted(_KINDS[k] for k in kinds))
            raise ConfigError(f"{what}: {name} = {_short(v)} mixes {found}; expected a list "
                              f"of one kind (write 1.0, not 1, in a list of doubles)")
