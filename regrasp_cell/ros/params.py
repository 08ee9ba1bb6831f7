"""Declared ROS parameters from a frozen dataclass: one description and default per field.

The dataclass is the node's whole parameter surface: a parameter given to a node (a parameter
file section or a `-p` override) that no field declares is refused, and so is a value whose
type does not match the field's default, each with a one-line error naming node and
parameter. `check_value` is the rule; `declare_config` applies it when a node starts (also
under `ros2 run ... --params-file`), and the `cell` command applies it to every node's
parameters before any node starts (a node class names its config as `config_type`).

Fields marked `param(..., runtime=True)` can be changed while the node runs (`ros2 param set`):
a new value is checked as at start (its type, then the dataclass's `__post_init__` on the
whole new config) and refused with the reason when bad; once set, the node's `config` is the
new config and its `apply_runtime_config(old, new)` is called, which makes the change take
effect (a node without that method refuses runtime changes: they would not take effect). Every
other field is read-only: rclpy refuses a set ("Trying to set a read-only parameter"), and its
description ends with READ_ONLY_NOTE (runtime ones with RUNTIME_NOTE).
"""

from __future__ import annotations

import array
import dataclasses
import difflib
import typing
from collections.abc import Iterable
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from regrasp_cell.campaign.config import param

__all__ = ["declare_config", "param", "runtime_parameters"]

READ_ONLY_NOTE = " (read-only: read when the node starts)"
RUNTIME_NOTE = " (settable at run time: ros2 param set)"
APPLY_HOOK = "apply_runtime_config"
"""The method a node with runtime-settable parameters defines: `(old, new)` config."""

ConfigT = TypeVar("ConfigT")

_EMPTY_LIST_TYPES = {
    str: Parameter.Type.STRING_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    bool: Parameter.Type.BOOL_ARRAY,
}
_TYPE_NAMES = {bool: "a bool", int: "an integer", float: "a number", str: "a string"}
ROS_OWN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
"""Parameters rclpy itself declares on every node: never unknown."""
ROS_OWN_PREFIXES = ("qos_overrides.",)


class ParameterCheckError(ValueError):
    """A parameter given to a node is unknown to it or has the wrong type."""


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise TypeError(f"config field {field.name} needs a default")


@dataclasses.dataclass(frozen=True)
class DeclaredParameter:
    """One declared parameter: its default and, for lists, the item type."""

    name: str
    default: Any
    item_type: type | None


def declared_parameters(config_type: type) -> dict[str, DeclaredParameter]:
    """The parameters a config dataclass declares, by name."""
    hints = typing.get_type_hints(config_type)
    declared = {}
    for field in dataclasses.fields(config_type):
        default = _default(field)
        item_type = typing.get_args(hints[field.name])[0] if isinstance(default, list) else None
        declared[field.name] = DeclaredParameter(field.name, default, item_type)
    return declared


def _scalar(value: Any, expected: type) -> Any:
    """`value` as `expected` (an int is taken as a float), or None when it is not one."""
    if expected is bool:
        return value if isinstance(value, bool) else None
    if isinstance(value, bool):
        return None
    if expected is float and isinstance(value, int | float):
        return float(value)
    return value if isinstance(value, expected) else None


def check_value(node: str, declared: DeclaredParameter, value: Any) -> Any:
    """`value` converted to the declared type; ParameterCheckError naming node and parameter
    when it is not of that type (a list of the item type for a list parameter)."""
    if declared.item_type is not None:
        if value is None:  # rclpy reads an empty list (`objects: []`) as not set
            return []
        items = list(value) if isinstance(value, list | tuple | array.array) else None
        checked = None if items is None else [_scalar(v, declared.item_type) for v in items]
        if checked is not None and None not in checked:
            return checked
        wanted = f"a list of {_TYPE_NAMES[declared.item_type].split(' ', 1)[1]}s"
    else:
        expected = type(declared.default)
        checked = _scalar(value, expected)
        if checked is not None:
            return checked
        wanted = _TYPE_NAMES[expected]
    raise ParameterCheckError(
        f"{node}: parameter {declared.name!r} expects {wanted} (default "
        f"{declared.default!r}), got {value!r}")


def check_names(node: str, given: Iterable[str], declared: dict[str, DeclaredParameter]) -> None:
    """ParameterCheckError for the first given name that `declared` does not hold (rclpy's own
    parameters aside), with the closest declared names as a hint."""
    for name in given:
        if name in declared or name in ROS_OWN_PARAMETERS or name.startswith(ROS_OWN_PREFIXES):
            continue
        close = difflib.get_close_matches(name, list(declared), n=3)
        hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
        raise ParameterCheckError(f"{node}: unknown parameter {name!r}{hint}")


def parameter_overrides(node: Node) -> dict[str, Parameter]:
    """The parameters given to `node` (its parameter file sections and `-p` overrides).

    rclpy keeps them in `Node._parameter_overrides` and has no public getter; its public way to
    see them, `automatically_declare_parameters_from_overrides`, raises on an empty list
    (`objects: []`, which our files hold), so the attribute is read here, in one place."""
    return dict(getattr(node, "_parameter_overrides", {}))


def runtime_parameters(config_type: type) -> frozenset[str]:
    """The fields of a config dataclass that `ros2 param set` may change at run time."""
    return frozenset(f.name for f in dataclasses.fields(config_type)
                     if f.metadata.get("runtime", False))


def describe(field: dataclasses.Field) -> ParameterDescriptor:
    """A field's descriptor: its description with a note saying whether it may change."""
    runtime = field.metadata.get("runtime", False)
    return ParameterDescriptor(
        description=field.metadata.get("description", "")
        + (RUNTIME_NOTE if runtime else READ_ONLY_NOTE),
        read_only=not runtime)


def _follow_runtime_sets(node: Node, config_type: type, config: Any) -> None:
    """Check sets of the runtime fields, then give the node the new config (module docs)."""
    settable = runtime_parameters(config_type)
    declared = declared_parameters(config_type)
    current = [config]

    def changed(parameters: list[Parameter]) -> dict[str, Any]:
        return {p.name: check_value(node.get_name(), declared[p.name], p.value)
                for p in parameters if p.name in settable}

    def check(parameters: list[Parameter]) -> SetParametersResult:
        try:
            values = changed(parameters)
            if values and not callable(getattr(node, APPLY_HOOK, None)):
                raise ValueError(f"{node.get_name()} does not apply {', '.join(values)} at "
                                 "run time")
            dataclasses.replace(current[0], **values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def apply(parameters: list[Parameter]) -> None:
        values = changed(parameters)
        if not values:
            return
        old, current[0] = current[0], dataclasses.replace(current[0], **values)
        node.config = current[0]
        getattr(node, APPLY_HOOK)(old, current[0])

    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(apply)


def declare_config(node: Node, config_type: type[ConfigT]) -> ConfigT:
    """Declare every field of `config_type` on `node` and build the config from their values.

    Values come from the defaults, overridden by parameter files or overrides given to the node.
    A given parameter that no field declares, or one of the wrong type, stops the node at start
    (ParameterCheckError, a ValueError naming node and parameter); so does the dataclass's own
    validation (`__post_init__`). Runtime fields follow `ros2 param set` (module docstring).
    """
    declared = declared_parameters(config_type)
    overrides = parameter_overrides(node)
    check_names(node.get_name(), overrides, declared)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):
        spec = declared[field.name]
        descriptor = describe(field)
        given = overrides.get(field.name)
        value = spec.default if given is None else check_value(
            node.get_name(), spec, given.value)
        if isinstance(value, list) and not value:
            node.declare_parameter(
                field.name, _EMPTY_LIST_TYPES[spec.item_type], descriptor, ignore_override=True)
            try:
                value = node.get_parameter(field.name).value
            except ParameterUninitializedException:
                value = []
        else:
            node.declare_parameter(field.name, value, descriptor, ignore_override=True)
            value = node.get_parameter(field.name).value
        values[field.name] = list(value) if isinstance(spec.default, list) else value
    config = config_type(**values)
    if runtime_parameters(config_type):
        _follow_runtime_sets(node, config_type, config)
    return config


def config_type_of(node_class: type) -> type | None:
    """The config dataclass of a node class (its `config_type`, which it passes to
    `declare_config`), so that the `cell` command can check parameters before it constructs
    any node; None when the class declares none."""
    config = getattr(node_class, "config_type", None)
    return config if dataclasses.is_dataclass(config) else None
