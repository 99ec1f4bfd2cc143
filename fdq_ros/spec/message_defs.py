"""The ROS 2 Jazzy message definitions a task spec is checked against (rosbags' typestore, so no
ROS install is needed): which types exist, which field paths name a number, which types carry
header stamps, and the topics and types of tf."""

from __future__ import annotations

import re
from functools import lru_cache
from typing import TYPE_CHECKING, cast

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

if TYPE_CHECKING:
    from rosbags.interfaces.typing import BaseDesc, Basetype, NameDesc

__all__ = [
    "TF_STATIC_TOPIC",
    "TF_TOPIC",
    "TF_TYPE",
    "TRANSFORM_FIELDS",
    "TRANSFORM_TYPE",
    "has_header",
    "has_stamps",
    "name_array_field",
    "known_message_types",
    "parse_field_path",
    "validate_field_path",
]

_NUMERIC_BASE_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64",
}
_PATH_STEP = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
TF_TOPIC = "/tf"  # dynamic transforms (tf2_msgs/msg/TFMessage)
# Velocity commands: their zero is "stand still" (the policy node stops them; fdq-inspect drafts a 0 safe command)
VELOCITY_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist")
TF_STATIC_TOPIC = "/tf_static"  # static transforms, published once (transient local)
TF_TYPE = "tf2_msgs/msg/TFMessage"
TRANSFORM_TYPE = "geometry_msgs/msg/Transform"  # what a tf feature's field paths name
# A composed transform's values, in the order tf streams carry them.
TRANSFORM_FIELDS = ("translation.x", "translation.y", "translation.z",
                    "rotation.x", "rotation.y", "rotation.z", "rotation.w")


@lru_cache(maxsize=1)
def _typestore() -> Typestore:
    return get_typestore(Stores.ROS2_JAZZY)


def known_message_types() -> list[str]:
    """All standard message types the spec may name."""
    return sorted(_typestore().fielddefs)


def parse_field_path(path: str) -> list[tuple[str, int | None]]:
    """`pose.position.x` -> [('pose', None), ('position', None), ('x', None)]; `position[3]` indexes."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"field path must be a non-empty string, got {path!r}")
    steps = []
    for part in path.split("."):
        m = _PATH_STEP.match(part)
        if not m:
            raise ValueError(
                f"bad field path {path!r}: step {part!r} is not `name` or `name[index]`")
        steps.append((m.group(1), int(m.group(2)) if m.group(2) is not None else None))
    return steps


def validate_field_path(msgtype: str, path: str) -> str:
    """Check that `path` names a numeric scalar of `msgtype`; returns its base type or raises ValueError."""

    store = _typestore()
    if msgtype not in store.fielddefs:
        raise ValueError(f"unknown message type {msgtype!r}")
    current = msgtype
    steps = parse_field_path(path)
    for i, (name, index) in enumerate(steps):
        fields = dict(store.fielddefs[current][1])
        if name not in fields:
            raise ValueError(
                f"{current} has no field {name!r} (in path {path!r}); its fields are "
                f"{', '.join(fields)}")
        nodetype, details = fields[name]
        last = i == len(steps) - 1
        if nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (elem_type, elem_details), bound = cast("tuple[BaseDesc | NameDesc, int]", details)
            if index is None:
                raise ValueError(f"{current}.{name} is an array: index it, e.g. {name}[0]")
            if nodetype == Nodetype.ARRAY and index >= bound:
                raise ValueError(f"{current}.{name} has {bound} elements, index {index} is out of range")
            nodetype, details = elem_type, elem_details
        elif index is not None:
            raise ValueError(f"{current}.{name} is not an array; drop the [{index}]")
        if nodetype == Nodetype.BASE:
            base = cast("Basetype", details)[0]
            if not last:
                raise ValueError(f"{current}.{name} is a {base}, it has no sub-field (path {path!r})")
            if base not in _NUMERIC_BASE_TYPES:
                raise ValueError(f"{current}.{name} is a {base}, not a number (path {path!r})")
            return base
        if nodetype == Nodetype.NAME:
            typename = cast(str, details)
            if last:
                sub = ", ".join(n for n, _ in store.fielddefs[typename][1])
                raise ValueError(
                    f"{current}.{name} is a {typename} message, not a number: pick one of its "
                    f"fields ({sub})")
            current = typename
            continue
        raise ValueError(f"{current}.{name}: unsupported field kind {nodetype}")
    raise ValueError(f"empty field path {path!r}")  # pragma: no cover


def has_header(msgtype: str) -> bool:
    fields = dict(_typestore().fielddefs[msgtype][1])
    return "header" in fields and fields["header"][1] == "std_msgs/msg/Header"


def has_stamps(msgtype: str) -> bool:
    """A type whose messages carry header stamps: a header, or tf's per-transform headers."""
    return msgtype == TF_TYPE or has_header(msgtype)



def name_array_field(msgtype: str) -> str | None:
    """The field of `msgtype` naming its array entries (JointState `name`, JointTrajectory
    `joint_names`), or None: a spec's `names` can only be checked on such a type."""
    fields = dict(_typestore().fielddefs[msgtype][1])
    for key in ("name", "joint_names"):
        if key in fields:
            return key
    return None
