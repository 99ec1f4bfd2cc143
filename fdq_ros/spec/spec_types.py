"""The task spec as data: the frozen dataclasses `parse_task_spec` builds (TaskSpec and its parts)
and TaskSpecError. The checks that build them are in spec_parser."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import yaml

from fdq_core.errors import FdqError
from fdq_ros.spec.message_defs import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    TRANSFORM_FIELDS,
    has_stamps,
)

__all__ = [
    "AlignmentSpec",
    "CommandPart",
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
    "TopicTiming",
]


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
    max_stamp_skew_s: a header stamp further than this from its topic's typical latency (receive time
        minus stamp) is a lying stamp (a clock step, a driver's bad clock): counted per topic and the
        message placed at its receive time instead (where stamps and receive times share a clock).
    """

    stamp: str = "header"
    tolerance_s: float = 0.025
    step_source: str = "command"
    topics: dict[str, TopicTiming] = field(default_factory=dict)
    gap_s: float | None = None
    max_stamp_skew_s: float = 0.25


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
    frame_id: str | None = None  # the header.frame_id its messages must carry (others are unusable)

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
    def frame_id(self) -> str | None:
        """The frame the topic's messages must be in (its features' `frame_id`; one per topic), or None."""
        return next((f.frame_id for f in self.features if f.frame_id is not None), None)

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
class CommandPart:
    """One command topic: its axes of the action, their bounds and how its messages become a step's
    values. A cell commands the arm and the gripper on separate topics, each of its own type: one
    part each (`command:` as a list in the YAML); the one-topic form is one part."""

    name: str  # the part's name (reports, default axis names)
    topic: str  # the topic it is published on
    type: str  # its message type
    fields: tuple[str, ...]  # field paths, one per action axis
    names: tuple[str, ...] | None  # expected msg name array per axis (JointState name, JointTrajectory joint_names)
    axes: tuple[str, ...]  # the axes' names (the dataset's action_names)
    low: np.ndarray  # per-axis lower bound of the action the policy outputs at the control rate
    high: np.ndarray  # per-axis upper bound (same)
    safe_command: np.ndarray  # what the policy node sends when it cannot trust its input
    # How the commands of one control step become its values: `latest` (the command in force at the
    # step), `mean` (of the commands stamped in [t, t + period): absolute commands faster than the
    # control rate) or `sum` (of those: delta commands), or one of mean / sum per axis (a tuple: delta
    # arm axes with an absolute gripper); mean and sum need alignment.step_source grid.
    aggregate: str | tuple[str, ...] = "latest"
    start: int = 0  # index of its first axis in the action
    frame_id: str | None = None  # header.frame_id of each command built (moveit_servo rejects an empty one)

    @property
    def dim(self) -> int:
        return len(self.fields)

    @property
    def slice(self) -> slice:
        """Its axes' slice of the action vector."""
        return slice(self.start, self.start + self.dim)

    @property
    def stamped(self) -> bool:
        """Its type carries a header stamp (the policy node stamps it; else it is placed by receive time)."""
        return has_stamps(self.type)

    def _key(self) -> tuple:
        return (self.name, self.topic, self.type, self.fields, self.names, self.axes, self.aggregate, self.start,
                self.frame_id)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CommandPart):
            return NotImplemented
        return self._key() == other._key() and all(
            np.array_equal(a, b) for a, b in ((self.low, other.low), (self.high, other.high),
                                              (self.safe_command, other.safe_command)))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class CommandSpec:
    """The action: the command parts concatenated in spec order, bounds per axis (of the action at the
    control rate). `step_part` is the part whose messages make the steps (or set the grid's phase)."""

    parts: tuple[CommandPart, ...]
    step_part: int = 0
    legacy: bool = True  # given as the one-topic mapping (its action names stay `action[i]` without names)

    @property
    def step(self) -> CommandPart:
        """The part whose messages make the steps."""
        return self.parts[self.step_part]

    @property
    def topic(self) -> str:
        """The step part's topic."""
        return self.step.topic

    @property
    def type(self) -> str:
        """The step part's message type."""
        return self.step.type

    @property
    def single(self) -> CommandPart:
        """The one part of a one-topic command; a multi-part command raises (the caller must handle parts)."""
        if len(self.parts) != 1:
            raise ValueError(f"the command has {len(self.parts)} parts ({', '.join(p.topic for p in self.parts)}): "
                             "handle each part")
        return self.parts[0]

    @property
    def fields(self) -> tuple[str, ...]:
        return self.single.fields

    @property
    def names(self) -> tuple[str, ...] | None:
        return self.single.names

    @property
    def aggregate(self) -> str | tuple[str, ...]:
        """One mode for the whole action, or one per axis (parts with different modes)."""
        modes = [m for p in self.parts for m in ([p.aggregate] * p.dim if isinstance(p.aggregate, str)
                                                  else list(p.aggregate))]
        return modes[0] if len(set(modes)) == 1 else tuple(modes)

    @cached_property
    def low(self) -> np.ndarray:
        return np.concatenate([p.low for p in self.parts])

    @cached_property
    def high(self) -> np.ndarray:
        return np.concatenate([p.high for p in self.parts])

    @cached_property
    def safe_command(self) -> np.ndarray:
        return np.concatenate([p.safe_command for p in self.parts])

    @property
    def dim(self) -> int:
        return sum(p.dim for p in self.parts)

    @property
    def axis_names(self) -> list[str]:
        return [a for p in self.parts for a in p.axes]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CommandSpec):
            return NotImplemented
        return self.parts == other.parts and self.step_part == other.step_part

    __hash__ = None  # type: ignore[assignment]

    def clip(self, action: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=np.float64), self.low, self.high)


EMPTY_TYPE = "std_msgs/msg/Empty"  # a success event with no value: each message sets it
EMPTY_FIELD = "structure_needs_at_least_one_member"  # the one (always 0) field ROS 2 gives an Empty


@dataclass(frozen=True)
class SignalSpec:
    """A scalar signal (reward, success, episode index, ...) read from one field of a topic."""

    topic: str
    type: str
    field: str
    name: str | None = None  # expected msg.name[i] when `field` indexes a named array
    # success only: set when the field equals this value (an enumerated task state such as 0 running,
    # 1 succeeded, 2 failed); None: set when above 0.5, or by every message of a std_msgs/Empty
    value: float | None = None

    def is_set(self, x: float) -> bool:
        """Whether a message whose field reads `x` sets this signal."""
        if self.type == EMPTY_TYPE:
            return True
        return x == self.value if self.value is not None else x > 0.5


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
        """One name per action axis: the parts' axis names (the one-topic form without names: `action[i]`)."""
        cmd = self.command
        if cmd.legacy and cmd.parts[0].names is None:
            return [f"action[{i}]" for i in range(self.act_dim)]
        return cmd.axis_names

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
        for part in self.command.parts:
            out.setdefault(part.topic, part.type)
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
            # tf frames / difference operands / frame ids only where set: older specs keep their fingerprints
            "observation": [[f.topic, f.type, list(f.fields)]
                            + ([list(f.tf)] if f.tf is not None else [])
                            + ([list(f.difference)] if f.difference is not None else [])
                            + ([{"frame_id": f.frame_id}] if f.frame_id is not None else [])
                            for f in self.observation],
            "command": _command_contract(self.command.parts[0]) if len(self.command.parts) == 1
            else [_command_contract(p) for p in self.command.parts],
            "control_rate_hz": self.control_rate_hz,
        }
        if self.command.aggregate != "latest":  # a mean and a sum of one stream are different actions
            agg: Any = self.command.aggregate if len(self.command.parts) == 1 \
                else [p.aggregate for p in self.command.parts]
            contract["command_aggregate"] = agg  # a tuple: a list in the JSON
        return hashlib.sha256(json.dumps(contract, sort_keys=True).encode()).hexdigest()


def _command_contract(part: CommandPart) -> list:
    """A part's share of the fingerprint: what the policy's outputs mean (the one-topic form's entry)."""
    out = [part.topic, part.type, list(part.fields), part.low.tolist(), part.high.tolist()]
    if part.frame_id is not None:  # a twist in base_link and one in the tool frame are different actions
        out.append({"frame_id": part.frame_id})
    return out
