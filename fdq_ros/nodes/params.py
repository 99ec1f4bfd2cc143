"""Node parameters: declared from the config dataclasses (one declaration per setting), each with a
description, floats accepting ints, unknown names refused.

Why: `-p rate_hz:=20` on a DOUBLE parameter crashes a Jazzy node (INTEGER vs DOUBLE); declaring
float parameters with dynamic typing and converting here accepts both.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from fdq_core.config_cli import field_default, field_help, field_type, is_bool

C = TypeVar("C")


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


def declare_optional_bool(node: Node, name: str, description: str) -> bool | None:
    """A yes/no parameter whose absence means "the default of what it configures" (None)."""
    desc = ParameterDescriptor(description=description + " (not set: the default)", dynamic_typing=True)
    value = node.declare_parameter(name, None, desc).value
    if value is not None and not isinstance(value, bool):
        raise ValueError(f"parameter {name} must be true or false (or not set), got {value!r}")
    return value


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


def declare_float_list(node: Node, name: str, default: Sequence[float], description: str) -> list[float]:
    """A list of floats that also accepts ints (`-p noise_levels:="[0, 0.5]"` is an integer array)."""
    desc = ParameterDescriptor(description=description, dynamic_typing=True)
    value = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY if not default else [float(v) for v in default],
                                   desc).value
    values = list(value or [])
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
        raise ValueError(f"parameter {name!r} must be a list of numbers, got {value!r}")
    return [float(v) for v in values]


def declare_int_list(node: Node, name: str, default: Sequence[int], description: str) -> list[int]:
    desc = ParameterDescriptor(description=description)
    value = node.declare_parameter(name, Parameter.Type.INTEGER_ARRAY if not default else list(default), desc).value
    return [int(v) for v in (value or [])]


def declare_config(node: Node, cls: type, skip: tuple[str, ...] = (),
                   choices: dict[str, Sequence[str]] | None = None) -> dict[str, Any]:
    """One parameter per field of the dataclass `cls`, named as the field, described by its comment,
    typed and defaulted by it (fdq_core.config_cli: the CLI flags come from the same fields). Returns
    {name: value}; dict fields must be skipped (they have no ROS parameter type)."""
    helps = field_help(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        try:
            out[f.name] = _declare_field(node, cls, f, helps.get(f.name, ""), choices)
        except InvalidParameterTypeException as exc:  # `-p qos_depth:=2.5`: rclpy's traceback -> one line
            raise ValueError(f"parameter {f.name!r} must be of type {_type_word(field_type(cls, f))}, "
                             f"got {_given_value(node, f.name)}") from exc
    return out


def _type_word(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _given_value(node: Node, name: str) -> str:
    given = getattr(node, "_parameter_overrides", {}).get(name)
    return repr(given.value) if given is not None else "a value of another type"


def _declare_field(node: Node, cls: type, f: Any, desc: str,
                   choices: dict[str, Sequence[str]] | None) -> Any:
    """One field's parameter, declared as its type says (declare_config)."""
    default, tp = field_default(f), field_type(cls, f)
    options = (choices or {}).get(f.name) or f.metadata.get("choices")
    if default is None and is_bool(tp, default):
        return declare_optional_bool(node, f.name, desc)
    if is_bool(tp, default):
        return declare_bool(node, f.name, default, desc)
    if tp is int:
        return declare_int(node, f.name, default, desc)
    if tp is float:
        return declare_float(node, f.name, default, desc)
    if tp is str:
        return declare_str(node, f.name, default, desc, choices=options)
    if isinstance(default, (list, tuple)) and typing.get_args(tp)[:1] == (int,):
        return declare_int_list(node, f.name, default, desc)
    if isinstance(default, (list, tuple)) and typing.get_args(tp)[:1] == (float,):
        return declare_float_list(node, f.name, default, desc)
    if isinstance(default, (list, tuple)) and all(isinstance(v, str) for v in default):
        return declare_str_list(node, f.name, default, desc)
    raise TypeError(f"config field {cls.__name__}.{f.name} ({tp}) has no ROS parameter type: skip it")


def load_config(node: Node, cls: type[C], renamed: dict[str, str] | None = None) -> C:
    """The node's config: one parameter per field of `cls` (declare_config), unknown parameters refused,
    the dataclass built (its own checks raise ValueError naming the field)."""
    values = declare_config(node, cls)
    reject_unknown_parameters(node, renamed)
    return cls(**values)


def node_kwargs(config: Any, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Node() keyword arguments with a typed `config` (None: none) given as parameter overrides, so that a
    node built in-process reads its settings the one way a launched node does (declare_config). The
    fields left at their defaults are not passed."""
    if config is None:
        return kwargs
    given = [Parameter(name, value=value) for name, value in changed_fields(config).items()]
    return {**kwargs, "parameter_overrides": [*kwargs.get("parameter_overrides", []), *given]}


def changed_fields(config: Any) -> dict[str, Any]:
    """{field: value} of a dataclass config's fields that differ from their defaults."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if value != field_default(f):
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def ros_arguments(config: Any) -> list[str]:
    """`--ros-args -p k:=v ...` for a node started as a process with a typed config (changed fields only)."""
    out = ["--ros-args"]
    for name, value in changed_fields(config).items():
        text = ("true" if value else "false") if isinstance(value, bool) else \
            "[" + ", ".join(map(str, value)) + "]" if isinstance(value, list) else str(value)
        out += ["-p", f"{name}:={text}"]
    return out


def reject_unknown_parameters(node: Node, renamed: dict[str, str] | None = None) -> None:
    """Fail on a parameter given to this node (params file, -p) that it never declared: rclpy would
    ignore it silently, so a typo or an old name would run with the default instead."""
    given = getattr(node, "_parameter_overrides", {})  # what the node was started with, by name
    unknown = sorted(name for name in given if not node.has_parameter(name) and name != "use_sim_time")
    if unknown:
        hints = [f"{n} (renamed: use {renamed[n]})" for n in unknown if renamed and n in renamed]
        declared = sorted(n for n in node.list_parameters([], 0).names if n != "use_sim_time")
        raise ValueError(f"node {node.get_name()}: unknown parameter(s) {', '.join(hints or unknown)} -> "
                         f"use one of {', '.join(declared)}")


def config_from_ros_args(cls: type, name: str, argv: Sequence[str]) -> Any:
    """The dataclass `cls` from `--ros-args -p k:=v / --params-file F` (what `ros2 run` passes a tool that
    runs once rather than as a node): declared on a throw-away node named `name` in a private context,
    unknown parameters refused. ValueError for a bad value, also one of the wrong type (rclpy raises a
    TypeError for it)."""
    import rclpy

    ctx = rclpy.context.Context()
    rclpy.init(args=[name, *argv], context=ctx)
    try:
        node = Node(name, context=ctx)
        try:
            values = declare_config(node, cls)
            reject_unknown_parameters(node)
        except TypeError as exc:
            raise ValueError(str(exc)) from exc
        finally:
            node.destroy_node()
        return cls(**values)
    finally:
        ctx.try_shutdown()
