"""The task-spec parser's shared state: error messages that name the file and the entry, each
topic's type as the sections claim it, and the checks every section uses (types, message types, field
paths, topic names, `names` lists). The sections' parsers are spec_parser (and command_parser for
`command`)."""

from __future__ import annotations

import re
from typing import Any

from fdq_ros.spec.message_defs import _typestore, has_header, name_array_field, validate_field_path
from fdq_ros.spec.spec_types import TaskSpecError

__all__ = ["MAX_INT_FLOAT", "Ctx", "frame_id_for", "names_for", "short"]

MAX_INT_FLOAT = 1e300  # an int beyond this does not convert to a float (or overflows once scaled)


class Ctx:
    """Builds error messages that name the file and the entry, and remembers each topic's type."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.topic_types: dict[str, str] = {}  # every topic named so far -> its type

    def fail(self, entry: str, problem: str, fix: str = "") -> TaskSpecError:
        msg = f"task spec {self.source}: {entry}: {problem}"
        if fix:
            msg += f" -> {fix}"
        return TaskSpecError(msg)

    def get(self, d: Any, key: str, entry: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        if not isinstance(d, dict):
            raise self.fail(entry, f"expected a mapping, got {type(d).__name__}")
        if key not in d:
            if default is ...:
                raise self.fail(f"{entry}.{key}" if entry else key, "missing", "add it (see docs/task_spec.md)")
            return default
        value = d[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            if abs(value) > MAX_INT_FLOAT:  # float() would overflow
                raise self.fail(f"{entry}.{key}" if entry else key, f"{short(value)} is too large for a number")
            value = float(value)  # accept int where a float is expected
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool) and kind in (int, float)):
            want = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            as_text = kind is float and isinstance(value, str) and re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+", value)
            raise self.fail(f"{entry}.{key}" if entry else key, f"expected {want}, got {value!r}",
                            "YAML reads an exponent without a dot and a sign as text: write 1.0e-3 or 0.001" if as_text else "")
        return value

    def msgtype(self, value: Any, entry: str) -> str:
        if not isinstance(value, str):
            raise self.fail(entry, f"message type must be a string, got {value!r}")
        store = _typestore()
        if value not in store.fielddefs:
            # Accept the ROS 1 / short form `pkg/Name` with a hint.
            parts = value.split("/")
            guess = f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else None
            if guess and guess in store.fielddefs:
                raise self.fail(entry, f"message type {value!r} must be spelled {guess!r}",
                                f"write type: {guess}")
            close = [t for t in store.fielddefs if t.split("/")[-1].lower() == parts[-1].lower()]
            hint = f"did you mean {close[0]!r}?" if close else (
                "use a standard ROS 2 Jazzy type from common_interfaces, e.g. sensor_msgs/msg/JointState")
            raise self.fail(entry, f"unknown message type {value!r}", hint)
        return value

    def path(self, msgtype: str, path: Any, entry: str) -> str:
        try:
            validate_field_path(msgtype, path)
        except ValueError as exc:
            raise self.fail(entry, str(exc), "fix the field path to a numeric field of the type") from None
        return path

    def claim(self, topic: str, msgtype: str, entry: str) -> None:
        """Record `topic`'s type; a topic given two types is an error."""
        if self.topic_types.setdefault(topic, msgtype) != msgtype:
            raise self.fail(entry, f"topic {topic} is given type {msgtype} here but {self.topic_types[topic]} "
                            "elsewhere", "one topic has one type")

    def topic(self, value: Any, entry: str) -> str:
        if not isinstance(value, str) or not re.match(r"^/?[A-Za-z_][A-Za-z0-9_/]*$", value) or "//" in value \
                or value.endswith("/"):
            raise self.fail(entry, f"bad topic name {value!r}", "use a ROS topic name like /fdq/eef_pose")
        return value if value.startswith("/") else "/" + value


def short(value: Any) -> str:
    """`value`'s repr, cut to 40 characters (a 400-digit int in a message)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:37]}..."


def names_for(ctx: Ctx, d: dict, fields: list[str], entry: str, msgtype: str | None = None,
               ) -> tuple[str, ...] | None:
    names = d.get("names")
    if names is None:
        return None
    if msgtype is not None and name_array_field(msgtype) is None:
        raise ctx.fail(f"{entry}.names", f"{msgtype} has no name array to check names against",
                       "drop names" + (" (a command part's axis names go in axes:)" if entry.startswith("command") else ""))
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ctx.fail(f"{entry}.names", f"expected a list of strings, got {names!r}")
    if len(names) != len(fields):
        raise ctx.fail(f"{entry}.names", f"has {len(names)} names for {len(fields)} fields",
                       "give one name per field")
    if len(set(names)) != len(names):
        raise ctx.fail(f"{entry}.names", f"names repeat: {names}")
    return tuple(names)


def frame_id_for(ctx: Ctx, d: dict, entry: str, msgtype: str) -> str | None:
    """`frame_id` (optional): the header.frame_id of a stamped message, e.g. base_link; only on a type
    with a std_msgs/Header (an unstamped message has no frame to check or set)."""
    if "frame_id" not in d:
        return None
    frame = d["frame_id"]
    if not has_header(msgtype):
        raise ctx.fail(f"{entry}.frame_id", f"{msgtype} has no header, so no frame_id", "drop frame_id")
    if not isinstance(frame, str) or not frame or frame.startswith("/") or frame.strip() != frame or " " in frame:
        raise ctx.fail(f"{entry}.frame_id", f"bad frame id {frame!r}",
                       "use the frame_id as the publisher writes it, e.g. base_link (no leading /)")
    return frame
