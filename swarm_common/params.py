"""Node settings from YAML files (ROS `ros__parameters` layout) and `key=value` overrides.

A node's settings are split over several frozen dataclasses (e.g. the world model and the
server around it); `build_settings` hands each class the keys it owns and refuses any key
that no class owns, naming the known ones.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from swarm_common.config import ConfigError, from_mapping

__all__ = [
    "build_settings", "load_parameters_file", "parse_overrides", "split_ros_args",
    "to_parameters_yaml",
]


def load_parameters_file(path: str | Path, node_name: str) -> dict[str, Any]:
    """The `ros__parameters` of `node_name` (or of `/**`) in a ROS 2 parameters YAML file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"parameters file {str(p)!r} does not exist")
    try:
        doc = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameters file {str(p)!r} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"parameters file {str(p)!r}: expected a mapping of node names")
    out: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        section = doc.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ConfigError(
                f"parameters file {str(p)!r}: {key!r} must hold a 'ros__parameters' mapping"
            )
        out.update(section["ros__parameters"])
    if not out and doc:
        raise ConfigError(
            f"parameters file {str(p)!r} has no section for node {node_name!r} "
            f"(found {', '.join(map(str, doc))}); expected '{node_name}: ros__parameters: ...'"
        )
    return out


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
