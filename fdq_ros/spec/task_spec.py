"""Task spec: the one YAML file per task that the sim, recorder, converter and policy node all read.

Why one file: what a deployed policy sees must be exactly what it was trained on. The spec names
every observation feature (topic, message type, field paths, order), the command (topic, type,
fields, bounds), the reward / success / episode signals and the control rate. It is validated on
load against the ROS 2 Jazzy message definitions (rosbags' typestore, so no ROS install is needed),
so a wrong field path or an unknown type is a clear error at start, never a crash mid-run.

Schema: docs/task_spec.md. Entry points: `load_task_spec(path_or_name)`, `parse_task_spec(dict)`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

from fdq_core.data.robomimic_spec import spec_dirs
from fdq_core.errors import FdqError
from fdq_core.safe_yaml import YamlBudgetError, load_yaml

__all__ = [
    "AlignmentSpec",
    "CommandSpec",
    "EnvSpec",
    "FeatureSpec",
    "RewardSpec",
    "SignalSpec",
    "TaskSpec",
    "TaskSpecError",
    "TfLayout",
    "TopicLayout",
    "TopicSpec",
    "config_dirs",
    "find_task_spec",
    "load_task_spec",
    "parse_field_path",
    "parse_task_spec",
    "validate_field_path",
]

PACKAGE = "fdq_ros"
SCHEMA_VERSION = 1
_NUMERIC_BASE_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64",
}
_TASK_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")
_PATH_STEP = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
_STAMP_MODES = ("header", "log")
_STEP_SOURCES = ("command", "grid")
_AGGREGATES = ("latest", "mean", "sum")
_REWARD_SOURCES = ("topic", "success")
TF_TOPIC = "/tf"  # dynamic transforms (tf2_msgs/msg/TFMessage)
TF_STATIC_TOPIC = "/tf_static"  # static transforms, published once (transient local)
TF_TYPE = "tf2_msgs/msg/TFMessage"
TRANSFORM_TYPE = "geometry_msgs/msg/Transform"  # what a tf feature's field paths name
# A composed transform's values, in the order tf streams carry them.
TRANSFORM_FIELDS = ("translation.x", "translation.y", "translation.z",
                    "rotation.x", "rotation.y", "rotation.z", "rotation.w")


class TaskSpecError(FdqError, ValueError):
    """A task spec that cannot be used; the message names the file, the entry and the fix."""


# --------------------------------------------------------------------------------------------
# Dataclasses
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicSpec:
    """A topic and its ROS 2 message type (`pkg/msg/Name`)."""

    topic: str
    type: str


@dataclass(frozen=True)
class EnvSpec:
    """Which simulator builds this task (only the sim arm node reads it)."""

    suite: str
    name: str
    robot: str
    controller: str
    reward_shaping: bool = True
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TopicTiming:
    """How one topic's messages are placed in time (`alignment.topics.<topic>` in the YAML).

    stamp: `header` (header.stamp) or `log` (the bag's receive time; the only choice for unstamped
        types such as std_msgs/msg/Bool). delay_s: added to that time. For an observation topic a
        known latency (>= 0): a message counts only from when it would have been available, so a
        step never uses what a live policy could not have seen yet. For a signal (success, reward,
        episode) it may be negative: a flag logged a few ms after the tick it reports. max_age_s: the freshness window of the
        zero-order hold: at a step the latest message stamped at or before it is used while it is no
        older than this.
    """

    stamp: str
    max_age_s: float
    delay_s: float = 0.0  # observations: >= 0; a signal may move back (< 0) to the tick it reports


@dataclass(frozen=True)
class AlignmentSpec:
    """How the converter turns topics into transitions.

    stamp: `header` aligns on header.stamp (the sim clock), `log` on the bag's receive time; a topic
        whose type has no header is always placed by its receive time.
    tolerance_s: how far a message's stamp may be from the step stamp and still count (the default
        freshness window of every topic; below one control period).
    step_source: `command` makes one transition per command message (lock-step data),
        `grid` one per control period (real-time data).
    topics: per-topic overrides of stamp, max_age_s and delay_s (mixed rates, latency).
    gap_s: steps further apart than this start a new episode (default: one period + tolerance_s).
    """

    stamp: str = "header"
    tolerance_s: float = 0.025
    step_source: str = "command"
    topics: dict[str, TopicTiming] = field(default_factory=dict)
    gap_s: float | None = None


@dataclass(frozen=True)
class FeatureSpec:
    """One named block of the observation vector.

    Three kinds (`kind`): read from one topic by field paths (`topic`); a transform looked up in tf
    (`tf` = (parent, child) frames; `fields` are paths of geometry_msgs/msg/Transform, read from the
    composition of the chain's /tf and /tf_static transforms); or derived, the difference of two
    other blocks (`difference` = (a, b): a - b, computed in float64 from the blocks as read).
    """

    name: str
    topic: str  # the topic read; TF_TOPIC for a tf feature, "" for a derived one
    type: str  # its message type ("" for a derived feature)
    fields: tuple[str, ...]
    names: tuple[str, ...] | None = None  # expected msg.name[i] for each `x[i]` field, if any
    tf: tuple[str, str] | None = None  # (parent frame, child frame): the pose of child in parent
    difference: tuple[str, str] | None = None  # (a, b): this block is feature a minus feature b

    @property
    def kind(self) -> str:
        """`topic`, `tf` or `difference`."""
        return "tf" if self.tf is not None else "difference" if self.difference is not None else "topic"

    @property
    def dim(self) -> int:
        return len(self.fields)

    @property
    def feature_names(self) -> list[str]:
        if self.dim == 1:
            return [self.name]
        return [f"{self.name}[{i}]" for i in range(self.dim)]


@dataclass(frozen=True)
class TopicLayout:
    """One observation topic's part of the observation vector (see `TaskSpec.observation_layout`).

    A reader of the topic reads the fields of `features` in this order (spec order); value k of
    that read goes to position `index[k]` of the observation vector.
    """

    topic: str
    type: str
    features: tuple[FeatureSpec, ...]
    index: tuple[int, ...]

    @property
    def dim(self) -> int:
        return len(self.index)

    @property
    def groups(self) -> list[tuple[tuple[str, ...], tuple[str, ...] | None]]:
        """(fields, names) per feature, in read order: what a per-topic reader is built from."""
        return [(f.fields, f.names) for f in self.features]

    @property
    def dest(self) -> slice | np.ndarray:
        """Where the read values go: a slice when `index` is contiguous, else the index array."""
        index = list(self.index)
        if index == list(range(index[0], index[-1] + 1)):
            return slice(index[0], index[-1] + 1)
        return np.asarray(index)


@dataclass(frozen=True)
class TfLayout:
    """One tf chain's part of the observation vector (see `TaskSpec.tf_layout`).

    The chain's composed transform is a 7-tuple in TRANSFORM_FIELDS order; value `pick[k]` of it goes
    to position `index[k]` of the observation vector.
    """

    parent: str
    child: str
    features: tuple[FeatureSpec, ...]
    pick: tuple[int, ...]
    index: tuple[int, ...]

    @property
    def stream(self) -> str:
        """The chain's name in reports and errors, e.g. `tf:world->panda_hand`."""
        return f"tf:{self.parent}->{self.child}"

    @property
    def dim(self) -> int:
        return len(self.index)


@dataclass(frozen=True, eq=False)
class CommandSpec:
    """The action: one stamped message per control step (or a faster stream aggregated over each
    step, `aggregate`), bounds per axis (of the action at the control rate)."""

    topic: str  # the command topic
    type: str  # its message type
    fields: tuple[str, ...]  # field paths, one per action axis
    names: tuple[str, ...] | None  # expected msg.name[i] per axis, if the type has names
    low: np.ndarray  # per-axis lower bound of the action the policy outputs at the control rate
    high: np.ndarray  # per-axis upper bound (same)
    safe_command: np.ndarray  # what the policy node sends when it cannot trust its input
    # How the commands of one control step become its action: `latest` (the command in force at the
    # step), `mean` (of the commands stamped in [t, t + period): absolute commands faster than the
    # control rate) or `sum` (of those: delta commands), or one of mean / sum per axis (a tuple: delta
    # arm axes with an absolute gripper); mean and sum need alignment.step_source grid.
    aggregate: str | tuple[str, ...] = "latest"

    @property
    def dim(self) -> int:
        return len(self.fields)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CommandSpec):
            return NotImplemented
        return (self.topic, self.type, self.fields, self.names, self.aggregate) == \
            (other.topic, other.type, other.fields, other.names, other.aggregate) \
            and all(np.array_equal(a, b) for a, b in ((self.low, other.low), (self.high, other.high),
                                                       (self.safe_command, other.safe_command)))

    __hash__ = None  # type: ignore[assignment]

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=np.float64), self.low, self.high)


@dataclass(frozen=True)
class SignalSpec:
    """A scalar signal (reward, success, episode index, ...) read from one field of a topic."""

    topic: str
    type: str
    field: str
    name: str | None = None  # expected msg.name[i] when `field` indexes a named array


@dataclass(frozen=True)
class RewardSpec:
    """Where the reward comes from: a topic field, or 1.0 when the success signal is set."""

    source: str
    signal: SignalSpec | None  # None when source == "success"


@dataclass(frozen=True)
class TaskSpec:
    """A validated task spec. Build it with `load_task_spec` or `parse_task_spec`."""

    name: str
    env: EnvSpec
    control_rate_hz: float
    horizon: int
    alignment: AlignmentSpec
    observation: tuple[FeatureSpec, ...]
    command: CommandSpec
    reward: RewardSpec
    success: SignalSpec
    episode: SignalSpec | None  # None: one bag is one episode (`episode: {source: bag}`)
    signals: dict[str, SignalSpec]
    extra_topics: tuple[TopicSpec, ...]
    success_ends_episode: bool
    raw: dict[str, Any] = field(repr=False, compare=False, default_factory=dict)
    source: str = field(compare=False, default="<dict>")
    episode_held: bool = False  # the episode signal is published once per episode, held until it changes

    def timing(self, topic: str) -> TopicTiming:
        """Where `topic`'s messages sit in time: its `alignment.topics` entry, else the defaults
        (alignment.stamp, or `log` for a type without header; tolerance_s; no delay)."""
        given = self.alignment.topics.get(topic)
        if given is not None:
            return given
        stamped = has_stamps(self.topics().get(topic, ""))
        return TopicTiming(self.alignment.stamp if stamped else "log", self.alignment.tolerance_s, 0.0)

    @property
    def obs_dim(self) -> int:
        return sum(f.dim for f in self.observation)

    @property
    def act_dim(self) -> int:
        return self.command.dim

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return 1.0 / self.control_rate_hz

    @property
    def feature_names(self) -> list[str]:
        """One name per scalar of the observation vector, e.g. `robot0_eef_pos[0]`."""
        return [n for f in self.observation for n in f.feature_names]

    @property
    def action_names(self) -> list[str]:
        if self.command.names is not None:
            return list(self.command.names)
        return [f"action[{i}]" for i in range(self.act_dim)]

    @cached_property
    def feature_slices(self) -> dict[str, slice]:
        """Feature name -> its slice of the observation vector (features concatenated in spec order).

        The one place the offsets are computed; computed once per spec (treat the dict as read-only).
        """
        out: dict[str, slice] = {}
        start = 0
        for f in self.observation:
            out[f.name] = slice(start, start + f.dim)
            start += f.dim
        return out

    @cached_property
    def observation_layout(self) -> dict[str, TopicLayout]:
        """Observation topic -> its features and their positions in the observation vector, topics
        in first-use order (as `observation_topics`; tf and derived features are not read from a
        topic of their own: `tf_layout`, `differences`). Computed once per spec (treat as read-only)."""
        features: dict[str, list[FeatureSpec]] = {}
        for f in self.observation:
            if f.kind == "topic":
                features.setdefault(f.topic, []).append(f)
        slices = self.feature_slices
        return {
            topic: TopicLayout(topic, feats[0].type, tuple(feats),
                               tuple(i for f in feats for i in range(slices[f.name].start, slices[f.name].stop)))
            for topic, feats in features.items()
        }

    @cached_property
    def tf_layout(self) -> dict[tuple[str, str], TfLayout]:
        """(parent, child) -> the tf features of that chain and their positions, chains in first-use
        order. Computed once per spec (treat as read-only)."""
        features: dict[tuple[str, str], list[FeatureSpec]] = {}
        for f in self.observation:
            if f.tf is not None:
                features.setdefault(f.tf, []).append(f)
        slices = self.feature_slices
        return {
            frames: TfLayout(frames[0], frames[1], tuple(feats),
                             tuple(TRANSFORM_FIELDS.index(p) for f in feats for p in f.fields),
                             tuple(i for f in feats for i in range(slices[f.name].start, slices[f.name].stop)))
            for frames, feats in features.items()
        }

    @cached_property
    def differences(self) -> tuple[tuple[slice, slice, slice], ...]:
        """(this block, a, b) slices of each derived `difference: [a, b]` block, in spec order."""
        slices = self.feature_slices
        return tuple((slices[f.name], slices[f.difference[0]], slices[f.difference[1]])
                     for f in self.observation if f.difference is not None)

    @property
    def observation_streams(self) -> list[str]:
        """The observation's input streams, in the order the converter and the policy node hold them:
        the observation topics (`observation_layout`), then one stream per tf chain (`tf_layout`)."""
        return [*self.observation_layout, *(chain.stream for chain in self.tf_layout.values())]

    @property
    def observation_topics(self) -> dict[str, str]:
        """Topic -> type of the topics observation features are read from, in first-use order (tf
        features come from `tf_topics`, derived ones from other features)."""
        out: dict[str, str] = {}
        for f in self.observation:
            if f.kind == "topic":
                out.setdefault(f.topic, f.type)
        return out

    @property
    def tf_topics(self) -> dict[str, str]:
        """/tf and /tf_static -> their type when a feature is a tf lookup, else empty."""
        return {TF_TOPIC: TF_TYPE, TF_STATIC_TOPIC: TF_TYPE} if self.tf_layout else {}

    def topics(self) -> dict[str, str]:
        """Every topic the spec names (what the recorder records): topic -> type."""
        out = dict(self.observation_topics)
        out.update(self.tf_topics)
        out.setdefault(self.command.topic, self.command.type)
        sigs = [self.success, *([self.episode] if self.episode is not None else []), *self.signals.values()]
        if self.reward.signal is not None:
            sigs.insert(0, self.reward.signal)
        for s in sigs:
            out.setdefault(s.topic, s.type)
        for t in self.extra_topics:
            out.setdefault(t.topic, t.type)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The spec as loaded (plain data), e.g. to embed in a dataset's attributes."""
        return json.loads(json.dumps(self.raw))

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def fingerprint(self) -> str:
        """sha256 of the contract part (features, command, rate): equal specs, equal policies."""
        contract = {
            # tf frames / difference operands only where set: older specs keep their fingerprints
            "observation": [[f.topic, f.type, list(f.fields)]
                            + ([list(f.tf)] if f.tf is not None else [])
                            + ([list(f.difference)] if f.difference is not None else [])
                            for f in self.observation],
            "command": [self.command.topic, self.command.type, list(self.command.fields),
                        self.command.low.tolist(), self.command.high.tolist()],
            "control_rate_hz": self.control_rate_hz,
        }
        if self.command.aggregate != "latest":  # a mean and a sum of one stream are different actions
            contract["command_aggregate"] = self.command.aggregate  # a tuple: a list in the JSON
        return hashlib.sha256(json.dumps(contract, sort_keys=True).encode()).hexdigest()


# --------------------------------------------------------------------------------------------
# Message-definition checks (rosbags typestore: the Jazzy definitions, no ROS install needed)
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=1)
def _typestore():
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
            (elem_type, elem_details), bound = details
            if index is None:
                raise ValueError(f"{current}.{name} is an array: index it, e.g. {name}[0]")
            if nodetype == Nodetype.ARRAY and index >= bound:
                raise ValueError(f"{current}.{name} has {bound} elements, index {index} is out of range")
            nodetype, details = elem_type, elem_details
        elif index is not None:
            raise ValueError(f"{current}.{name} is not an array; drop the [{index}]")
        if nodetype == Nodetype.BASE:
            base = details[0]
            if not last:
                raise ValueError(f"{current}.{name} is a {base}, it has no sub-field (path {path!r})")
            if base not in _NUMERIC_BASE_TYPES:
                raise ValueError(f"{current}.{name} is a {base}, not a number (path {path!r})")
            return base
        if nodetype == Nodetype.NAME:
            if last:
                sub = ", ".join(n for n, _ in store.fielddefs[details][1])
                raise ValueError(
                    f"{current}.{name} is a {details} message, not a number: pick one of its "
                    f"fields ({sub})")
            current = details
            continue
        raise ValueError(f"{current}.{name}: unsupported field kind {nodetype}")
    raise ValueError(f"empty field path {path!r}")  # pragma: no cover


def has_header(msgtype: str) -> bool:
    fields = dict(_typestore().fielddefs[msgtype][1])
    return "header" in fields and fields["header"][1] == "std_msgs/msg/Header"


def has_stamps(msgtype: str) -> bool:
    """A type whose messages carry header stamps: a header, or tf's per-transform headers."""
    return msgtype == TF_TYPE or has_header(msgtype)


# --------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------


class _Ctx:
    """Builds error messages that name the file and the entry."""

    def __init__(self, source: str) -> None:
        self.source = source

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
            value = float(value)  # accept int where a float is expected
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool) and kind in (int, float)):
            want = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise self.fail(f"{entry}.{key}" if entry else key,
                            f"expected {want}, got {value!r}")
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

    def topic(self, value: Any, entry: str) -> str:
        if not isinstance(value, str) or not re.match(r"^/?[A-Za-z_][A-Za-z0-9_/]*$", value) or "//" in value \
                or value.endswith("/"):
            raise self.fail(entry, f"bad topic name {value!r}", "use a ROS topic name like /fdq/eef_pose")
        return value if value.startswith("/") else "/" + value


def _vector(ctx: _Ctx, value: Any, dim: int, entry: str) -> np.ndarray:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        arr = np.full(dim, float(value))
    elif isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        if len(value) != dim:
            raise ctx.fail(entry, f"has {len(value)} values but the command has {dim} fields",
                           f"give one number or {dim} numbers")
        arr = np.asarray(value, dtype=np.float64)
    else:
        raise ctx.fail(entry, f"expected a number or a list of {dim} numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ctx.fail(entry, f"must be finite, got {value!r}")
    return arr


def _names_for(ctx: _Ctx, d: dict, fields: list[str], entry: str) -> tuple[str, ...] | None:
    names = d.get("names")
    if names is None:
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ctx.fail(f"{entry}.names", f"expected a list of strings, got {names!r}")
    if len(names) != len(fields):
        raise ctx.fail(f"{entry}.names", f"has {len(names)} names for {len(fields)} fields",
                       "give one name per field")
    if len(set(names)) != len(names):
        raise ctx.fail(f"{entry}.names", f"names repeat: {names}")
    return tuple(names)


def _aggregate(ctx: _Ctx, value: str | list, dim: int) -> str | tuple[str, ...]:
    """`command.aggregate`: one mode for the whole command, or mean / sum per axis (a list of `dim`)."""
    modes = [value] if isinstance(value, str) else value
    if isinstance(value, list) and len(value) != dim:
        raise ctx.fail("command.aggregate", f"has {len(value)} entries but the command has {dim} fields",
                       f"give one of {_AGGREGATES}, or one of mean / sum per field")
    for m in modes:
        if m not in _AGGREGATES:
            raise ctx.fail("command.aggregate", f"is {m!r}", f"use one of {_AGGREGATES}")
    if len(set(modes)) > 1 and "latest" in modes:
        raise ctx.fail("command.aggregate", f"{modes} mixes latest with mean / sum: latest takes a whole command "
                       "(the one in force at the step)", "per axis give mean or sum (e.g. sum for delta axes, "
                       "mean for an absolute gripper)")
    return modes[0] if len(set(modes)) == 1 else tuple(modes)


def _signal(ctx: _Ctx, d: Any, entry: str) -> SignalSpec:
    topic = ctx.topic(ctx.get(d, "topic", entry, str), f"{entry}.topic")
    msgtype = ctx.msgtype(ctx.get(d, "type", entry, str), f"{entry}.type")
    path = ctx.path(msgtype, ctx.get(d, "field", entry, str), f"{entry}.field")
    name = ctx.get(d, "name", entry, str, None)
    return SignalSpec(topic, msgtype, path, name)


def parse_task_spec(data: Any, source: str = "<dict>") -> TaskSpec:
    """Validate a spec given as plain data (e.g. from a dataset's attributes); raises TaskSpecError."""
    ctx = _Ctx(source)
    if not isinstance(data, dict):
        raise ctx.fail("top level", f"expected a mapping, got {type(data).__name__}",
                       "the file must be a YAML mapping (see docs/task_spec.md)")
    known = {"schema_version", "name", "description", "env", "control_rate_hz", "horizon", "alignment",
             "observation", "command", "reward", "success", "episode", "signals", "extra_topics",
             "success_ends_episode", "robomimic"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ctx.fail(", ".join(unknown), "unknown key(s)", f"remove them; known keys: {', '.join(sorted(known))}")
    version = ctx.get(data, "schema_version", "", int, SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise ctx.fail("schema_version", f"is {version}, this code reads {SCHEMA_VERSION}")

    name = ctx.get(data, "name", "", str)
    if not _TASK_NAME.fullmatch(name):
        # The name becomes file names (the evaluator's per-worker spec files, run folders): never a path
        raise ctx.fail("name", f"{name!r} is not a task name",
                       "use letters, digits, '_', '-' and '.', starting with a letter or digit (no '/')")
    e = ctx.get(data, "env", "", dict)
    env = EnvSpec(
        suite=ctx.get(e, "suite", "env", str),
        name=ctx.get(e, "name", "env", str),
        robot=ctx.get(e, "robot", "env", str, "Panda"),
        controller=ctx.get(e, "controller", "env", str, "OSC_POSE"),
        reward_shaping=ctx.get(e, "reward_shaping", "env", bool, True),
        options=ctx.get(e, "options", "env", dict, {}),
    )
    rate = ctx.get(data, "control_rate_hz", "", float)
    if not (np.isfinite(rate) and 0.0 < rate <= 10000.0):
        raise ctx.fail("control_rate_hz", f"must be in (0, 10000], got {rate}")
    horizon = ctx.get(data, "horizon", "", int)
    if horizon < 1:
        raise ctx.fail("horizon", f"must be >= 1, got {horizon}")

    a = ctx.get(data, "alignment", "", dict, {})
    extra = set(a) - {"stamp", "tolerance_s", "step_source", "topics", "gap_s"}
    if extra:
        raise ctx.fail("alignment", f"unknown key(s) {sorted(extra)}", "remove them (see docs/task_spec.md)")
    gap = ctx.get(a, "gap_s", "alignment", float, None) if a.get("gap_s") is not None else None
    alignment = AlignmentSpec(
        stamp=ctx.get(a, "stamp", "alignment", str, "header"),
        tolerance_s=ctx.get(a, "tolerance_s", "alignment", float, 0.5 / rate),
        step_source=ctx.get(a, "step_source", "alignment", str, "command"),
        gap_s=gap,
    )
    if gap is not None and not gap > 1.0 / rate:
        raise ctx.fail("alignment.gap_s", f"is {gap}, must be longer than one control period ({1.0 / rate:.4g} s)")
    if alignment.stamp not in _STAMP_MODES:
        raise ctx.fail("alignment.stamp", f"is {alignment.stamp!r}", f"use one of {_STAMP_MODES}")
    if alignment.step_source not in _STEP_SOURCES:
        raise ctx.fail("alignment.step_source", f"is {alignment.step_source!r}", f"use one of {_STEP_SOURCES}")
    if not (0.0 < alignment.tolerance_s < 1.0 / rate):
        raise ctx.fail("alignment.tolerance_s", f"is {alignment.tolerance_s}, must be in (0, one control period "
                       f"= {1.0 / rate:.4g} s)", "half a period is a good value")

    obs_list = ctx.get(data, "observation", "", list)
    if not obs_list:
        raise ctx.fail("observation", "is empty", "list at least one feature")
    features: list[FeatureSpec] = []
    topic_types: dict[str, str] = {}

    def claim(topic: str, msgtype: str, entry: str) -> None:
        if topic_types.setdefault(topic, msgtype) != msgtype:
            raise ctx.fail(entry, f"topic {topic} is given type {msgtype} here but {topic_types[topic]} elsewhere",
                           "one topic has one type")

    seen_names: set[str] = set()
    for i, f in enumerate(obs_list):
        entry = f"observation[{i}]"
        fname = ctx.get(f, "name", entry, str)
        entry = f"observation[{i}] ({fname})"
        if fname in seen_names:
            raise ctx.fail(entry, f"feature name {fname!r} repeats", "feature names must be unique")
        seen_names.add(fname)
        if "difference" in f:
            features.append(_difference_feature(ctx, f, fname, entry))
            continue
        tf_frames = _tf_frames(ctx, f, entry) if "tf" in f else None
        if tf_frames is not None:
            topic, msgtype, path_type = TF_TOPIC, TF_TYPE, TRANSFORM_TYPE
            claim(TF_TOPIC, TF_TYPE, f"{entry}.tf")
            claim(TF_STATIC_TOPIC, TF_TYPE, f"{entry}.tf")
        else:
            topic = ctx.topic(ctx.get(f, "topic", entry, str), f"{entry}.topic")
            msgtype = path_type = ctx.msgtype(ctx.get(f, "type", entry, str), f"{entry}.type")
            claim(topic, msgtype, f"{entry}.type")
        fields = ctx.get(f, "fields", entry, list)
        if not fields:
            raise ctx.fail(f"{entry}.fields", "is empty", "list at least one field path")
        for j, p in enumerate(fields):
            ctx.path(path_type, p, f"{entry}.fields[{j}]")
        if "dim" in f and f["dim"] != len(fields):
            raise ctx.fail(f"{entry}.dim", f"says {f['dim']} but {len(fields)} fields are listed",
                           "make dim match the fields (or drop dim)")
        allowed = {"name", "tf", "fields", "dim"} if tf_frames is not None else \
            {"name", "topic", "type", "fields", "names", "dim"}
        extra = set(f) - allowed
        if extra:
            fix = "a tf feature takes name, tf, fields (the topic is /tf)" if tf_frames is not None else "remove them"
            raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}", fix)
        names = _names_for(ctx, f, fields, entry) if tf_frames is None else None
        features.append(FeatureSpec(fname, topic, msgtype, tuple(fields), names, tf=tf_frames))
    _check_differences(ctx, features)
    _check_robomimic(ctx, data.get("robomimic"), [f.name for f in features])

    c = ctx.get(data, "command", "", dict)
    extra = set(c) - {"topic", "type", "fields", "names", "dim", "low", "high", "safe_command", "aggregate"}
    if extra:
        raise ctx.fail("command", f"unknown key(s) {sorted(extra)}", "remove them (see docs/task_spec.md)")
    ctopic = ctx.topic(ctx.get(c, "topic", "command", str), "command.topic")
    ctype = ctx.msgtype(ctx.get(c, "type", "command", str), "command.type")
    if ctopic in {f.topic for f in features}:
        raise ctx.fail("command.topic", f"{ctopic} is also an observation topic", "give the command its own topic")
    claim(ctopic, ctype, "command.type")
    cfields = ctx.get(c, "fields", "command", list)
    if not cfields:
        raise ctx.fail("command.fields", "is empty")
    for j, p in enumerate(cfields):
        ctx.path(ctype, p, f"command.fields[{j}]")
    if "dim" in c and c["dim"] != len(cfields):
        raise ctx.fail("command.dim", f"says {c['dim']} but {len(cfields)} fields are listed")
    cdim = len(cfields)
    low = _vector(ctx, ctx.get(c, "low", "command", (int, float, list)), cdim, "command.low")
    high = _vector(ctx, ctx.get(c, "high", "command", (int, float, list)), cdim, "command.high")
    if np.any(low >= high):
        raise ctx.fail("command.low/high", f"low must be < high on every axis (low={low.tolist()}, "
                       f"high={high.tolist()})", "swap or fix the bounds")
    safe = _vector(ctx, ctx.get(c, "safe_command", "command", (int, float, list), 0.0), cdim, "command.safe_command")
    if np.any(safe < low) or np.any(safe > high):
        raise ctx.fail("command.safe_command", f"{safe.tolist()} is outside [low, high]",
                       "pick a safe command within the bounds")
    aggregate = _aggregate(ctx, ctx.get(c, "aggregate", "command", (str, list), "latest"), cdim)
    if aggregate != "latest" and alignment.step_source != "grid":
        raise ctx.fail("command.aggregate", f"{aggregate if isinstance(aggregate, str) else 'mean / sum'} needs "
                       f"alignment.step_source: grid (with step_source: {alignment.step_source} every command "
                       "is a step of its own)", "set alignment.step_source: grid, or command.aggregate: latest")
    command = CommandSpec(ctopic, ctype, tuple(cfields), _names_for(ctx, c, cfields, "command"), low, high, safe,
                          aggregate)

    r = ctx.get(data, "reward", "", dict)
    rsource = ctx.get(r, "source", "reward", str, "topic")
    if rsource not in _REWARD_SOURCES:
        raise ctx.fail("reward.source", f"is {rsource!r}", f"use one of {_REWARD_SOURCES}")
    reward = RewardSpec(rsource, _signal(ctx, r, "reward") if rsource == "topic" else None)
    success = _signal(ctx, ctx.get(data, "success", "", dict), "success")
    e_raw = ctx.get(data, "episode", "", dict)
    e_source = ctx.get(e_raw, "source", "episode", str, "topic")
    if e_source not in ("topic", "bag"):
        raise ctx.fail("episode.source", f"is {e_source!r}", "use topic (an episode index signal) or bag "
                       "(one bag is one episode)")
    episode = _signal(ctx, {k: v for k, v in e_raw.items() if k != "source"}, "episode") \
        if e_source == "topic" else None
    if e_source == "bag" and set(e_raw) - {"source"}:
        raise ctx.fail("episode", "source: bag takes no other keys", "remove them")
    episode_held = ctx.get(e_raw, "held", "episode", bool, False) if episode is not None else True
    signals = {}
    for key, s in ctx.get(data, "signals", "", dict, {}).items():
        signals[str(key)] = _signal(ctx, s, f"signals.{key}")
    for sname, s in [("reward", reward.signal), ("success", success), ("episode", episode), *signals.items()]:
        if s is not None:
            claim(s.topic, s.type, f"{sname}.type")

    extras = []
    for i, t in enumerate(ctx.get(data, "extra_topics", "", list, [])):
        topic = ctx.topic(ctx.get(t, "topic", f"extra_topics[{i}]", str), f"extra_topics[{i}].topic")
        msgtype = ctx.msgtype(ctx.get(t, "type", f"extra_topics[{i}]", str), f"extra_topics[{i}].type")
        claim(topic, msgtype, f"extra_topics[{i}].type")
        extras.append(TopicSpec(topic, msgtype))

    timings = _topic_timings(ctx, a, alignment, topic_types, rate, horizon, {f.topic for f in features})
    return TaskSpec(
        name=name, env=env, control_rate_hz=rate, horizon=horizon,
        alignment=dataclasses.replace(alignment, topics=timings),
        observation=tuple(features), command=command, reward=reward, success=success, episode=episode,
        signals=signals, extra_topics=tuple(extras),
        success_ends_episode=ctx.get(data, "success_ends_episode", "", bool, True),
        raw=json.loads(json.dumps(data)), source=source, episode_held=episode_held,
    )


def _check_robomimic(ctx: _Ctx, block: Any, names: list[str]) -> None:
    """The optional `robomimic` block (robomimic low-dim key -> the features it holds, in order; read by
    fdq_core.data.robomimic_spec): each feature named once, and only features of this spec."""
    if block is None:
        return
    if not isinstance(block, dict) or not all(isinstance(v, list) and v for v in block.values()):
        raise ctx.fail("robomimic", "must map each robomimic key to a list of feature names",
                       "e.g. object: [cube_pos, cube_quat, gripper_to_cube_pos]")
    listed = [str(n) for v in block.values() for n in v]
    unknown = [n for n in listed if n not in names]
    twice = sorted({n for n in listed if listed.count(n) > 1})
    if unknown or twice:
        raise ctx.fail("robomimic", f"names {unknown} (not features of this spec)" if unknown
                       else f"names {twice} more than once", f"use each of {names} once")


def _tf_frames(ctx: _Ctx, f: dict[str, Any], entry: str) -> tuple[str, str]:
    """`tf: {parent: P, child: C}` -> (P, C): the pose of frame C in frame P, looked up in tf."""
    t = ctx.get(f, "tf", entry, dict)
    extra = set(t) - {"parent", "child"}
    if extra:
        raise ctx.fail(f"{entry}.tf", f"unknown key(s) {sorted(extra)}", "give parent and child frames")
    parent = ctx.get(t, "parent", f"{entry}.tf", str)
    child = ctx.get(t, "child", f"{entry}.tf", str)
    for key, frame in (("parent", parent), ("child", child)):
        if not frame or frame.startswith("/") or frame.strip() != frame:
            raise ctx.fail(f"{entry}.tf.{key}", f"bad frame id {frame!r}",
                           "use the frame_id as tf publishes it, e.g. panda_hand (no leading /)")
    if parent == child:
        raise ctx.fail(f"{entry}.tf", f"parent and child are both {parent!r}", "a pose needs two different frames")
    return parent, child


def _difference_feature(ctx: _Ctx, f: dict[str, Any], fname: str, entry: str) -> FeatureSpec:
    """`difference: [a, b]`: a derived block, feature a minus feature b (checked once all are read)."""
    pair = ctx.get(f, "difference", entry, list)
    if len(pair) != 2 or not all(isinstance(x, str) for x in pair):
        raise ctx.fail(f"{entry}.difference", f"is {pair!r}", "name two features: [a, b] gives a - b")
    extra = set(f) - {"name", "difference", "dim"}
    if extra:
        raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}",
                       "a derived feature takes name and difference only (its values come from the two features)")
    return FeatureSpec(fname, "", "", (), None, difference=(pair[0], pair[1]))


def _check_differences(ctx: _Ctx, features: list[FeatureSpec]) -> None:
    """Resolve each `difference: [a, b]` against the features read from topics or tf (in place)."""
    by_name = {f.name: f for f in features}
    for i, f in enumerate(features):
        if f.difference is None:
            continue
        entry = f"observation[{i}] ({f.name}).difference"
        dims = []
        for operand in f.difference:
            other = by_name.get(operand)
            if other is None:
                raise ctx.fail(entry, f"no feature named {operand!r}",
                               f"use two of {', '.join(n for n, g in by_name.items() if g.difference is None)}")
            if other.difference is not None:
                raise ctx.fail(entry, f"{operand!r} is itself derived",
                               "take the difference of features read from topics or tf")
            dims.append(other.dim)
        if dims[0] != dims[1]:
            raise ctx.fail(entry, f"{f.difference[0]!r} has {dims[0]} values, {f.difference[1]!r} {dims[1]}",
                           "subtract blocks of the same size")
        # Its "fields" name what each value is (the fingerprint and dim read them).
        fields = tuple(f"{f.difference[0]}[{k}] - {f.difference[1]}[{k}]" for k in range(dims[0]))
        features[i] = dataclasses.replace(f, fields=fields)


def _topic_timings(ctx: _Ctx, a: dict[str, Any], alignment: AlignmentSpec, topic_types: dict[str, str],
                   rate: float, horizon: int, observation_topics: set[str]) -> dict[str, TopicTiming]:
    """`alignment.topics`: per-topic stamp source, freshness window and delay, checked against the
    topics the spec names and their types."""
    out: dict[str, TopicTiming] = {}
    for topic, d in ctx.get(a, "topics", "alignment", dict, {}).items():
        entry = f"alignment.topics.{topic}"
        if topic not in topic_types:
            raise ctx.fail(entry, f"{topic} is not a topic of this spec",
                           f"use one of {', '.join(sorted(topic_types))}")
        if not isinstance(d, dict):
            raise ctx.fail(entry, f"expected a mapping, got {type(d).__name__}", "e.g. {max_age_s: 0.15}")
        extra = set(d) - {"stamp", "max_age_s", "delay_s"}
        if extra:
            raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}", "use stamp, max_age_s, delay_s")
        stamped = has_stamps(topic_types[topic])
        stamp = ctx.get(d, "stamp", entry, str, alignment.stamp if stamped else "log")
        if stamp not in _STAMP_MODES:
            raise ctx.fail(f"{entry}.stamp", f"is {stamp!r}", f"use one of {_STAMP_MODES}")
        if stamp == "header" and not stamped:
            raise ctx.fail(f"{entry}.stamp", f"{topic_types[topic]} has no header stamp",
                           "use stamp: log (the receive time), or a stamped type")
        max_age = ctx.get(d, "max_age_s", entry, float, alignment.tolerance_s)
        episode_s = horizon / rate
        if not 0.0 < max_age <= episode_s:
            raise ctx.fail(f"{entry}.max_age_s", f"is {max_age}, must be in (0, the longest episode = "
                           f"horizon / control_rate_hz = {episode_s:.4g} s]",
                           "a message older than an episode cannot describe its state")
        delay = ctx.get(d, "delay_s", entry, float, 0.0)
        if topic in observation_topics and delay < 0.0:
            raise ctx.fail(f"{entry}.delay_s", f"is {delay}: an observation cannot count before it was "
                           "received (that would use the future)", "give its latency, >= 0")
        if not abs(delay) < 10.0 / rate:
            raise ctx.fail(f"{entry}.delay_s", f"is {delay}, must be a latency of less than ten control "
                           "periods", "the known latency of the topic, e.g. 0.03")
        out[topic] = TopicTiming(stamp, float(max_age), float(delay))
    return out


# --------------------------------------------------------------------------------------------
# Finding and loading files
# --------------------------------------------------------------------------------------------


def config_dirs() -> list[Path]:
    """Where task specs are looked up by name, first match wins.

    $FDQ_CONFIG_DIR, then config/ next to the package (source checkout / `pip install -e .`,
    which installs no data_files), then share/fdq_ros/config under each ament prefix and under
    sys.prefix (colcon / wheel installs).
    """
    return spec_dirs()  # one list, kept in fdq_core so fdq-train finds specs without ROS


def find_task_spec(path_or_name: str | os.PathLike) -> Path:
    """A spec file path from a path or a task name (`lift` -> config/lift.yaml)."""
    p = Path(path_or_name)
    looks_like_path = p.suffix in (".yaml", ".yml") or len(p.parts) > 1
    if p.is_file():
        return p
    if looks_like_path:
        raise TaskSpecError(f"task spec {p}: file not found -> check the path, or give a task name "
                            f"like 'lift' to look it up in {config_dirs()[1]}")
    tried = []
    for d in config_dirs():
        for ext in (".yaml", ".yml"):
            cand = d / f"{p.name}{ext}"
            tried.append(str(cand))
            if cand.is_file():
                return cand
    available = task_spec_names()
    raise TaskSpecError(f"task spec {str(path_or_name)!r}: no such task; looked in {', '.join(tried[::2])}"
                        f" -> use one of {available or '(none found)'} or give a path to a .yaml file")


def task_spec_names() -> list[str]:
    """The task names `load_task_spec` finds (the .yaml specs in config_dirs()), sorted."""
    return sorted({c.stem for d in config_dirs() if d.is_dir() for c in d.glob("*.yaml") if _looks_like_task_spec(c)})


def _looks_like_task_spec(path: Path) -> bool:
    try:
        data = load_yaml(path.read_text(), str(path))
    except Exception:  # noqa: BLE001 - just for listing
        return False
    return isinstance(data, dict) and "observation" in data and "command" in data


def load_task_spec(path_or_name: str | os.PathLike) -> TaskSpec:
    """Load and validate a task spec from a file path or a task name; raises TaskSpecError."""
    path = find_task_spec(path_or_name)
    try:
        data = load_yaml(path.read_text(), f"task spec {path}")
    except YamlBudgetError as exc:
        raise TaskSpecError(str(exc)) from None
    except yaml.YAMLError as exc:
        raise TaskSpecError(f"task spec {path}: not valid YAML: {exc} -> fix the syntax") from None
    except OSError as exc:
        raise TaskSpecError(f"task spec {path}: cannot read: {exc}") from None
    return parse_task_spec(data, source=str(path))


def with_reward_signal(spec: TaskSpec, signal: str) -> TaskSpec:
    """The spec with its reward taken from one of its named `signals` (e.g. the simulator's shaped
    reward), re-validated, so a dataset's embedded spec says which reward it was labelled with."""
    if signal not in spec.raw.get("signals", {}):
        raise TaskSpecError(f"task '{spec.name}' has no signal {signal!r}; it has {sorted(spec.signals)}")
    raw = copy.deepcopy(spec.raw)
    raw["reward"] = {"source": "topic", **raw["signals"][signal]}
    return parse_task_spec(raw, source=f"{spec.source} (reward: {signal})")
