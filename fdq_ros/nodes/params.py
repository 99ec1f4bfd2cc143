"""Parameter declaration helpers: every parameter gets a description, floats accept ints.

Why: `-p rate_hz:=20` on a DOUBLE parameter crashes a Jazzy node (INTEGER vs DOUBLE); declaring
float parameters with dynamic typing and converting here accepts both.
"""

from __future__ import annotations

from collections.abc import Sequence

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter


def declare_float(node: Node, name: str, default: float, description: str) -> float:
    """A float parameter that also accepts an int (`-p rate:=20`)."""
    desc = ParameterDescriptor(description=description, dynamic_typing=True)
    value = node.declare_parameter(name, float(default), desc).value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"parameter {name!r} must be a number, got {value!r}")
    return float(value)


def declare_int(node: Node, name: str, default: int, description: str) -> int:
    desc = ParameterDescriptor(description=description)
    value = node.declare_parameter(name, int(default), desc).value
    return int(value)


def declare_bool(node: Node, name: str, default: bool, description: str) -> bool:
    desc = ParameterDescriptor(description=description)
    return bool(node.declare_parameter(name, bool(default), desc).value)


def declare_str(node: Node, name: str, default: str, description: str,
                choices: Sequence[str] | None = None) -> str:
    desc = ParameterDescriptor(description=description + (f" (one of: {', '.join(choices)})" if choices else ""))
    value = str(node.declare_parameter(name, default, desc).value)
    if choices is not None and value not in choices:
        raise ValueError(f"parameter {name!r} is {value!r}; use one of {list(choices)}")
    return value


def declare_str_list(node: Node, name: str, default: Sequence[str], description: str) -> list[str]:
    desc = ParameterDescriptor(description=description)
    value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY if not default else list(default), desc).value
    return [str(v) for v in (value or [])]
