"""Parsing a task spec: plain data (a YAML mapping, a dataset's embedded spec) -> a validated TaskSpec.

One parser per top-level section of the spec (`_parse_env`, `_parse_alignment`,
`_parse_observation`, `_parse_command`, ...); `parse_task_spec` runs them in the order their errors
are reported. Every error is a TaskSpecError naming the file, the entry and the fix.
"""

from __future__ import annotations

import dataclasses
import json
import re
from typing import Any

import numpy as np

from fdq_ros.spec.message_defs import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    TRANSFORM_TYPE,
    _typestore,
    has_stamps,
    name_array_field,
    validate_field_path,
)
from fdq_ros.spec.spec_types import (
    AlignmentSpec,
    CommandPart,
    CommandSpec,
    EnvSpec,
    FeatureSpec,
    RewardSpec,
    SignalSpec,
    TaskSpec,
    TaskSpecError,
    TopicSpec,
    TopicTiming,
)

__all__ = ["SCHEMA_VERSION", "parse_task_spec"]

SCHEMA_VERSION = 1
_TOP_LEVEL_KEYS = {"schema_version", "name", "description", "env", "control_rate_hz", "horizon", "alignment",
                   "observation", "command", "reward", "success", "episode", "signals", "extra_topics",
                   "success_ends_episode", "robomimic"}
_TASK_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")
_STAMP_MODES = ("header", "log")
_STEP_SOURCES = ("command", "grid")
_AGGREGATES = ("latest", "mean", "sum")
_REWARD_SOURCES = ("topic", "success")


class _Ctx:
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


def _names_for(ctx: _Ctx, d: dict, fields: list[str], entry: str, msgtype: str | None = None,
               ) -> tuple[str, ...] | None:
    names = d.get("names")
    if names is None:
        return None
    if msgtype is not None and name_array_field(msgtype) is None:
        raise ctx.fail(f"{entry}.names", f"{msgtype} has no name array to check names against",
                       "drop names (a command part's axis names go in axes:)")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ctx.fail(f"{entry}.names", f"expected a list of strings, got {names!r}")
    if len(names) != len(fields):
        raise ctx.fail(f"{entry}.names", f"has {len(names)} names for {len(fields)} fields",
                       "give one name per field")
    if len(set(names)) != len(names):
        raise ctx.fail(f"{entry}.names", f"names repeat: {names}")
    return tuple(names)


def _aggregate(ctx: _Ctx, value: str | list, dim: int, entry: str = "command.aggregate") -> str | tuple[str, ...]:
    """`command.aggregate`: one mode for the whole command, or mean / sum per axis (a list of `dim`)."""
    modes = [value] if isinstance(value, str) else value
    if isinstance(value, list) and len(value) != dim:
        raise ctx.fail(entry, f"has {len(value)} entries but the command has {dim} fields",
                       f"give one of {_AGGREGATES}, or one of mean / sum per field")
    for m in modes:
        if m not in _AGGREGATES:
            raise ctx.fail(entry, f"is {m!r}", f"use one of {_AGGREGATES}")
    if len(set(modes)) > 1 and "latest" in modes:
        raise ctx.fail(entry, f"{modes} mixes latest with mean / sum: latest takes a whole command "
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
    _check_top_level(ctx, data)
    name = _parse_name(ctx, data)
    env = _parse_env(ctx, data)
    rate = _parse_control_rate(ctx, data)
    horizon = _parse_horizon(ctx, data)
    alignment = _parse_alignment(ctx, data, rate)
    features = _parse_observation(ctx, data)
    _check_robomimic(ctx, data.get("robomimic"), [f.name for f in features])
    command = _parse_command(ctx, data, features, alignment)
    reward = _parse_reward(ctx, data)
    success = _parse_success(ctx, data)
    episode, episode_held = _parse_episode(ctx, data)
    signals = _parse_signals(ctx, data)
    _claim_signal_topics(ctx, reward, success, episode, signals)
    extras = _parse_extra_topics(ctx, data)
    # alignment.topics last: it may name any topic of the spec
    timings = _topic_timings(ctx, data, alignment, rate, horizon, {f.topic for f in features})
    return TaskSpec(
        name=name, env=env, control_rate_hz=rate, horizon=horizon,
        alignment=dataclasses.replace(alignment, topics=timings),
        observation=tuple(features), command=command, reward=reward, success=success, episode=episode,
        signals=signals, extra_topics=extras,
        success_ends_episode=ctx.get(data, "success_ends_episode", "", bool, True),
        raw=json.loads(json.dumps(data)), source=source, episode_held=episode_held,
    )


def _check_top_level(ctx: _Ctx, data: Any) -> None:
    """The file is a mapping of known sections, of the schema version this code reads."""
    if not isinstance(data, dict):
        raise ctx.fail("top level", f"expected a mapping, got {type(data).__name__}",
                       "the file must be a YAML mapping (see docs/task_spec.md)")
    unknown = sorted(set(data) - _TOP_LEVEL_KEYS)
    if unknown:
        raise ctx.fail(", ".join(unknown), "unknown key(s)",
                       f"remove them; known keys: {', '.join(sorted(_TOP_LEVEL_KEYS))}")
    version = ctx.get(data, "schema_version", "", int, SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise ctx.fail("schema_version", f"is {version}, this code reads {SCHEMA_VERSION}")


def _parse_name(ctx: _Ctx, data: dict[str, Any]) -> str:
    """`name`: the task name."""
    name: str = ctx.get(data, "name", "", str)
    if not _TASK_NAME.fullmatch(name):
        # The name becomes file names (the evaluator's per-worker spec files, run folders): never a path
        raise ctx.fail("name", f"{name!r} is not a task name",
                       "use letters, digits, '_', '-' and '.', starting with a letter or digit (no '/')")
    return name


def _parse_env(ctx: _Ctx, data: dict[str, Any]) -> EnvSpec:
    """`env`: which simulator builds the task."""
    e = ctx.get(data, "env", "", dict)
    return EnvSpec(
        suite=ctx.get(e, "suite", "env", str),
        name=ctx.get(e, "name", "env", str),
        robot=ctx.get(e, "robot", "env", str, "Panda"),
        controller=ctx.get(e, "controller", "env", str, "OSC_POSE"),
        reward_shaping=ctx.get(e, "reward_shaping", "env", bool, True),
        options=ctx.get(e, "options", "env", dict, {}),
    )


def _parse_control_rate(ctx: _Ctx, data: dict[str, Any]) -> float:
    """`control_rate_hz`: steps per second."""
    rate: float = ctx.get(data, "control_rate_hz", "", float)
    if not (np.isfinite(rate) and 0.0 < rate <= 10000.0):
        raise ctx.fail("control_rate_hz", f"must be in (0, 10000], got {rate}")
    return rate


def _parse_horizon(ctx: _Ctx, data: dict[str, Any]) -> int:
    """`horizon`: the longest episode, in steps."""
    horizon: int = ctx.get(data, "horizon", "", int)
    if horizon < 1:
        raise ctx.fail("horizon", f"must be >= 1, got {horizon}")
    return horizon


def _parse_alignment(ctx: _Ctx, data: dict[str, Any], rate: float) -> AlignmentSpec:
    """`alignment` but its `topics` (those name topics of every section: `_topic_timings`, last)."""
    a = ctx.get(data, "alignment", "", dict, {})
    extra = set(a) - {"stamp", "tolerance_s", "step_source", "step_part", "topics", "gap_s", "max_stamp_skew_s"}
    if extra:
        raise ctx.fail("alignment", f"unknown key(s) {sorted(extra)}", "remove them (see docs/task_spec.md)")
    gap = ctx.get(a, "gap_s", "alignment", float, None) if a.get("gap_s") is not None else None
    alignment = AlignmentSpec(
        stamp=ctx.get(a, "stamp", "alignment", str, "header"),
        tolerance_s=ctx.get(a, "tolerance_s", "alignment", float, 0.5 / rate),
        step_source=ctx.get(a, "step_source", "alignment", str, "command"),
        gap_s=gap,
        max_stamp_skew_s=ctx.get(a, "max_stamp_skew_s", "alignment", float, 0.25),
    )
    if not 0.0 < alignment.max_stamp_skew_s <= 3600.0:
        raise ctx.fail("alignment.max_stamp_skew_s", f"is {alignment.max_stamp_skew_s}, must be in (0, 3600] s",
                       "a few control periods, e.g. 0.25")
    if gap is not None and not gap > 1.0 / rate:
        raise ctx.fail("alignment.gap_s", f"is {gap}, must be longer than one control period ({1.0 / rate:.4g} s)")
    if alignment.stamp not in _STAMP_MODES:
        raise ctx.fail("alignment.stamp", f"is {alignment.stamp!r}", f"use one of {_STAMP_MODES}")
    if alignment.step_source not in _STEP_SOURCES:
        raise ctx.fail("alignment.step_source", f"is {alignment.step_source!r}", f"use one of {_STEP_SOURCES}")
    if not (0.0 < alignment.tolerance_s < 1.0 / rate):
        raise ctx.fail("alignment.tolerance_s", f"is {alignment.tolerance_s}, must be in (0, one control period "
                       f"= {1.0 / rate:.4g} s)", "half a period is a good value")
    return alignment


def _parse_observation(ctx: _Ctx, data: dict[str, Any]) -> list[FeatureSpec]:
    """`observation`: the features, in the order they make the observation vector."""
    obs_list = ctx.get(data, "observation", "", list)
    if not obs_list:
        raise ctx.fail("observation", "is empty", "list at least one feature")
    features: list[FeatureSpec] = []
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
        else:
            features.append(_read_feature(ctx, f, fname, entry))
    _check_differences(ctx, features)
    return features


def _read_feature(ctx: _Ctx, f: dict[str, Any], fname: str, entry: str) -> FeatureSpec:
    """An observation feature read by field paths: from one topic, or from tf (`tf: {parent, child}`)."""
    tf_frames = _tf_frames(ctx, f, entry) if "tf" in f else None
    if tf_frames is not None:
        topic, msgtype, path_type = TF_TOPIC, TF_TYPE, TRANSFORM_TYPE
        ctx.claim(TF_TOPIC, TF_TYPE, f"{entry}.tf")
        ctx.claim(TF_STATIC_TOPIC, TF_TYPE, f"{entry}.tf")
    else:
        topic = ctx.topic(ctx.get(f, "topic", entry, str), f"{entry}.topic")
        msgtype = path_type = ctx.msgtype(ctx.get(f, "type", entry, str), f"{entry}.type")
        ctx.claim(topic, msgtype, f"{entry}.type")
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
    names = _names_for(ctx, f, fields, entry, msgtype) if tf_frames is None else None
    return FeatureSpec(fname, topic, msgtype, tuple(fields), names, tf=tf_frames)


_PART_KEYS = {"name", "topic", "type", "fields", "names", "axes", "dim", "low", "high", "safe_command", "aggregate"}
_PART_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


def _parse_command(ctx: _Ctx, data: dict[str, Any], features: list[FeatureSpec],
                   alignment: AlignmentSpec) -> CommandSpec:
    """`command`: one mapping (the one-topic form) or a list of parts, one per command topic (an arm
    and a gripper on topics of their own); the action is the parts' fields in list order."""
    c = data.get("command")
    if c is None:
        raise ctx.fail("command", "missing", "add it (see docs/task_spec.md)")
    legacy = isinstance(c, dict)
    if not legacy and not isinstance(c, list):
        raise ctx.fail("command", f"expected a mapping (one command topic) or a list of parts (one per topic), "
                       f"got {type(c).__name__}", "see docs/task_spec.md, 'Commands over several topics'")
    blocks = [c] if legacy else c
    if not blocks:
        raise ctx.fail("command", "is an empty list", "list one part per command topic")
    observed = {f.topic for f in features}
    parts: list[CommandPart] = []
    for i, block in enumerate(blocks):
        part = _command_part(ctx, block, "command" if legacy else f"command[{i}]", legacy, sum(p.dim for p in parts),
                             observed, alignment)
        if part.name in {p.name for p in parts}:
            raise ctx.fail(f"command[{i}].name", f"{part.name!r} repeats", "give each part its own name")
        if part.topic in {p.topic for p in parts}:
            raise ctx.fail(f"command[{i}] ({part.name}).topic",
                           f"{part.topic} is already command[{[p.topic for p in parts].index(part.topic)}]'s",
                           "one topic per part (list a topic's axes in one part)")
        parts.append(part)
    return CommandSpec(tuple(parts), _step_part(ctx, data, parts), legacy)


def _step_part(ctx: _Ctx, data: dict[str, Any], parts: list[CommandPart]) -> int:
    """`alignment.step_part`: the part whose messages make the steps (default: the first)."""
    a = data.get("alignment") or {}
    given = a.get("step_part") if isinstance(a, dict) else None
    if given is None:
        return 0
    names = [p.name for p in parts]
    topics = [p.topic for p in parts]
    if given in names:
        return names.index(given)
    if given in topics:
        return topics.index(given)
    raise ctx.fail("alignment.step_part", f"{given!r} is no command part", f"use one of {names}")


def _command_part(ctx: _Ctx, c: Any, entry: str, legacy: bool, start: int, observed: set[str],
                  alignment: AlignmentSpec) -> CommandPart:
    """One command part: topic, type, fields, bounds, safe command, aggregation, names and axes."""
    if not isinstance(c, dict):
        raise ctx.fail(entry, f"expected a mapping (name, topic, type, fields, low, high), got {c!r}")
    allowed = _PART_KEYS - ({"name"} if legacy else set())
    extra = set(c) - allowed
    if extra:
        raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}", f"a command part takes {', '.join(sorted(allowed))}")
    name = "command" if legacy else ctx.get(c, "name", entry, str)
    if not _PART_NAME.fullmatch(name):
        raise ctx.fail(f"{entry}.name", f"{name!r} is not a part name", "letters, digits and _, e.g. arm, gripper")
    entry = entry if legacy else f"{entry} ({name})"
    ctopic = ctx.topic(ctx.get(c, "topic", entry, str), f"{entry}.topic")
    ctype = ctx.msgtype(ctx.get(c, "type", entry, str), f"{entry}.type")
    if ctopic in observed:
        raise ctx.fail(f"{entry}.topic", f"{ctopic} is also an observation topic", "give the command its own topic")
    ctx.claim(ctopic, ctype, f"{entry}.type")
    cfields = ctx.get(c, "fields", entry, list)
    if not cfields:
        raise ctx.fail(f"{entry}.fields", "is empty", "list one field path per action axis")
    for j, p in enumerate(cfields):
        ctx.path(ctype, p, f"{entry}.fields[{j}]")
    if len(set(cfields)) != len(cfields):
        raise ctx.fail(f"{entry}.fields", f"repeat a field: {cfields}", "one field per axis")
    if "dim" in c and c["dim"] != len(cfields):
        raise ctx.fail(f"{entry}.dim", f"says {c['dim']} but {len(cfields)} fields are listed")
    cdim = len(cfields)
    low = _vector(ctx, ctx.get(c, "low", entry, (int, float, list)), cdim, f"{entry}.low")
    high = _vector(ctx, ctx.get(c, "high", entry, (int, float, list)), cdim, f"{entry}.high")
    if np.any(low >= high):
        raise ctx.fail(f"{entry}.low/high", f"low must be < high on every axis (low={low.tolist()}, "
                       f"high={high.tolist()})", "swap or fix the bounds")
    safe = _vector(ctx, ctx.get(c, "safe_command", entry, (int, float, list), 0.0), cdim, f"{entry}.safe_command")
    if np.any(safe < low) or np.any(safe > high):
        raise ctx.fail(f"{entry}.safe_command", f"{safe.tolist()} is outside [low, high]",
                       "pick a safe command within the bounds")
    aggregate = _aggregate(ctx, ctx.get(c, "aggregate", entry, (str, list), "latest"), cdim, f"{entry}.aggregate")
    if aggregate != "latest" and alignment.step_source != "grid":
        raise ctx.fail(f"{entry}.aggregate", f"{aggregate if isinstance(aggregate, str) else 'mean / sum'} needs "
                       f"alignment.step_source: grid (with step_source: {alignment.step_source} every command "
                       "is a step of its own)", f"set alignment.step_source: grid, or {entry}.aggregate: latest")
    names = _names_for(ctx, c, cfields, entry, ctype)
    axes = _axes(ctx, c, cfields, entry, name, names)
    return CommandPart(name, ctopic, ctype, tuple(cfields), names, axes, low, high, safe, aggregate, start)


def _axes(ctx: _Ctx, c: dict[str, Any], fields: list[str], entry: str, part: str,
          names: tuple[str, ...] | None) -> tuple[str, ...]:
    """A part's axis names: `axes`, else its `names`, else from the field paths (`twist.linear.x` ->
    `linear_x`, a bare `data` -> the part's name, `data[2]` -> `<part>[2]`)."""
    given = c.get("axes")
    if given is not None:
        if not isinstance(given, list) or not all(isinstance(n, str) and n for n in given):
            raise ctx.fail(f"{entry}.axes", f"expected a list of names, got {given!r}")
        if len(given) != len(fields):
            raise ctx.fail(f"{entry}.axes", f"has {len(given)} names for {len(fields)} fields", "one name per field")
        if len(set(given)) != len(given):
            raise ctx.fail(f"{entry}.axes", f"names repeat: {given}")
        return tuple(given)
    if names is not None:
        return names
    out = []
    for path in fields:
        steps = path.split(".")
        last = steps[-1]
        index = re.fullmatch(r"[A-Za-z_]\w*\[(\d+)\]", last)
        if index:
            out.append(f"{part}[{index.group(1)}]")
        elif len(steps) == 1:
            out.append(part)
        else:
            out.append(f"{steps[-2].split('[')[0]}_{last}")
    if len(set(out)) != len(out):  # e.g. two paths ending alike: number them
        out = [f"{part}[{k}]" for k in range(len(fields))]
    return tuple(out)


def _parse_reward(ctx: _Ctx, data: dict[str, Any]) -> RewardSpec:
    """`reward`: a topic field (`source: topic`, the default) or the success signal (`source: success`)."""
    r = ctx.get(data, "reward", "", dict)
    rsource = ctx.get(r, "source", "reward", str, "topic")
    if rsource not in _REWARD_SOURCES:
        raise ctx.fail("reward.source", f"is {rsource!r}", f"use one of {_REWARD_SOURCES}")
    return RewardSpec(rsource, _signal(ctx, r, "reward") if rsource == "topic" else None)


def _parse_success(ctx: _Ctx, data: dict[str, Any]) -> SignalSpec:
    """`success`: the signal that says the task is done."""
    return _signal(ctx, ctx.get(data, "success", "", dict), "success")


def _parse_episode(ctx: _Ctx, data: dict[str, Any]) -> tuple[SignalSpec | None, bool]:
    """`episode`: (the episode index signal or None for `source: bag`, whether it is held)."""
    e_raw = ctx.get(data, "episode", "", dict)
    e_source = ctx.get(e_raw, "source", "episode", str, "topic")
    if e_source not in ("topic", "bag"):
        raise ctx.fail("episode.source", f"is {e_source!r}", "use topic (an episode index signal) or bag "
                       "(one bag is one episode)")
    episode = _signal(ctx, {k: v for k, v in e_raw.items() if k != "source"}, "episode") \
        if e_source == "topic" else None
    if e_source == "bag" and set(e_raw) - {"source"}:
        raise ctx.fail("episode", "source: bag takes no other keys", "remove them")
    episode_held: bool = ctx.get(e_raw, "held", "episode", bool, False) if episode is not None else True
    return episode, episode_held


def _parse_signals(ctx: _Ctx, data: dict[str, Any]) -> dict[str, SignalSpec]:
    """`signals`: further named scalar signals (e.g. the simulator's shaped reward)."""
    signals = {}
    for key, s in ctx.get(data, "signals", "", dict, {}).items():
        signals[str(key)] = _signal(ctx, s, f"signals.{key}")
    return signals


def _claim_signal_topics(ctx: _Ctx, reward: RewardSpec, success: SignalSpec, episode: SignalSpec | None,
                         signals: dict[str, SignalSpec]) -> None:
    """Each signal's topic keeps one type across the spec."""
    for sname, s in [("reward", reward.signal), ("success", success), ("episode", episode), *signals.items()]:
        if s is not None:
            ctx.claim(s.topic, s.type, f"{sname}.type")


def _parse_extra_topics(ctx: _Ctx, data: dict[str, Any]) -> tuple[TopicSpec, ...]:
    """`extra_topics`: topics recorded but not read."""
    extras = []
    for i, t in enumerate(ctx.get(data, "extra_topics", "", list, [])):
        topic = ctx.topic(ctx.get(t, "topic", f"extra_topics[{i}]", str), f"extra_topics[{i}].topic")
        msgtype = ctx.msgtype(ctx.get(t, "type", f"extra_topics[{i}]", str), f"extra_topics[{i}].type")
        ctx.claim(topic, msgtype, f"extra_topics[{i}].type")
        extras.append(TopicSpec(topic, msgtype))
    return tuple(extras)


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


def _topic_timings(ctx: _Ctx, data: dict[str, Any], alignment: AlignmentSpec, rate: float, horizon: int,
                   observation_topics: set[str]) -> dict[str, TopicTiming]:
    """`alignment.topics`: per-topic stamp source, freshness window and delay, checked against the
    topics the spec names and their types (`ctx.topic_types`: read once every section is)."""
    topic_types = ctx.topic_types
    a = ctx.get(data, "alignment", "", dict, {})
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
