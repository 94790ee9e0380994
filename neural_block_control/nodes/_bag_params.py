"""Declaring a parameter schema (parameters.py) on a node, for the recorder and the player.

Every parameter is declared with dynamic typing and checked by the schema (so `rate:=2`
is accepted for a float, and a bad value is reported with the same message as everywhere
else); an empty-list default is declared without a value (ROS cannot infer its type).
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from neural_block_control.parameters import SCHEMAS, validate


def declare(node: Node, kind: str) -> dict[str, Any]:
    """Declare the schema's parameters; return the validated values (ValueError if bad)."""
    values: dict[str, Any] = {}
    for param in SCHEMAS[kind]:
        descriptor = ParameterDescriptor(description=param.description, dynamic_typing=True,
                                         read_only=param.read_only)
        default = param.default if not (isinstance(param.default, list) and not param.default) else None
        value = node.declare_parameter(param.name, default, descriptor).value
        if value is None:
            continue
        if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            value = list(value)
        values[param.name] = value
    return validate(kind, values, node=node.get_name())
