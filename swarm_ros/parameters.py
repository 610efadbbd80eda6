"""A node's settings as declared ROS parameters, with rcl's overrides and live changes.

Every field of a node's configuration dataclasses becomes a parameter of that node, typed
from the field's annotation (bool, int, float, str, a `Literal` of strings, a tuple of
numbers), with its description and range (`swarm_common.params.field_specs`) and
`read_only` unless it is one of the few settings the node reads live.

The values are our own: rcl hands a node the parameter overrides it matched to the node's
name (`--ros-args -p key:=value`, `--params-file` with `/**`, `name`, `/ns/name`, wildcards);
`parameter_overrides` reads them and `with_overrides` rebuilds the configuration from them
through `build_settings`, so an unknown key or a bad value is refused with our one-line
error, and a whole number given for a float setting is fine. The parameters are then
declared with the resulting values (`ignore_override=True`: they already include the
overrides). rclpy offers no public accessor for the overrides of undeclared names, which is
what refusing an unknown `-p` key needs, so `parameter_overrides` reads
`Node._parameter_overrides` (set in `Node.__init__` from rcl since ROS 2 Foxy).

A `set_parameters` call of a live setting is checked by the owning dataclass and then
replaces the node's attribute that holds it (`dataclasses.replace`-like: the configs are
frozen); rclpy itself refuses read-only ones ("Trying to set a read-only parameter"), and
their `additional_constraints` say "read-only: restart the node to change it".
"""

from __future__ import annotations

import typing
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from swarm_common.config import ConfigError, from_mapping, to_mapping
from swarm_common.params import FieldSpec, build_settings, field_specs

__all__ = [
    "READ_ONLY", "declare_settings", "descriptor", "parameter_overrides", "with_overrides",
]

READ_ONLY = "read-only: restart the node to change it"

_INT64_MAX = 2**63 - 1
_SCALAR_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
                 float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
_ARRAY_TYPES = {bool: ParameterType.PARAMETER_BOOL_ARRAY,
                int: ParameterType.PARAMETER_INTEGER_ARRAY,
                float: ParameterType.PARAMETER_DOUBLE_ARRAY,
                str: ParameterType.PARAMETER_STRING_ARRAY}


def parameter_overrides(node: Node) -> dict[str, Any]:
    """The overrides rcl matched to `node`, but for parameters rclpy declared itself.

    Call it before declaring the node's own parameters.
    """
    overrides = getattr(node, "_parameter_overrides", None)  # rclpy's (Jazzy) internal: no
    if not isinstance(overrides, Mapping):  # public reader of them exists; never silently none
        raise RuntimeError(
            f"rclpy's Node no longer keeps its parameter overrides in _parameter_overrides (got "
            f"{type(overrides).__name__}): the --ros-args -p values and parameter files could "
            f"not be read; swarm_ros/parameters.py needs updating for this rclpy")
    return {name: p.value for name, p in overrides.items() if not node.has_parameter(name)}


def with_overrides(overrides: Mapping[str, Any], configs: Sequence[Any],
                   classes: Sequence[type] | None = None) -> tuple[Any, ...]:
    """One instance of each of `classes` (default: the configs' own classes): the values of
    `configs` of those classes, then `overrides`; unknown keys and bad values raise
    `ConfigError` naming them."""
    classes = [type(c) for c in configs] if classes is None else list(classes)
    values: dict[str, Any] = {}
    for c in configs:
        if type(c) in classes:
            values.update(to_mapping(c))
    arrays = {s.name for cls in classes for s in field_specs(cls)
              if typing.get_origin(s.hint) is tuple}
    for name, value in overrides.items():
        values[name] = [] if value is None and name in arrays else value  # `-p x:=[]` is unset
    return build_settings(values, *classes)


def _parameter_type(hint: Any) -> int:
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return ParameterType.PARAMETER_STRING
    if origin is tuple:
        return _ARRAY_TYPES[typing.get_args(hint)[0]]
    return _SCALAR_TYPES[hint]


def _ros_value(hint: Any, value: Any) -> Any:
    if typing.get_origin(hint) is tuple:
        inner = typing.get_args(hint)[0]
        return [inner(v) for v in value]
    return float(value) if hint is float else value


def descriptor(spec: FieldSpec, read_only: bool) -> ParameterDescriptor:
    """The ROS descriptor of one setting: type, description, range, allowed values."""
    kind = _parameter_type(spec.hint)
    constraints = []
    if typing.get_origin(spec.hint) is typing.Literal:
        constraints.append("one of " + ", ".join(map(repr, typing.get_args(spec.hint))))
    if spec.interval:
        constraints.append(f"in {spec.interval}")
    if read_only:
        constraints.append(READ_ONLY)
    d = ParameterDescriptor(name=spec.name, type=kind, description=spec.description,
                            additional_constraints="; ".join(constraints), read_only=read_only)
    if kind == ParameterType.PARAMETER_INTEGER and spec.interval:
        low = -_INT64_MAX - 1 if spec.low is None else max(int(spec.low), -_INT64_MAX - 1)
        high = _INT64_MAX if spec.high is None else min(int(spec.high), _INT64_MAX)
        d.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    elif kind == ParameterType.PARAMETER_DOUBLE and spec.interval:
        low_f = -float("inf") if spec.low is None else float(spec.low)
        high_f = float("inf") if spec.high is None else float(spec.high)
        d.floating_point_range = [FloatingPointRange(from_value=low_f, to_value=high_f,
                                                     step=0.0)]
    return d


def declare_settings(node: Node, configs: Mapping[str, Any], live: Collection[str] = (),
                     fixed: Sequence[Any] = ()) -> None:
    """Declare every field of each config as a parameter of `node`, valued as in the config.

    `configs` maps the name of the node's attribute that holds a config to that config (e.g.
    {"config": world, "server": server}). Parameters named in `live` may be set while the
    node runs: the new value is checked by the config's dataclass, then the attribute is
    replaced with the changed config; every other one is read-only, and so is every field of
    the `fixed` configs (held elsewhere, e.g. inside a learner).
    """
    owners: dict[str, list[str]] = {}
    declarations: list[Any] = []  # (name, value, descriptor)
    empty_arrays: list[tuple[str, int, ParameterDescriptor]] = []
    held: list[tuple[str | None, Any]] = [*configs.items(), *((None, c) for c in fixed)]
    for attr, config in held:
        for spec in field_specs(type(config)):
            first = spec.name not in owners
            owners.setdefault(spec.name, [])
            if attr is not None:
                owners[spec.name].append(attr)
            if not first:
                continue  # two configs share the setting (the same value): declare it once
            d = descriptor(spec, read_only=spec.name not in live or attr is None)
            value = _ros_value(spec.hint, getattr(config, spec.name))
            if isinstance(value, list) and not value:
                empty_arrays.append((spec.name, d.type, d))
            else:
                declarations.append((spec.name, value, d))
    node.declare_parameters("", declarations, ignore_override=True)
    for name, kind, d in empty_arrays:
        # rclpy infers an empty list's type as a byte array: declare the type, then the value.
        node.declare_parameters("", [(name, Parameter.Type(kind),
                                      ParameterDescriptor(type=kind))], ignore_override=True)
        node.set_parameters([Parameter(name, Parameter.Type(kind), [])])
        node.set_descriptor(name, d)

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        changes: dict[str, dict[str, Any]] = {}
        for p in parameters:
            if p.name not in owners:
                continue  # rclpy's own (use_sim_time)
            if p.name not in live or not owners[p.name]:
                return SetParametersResult(successful=False, reason=f"{p.name}: {READ_ONLY}")
            for attr in owners[p.name]:
                changes.setdefault(attr, {})[p.name] = p.value
        replaced = {}
        for attr, values in changes.items():
            current = getattr(node, attr)
            try:
                replaced[attr] = from_mapping(type(current), {**to_mapping(current), **values})
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        for attr, config in replaced.items():
            setattr(node, attr, config)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
