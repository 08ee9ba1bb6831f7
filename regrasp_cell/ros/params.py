"""Declared ROS parameters from a frozen dataclass: one description and default per field."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from regrasp_cell.campaign.config import param

__all__ = ["declare_config", "param"]

ConfigT = TypeVar("ConfigT")

_EMPTY_LIST_TYPES = {
    str: Parameter.Type.STRING_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    bool: Parameter.Type.BOOL_ARRAY,
}


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise TypeError(f"config field {field.name} needs a default")


def declare_config(node: Node, config_type: type[ConfigT]) -> ConfigT:
    """Declare every field of `config_type` on `node` and build the config from their values.

    Values come from the defaults, overridden by parameter files or overrides given to the node.
    The dataclass's own validation (`__post_init__`) then checks them; a ValueError there stops
    the node at start with a message naming the parameter.
    """
    hints = typing.get_type_hints(config_type)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(config_type):
        default = _default(field)
        descriptor = ParameterDescriptor(
            description=field.metadata.get("description", ""),
            read_only=field.metadata.get("read_only", True),
        )
        if isinstance(default, list) and not default:
            item_type = typing.get_args(hints[field.name])[0]
            node.declare_parameter(field.name, _EMPTY_LIST_TYPES[item_type], descriptor)
            try:
                value = node.get_parameter(field.name).value
            except ParameterUninitializedException:
                value = []
        else:
            node.declare_parameter(field.name, default, descriptor)
            value = node.get_parameter(field.name).value
        if isinstance(default, list):
            value = list(value or [])
        elif isinstance(default, float) and isinstance(value, int):
            value = float(value)
        values[field.name] = value
    return config_type(**values)
