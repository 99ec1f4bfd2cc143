"""Parsing a task spec: plain data (a YAML mapping, a dataset's embedded spec) -> a validated TaskSpec.

One parser per top-level section of the spec (`_parse_env`, `_parse_alignment`,
`_parse_observation`, `command_parser.parse_command`, ...; the shared checks: spec_context.Ctx);
`parse_task_spec` runs them in the order their errors
are reported. Every error is a TaskSpecError naming the file, the entry and the fix.
"""

from __future__ import annotations

import dataclasses
import json
import re
from typing import Any

import numpy as np

from fdq_ros.spec.command_parser import parse_command
from fdq_ros.spec.message_defs import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    TRANSFORM_TYPE,
    has_stamps,
)
from fdq_ros.spec.spec_context import Ctx, frame_id_for, names_for, short
from fdq_ros.spec.spec_types import (
    EMPTY_FIELD,
    EMPTY_TYPE,
    AlignmentSpec,
    EnvSpec,
    FeatureSpec,
    RewardSpec,
    SignalSpec,
    TaskSpec,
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
_REWARD_SOURCES = ("topic", "success")
_MAX_HORIZON = 1_000_000_000  # steps


def _signal(ctx: Ctx, d: Any, entry: str, more: tuple[str, ...] = ()) -> SignalSpec:
    _known_keys(ctx, d, entry, ("topic", "type", "field", "name", *more))
    topic = ctx.topic(ctx.get(d, "topic", entry, str), f"{entry}.topic")
    msgtype = ctx.msgtype(ctx.get(d, "type", entry, str), f"{entry}.type")
    path = ctx.path(msgtype, ctx.get(d, "field", entry, str), f"{entry}.field")
    name = ctx.get(d, "name", entry, str, None)
    return SignalSpec(topic, msgtype, path, name)


def _known_keys(ctx: Ctx, d: Any, entry: str, known: tuple[str, ...]) -> None:
    """A mapping entry holds only the keys it takes."""
    if isinstance(d, dict) and set(d) - set(known):
        raise ctx.fail(entry, f"unknown key(s) {sorted(map(str, set(d) - set(known)))}", f"it takes {', '.join(known)}")


def parse_task_spec(data: Any, source: str = "<dict>") -> TaskSpec:
    """Validate a spec given as plain data (e.g. from a dataset's attributes); raises TaskSpecError."""
    ctx = Ctx(source)
    _check_top_level(ctx, data)
    name = _parse_name(ctx, data)
    env = _parse_env(ctx, data)
    rate = _parse_control_rate(ctx, data)
    horizon = _parse_horizon(ctx, data)
    alignment = _parse_alignment(ctx, data, rate)
    features = _parse_observation(ctx, data)
    _check_robomimic(ctx, data.get("robomimic"), [f.name for f in features])
    command = parse_command(ctx, data, features, alignment)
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
        raw=json.loads(json.dumps(data, default=str)), source=source, episode_held=episode_held,
    )


def _check_top_level(ctx: Ctx, data: Any) -> None:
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


def _parse_name(ctx: Ctx, data: dict[str, Any]) -> str:
    """`name`: the task name."""
    name: str = ctx.get(data, "name", "", str)
    if not _TASK_NAME.fullmatch(name):
        # The name becomes file names (the evaluator's per-worker spec files, run folders): never a path
        raise ctx.fail("name", f"{name!r} is not a task name",
                       "use letters, digits, '_', '-' and '.', starting with a letter or digit (no '/')")
    return name


def _parse_env(ctx: Ctx, data: dict[str, Any]) -> EnvSpec:
    """`env`: which simulator builds the task."""
    e = ctx.get(data, "env", "", dict)
    _known_keys(ctx, e, "env", ("suite", "name", "robot", "controller", "reward_shaping", "options"))
    return EnvSpec(
        suite=ctx.get(e, "suite", "env", str),
        name=ctx.get(e, "name", "env", str),
        robot=ctx.get(e, "robot", "env", str, "Panda"),
        controller=ctx.get(e, "controller", "env", str, "OSC_POSE"),
        reward_shaping=ctx.get(e, "reward_shaping", "env", bool, True),
        options=ctx.get(e, "options", "env", dict, {}),
    )


def _parse_control_rate(ctx: Ctx, data: dict[str, Any]) -> float:
    """`control_rate_hz`: steps per second."""
    rate: float = ctx.get(data, "control_rate_hz", "", float)
    if not (np.isfinite(rate) and 0.0 < rate <= 10000.0):
        raise ctx.fail("control_rate_hz", f"must be in (0, 10000], got {rate}")
    return rate


def _parse_horizon(ctx: Ctx, data: dict[str, Any]) -> int:
    """`horizon`: the longest episode, in steps."""
    horizon: int = ctx.get(data, "horizon", "", int)
    if horizon < 1:
        raise ctx.fail("horizon", f"must be >= 1, got {short(horizon)}")
    if horizon > _MAX_HORIZON:  # horizon / control_rate_hz would overflow a float
        raise ctx.fail("horizon", f"must be at most {_MAX_HORIZON} steps, got {short(horizon)}")
    return horizon


def _parse_alignment(ctx: Ctx, data: dict[str, Any], rate: float) -> AlignmentSpec:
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
    if gap is not None and not 1.0 / rate < gap < np.inf:
        raise ctx.fail("alignment.gap_s", f"is {gap}, must be finite and longer than one control period ({1.0 / rate:.4g} s)")
    if alignment.stamp not in _STAMP_MODES:
        raise ctx.fail("alignment.stamp", f"is {alignment.stamp!r}", f"use one of {_STAMP_MODES}")
    if alignment.step_source not in _STEP_SOURCES:
        raise ctx.fail("alignment.step_source", f"is {alignment.step_source!r}", f"use one of {_STEP_SOURCES}")
    if not (0.0 < alignment.tolerance_s < 1.0 / rate):
        raise ctx.fail("alignment.tolerance_s", f"is {alignment.tolerance_s}, must be in (0, one control period "
                       f"= {1.0 / rate:.4g} s)", "half a period is a good value")
    return alignment


def _parse_observation(ctx: Ctx, data: dict[str, Any]) -> list[FeatureSpec]:
    """`observation`: the features, in the order they make the observation vector."""
    obs_list = ctx.get(data, "observation", "", list)
    if not obs_list:
        raise ctx.fail("observation", "is empty", "list at least one feature")
    features: list[FeatureSpec] = []
    seen_names: set[str] = set()
    for i, f in enumerate(obs_list):
        entry = f"observation[{i}]"
        fname = ctx.get(f, "name", entry, str)
        if not fname.strip():
            raise ctx.fail(f"{entry}.name", f"{fname!r} is empty", "name the feature (its values are named after it)")
        entry = f"observation[{i}] ({fname})"
        if fname in seen_names:
            raise ctx.fail(entry, f"feature name {fname!r} repeats", "feature names must be unique")
        seen_names.add(fname)
        if "difference" in f:
            features.append(_difference_feature(ctx, f, fname, entry))
        else:
            features.append(_read_feature(ctx, f, fname, entry))
    _check_differences(ctx, features)
    _check_frames(ctx, features)
    return features


def _check_frames(ctx: Ctx, features: list[FeatureSpec]) -> None:
    """One `frame_id` per topic: its messages are read in one call, so they are checked once."""
    frames: dict[str, str] = {}
    for i, f in enumerate(features):
        if f.frame_id is not None and frames.setdefault(f.topic, f.frame_id) != f.frame_id:
            raise ctx.fail(f"observation[{i}] ({f.name}).frame_id",
                           f"is {f.frame_id!r}, another feature of {f.topic} says {frames[f.topic]!r}",
                           "one topic's messages are in one frame: give the same frame_id")


def _read_feature(ctx: Ctx, f: dict[str, Any], fname: str, entry: str) -> FeatureSpec:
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
        {"name", "topic", "type", "fields", "names", "dim", "frame_id"}
    extra = set(f) - allowed
    if extra:
        fix = "a tf feature takes name, tf, fields (the topic is /tf)" if tf_frames is not None else "remove them"
        raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}", fix)
    names = names_for(ctx, f, fields, entry, msgtype) if tf_frames is None else None
    frame_id = frame_id_for(ctx, f, entry, msgtype) if tf_frames is None else None
    return FeatureSpec(fname, topic, msgtype, tuple(fields), names, tf=tf_frames, frame_id=frame_id)


def _parse_reward(ctx: Ctx, data: dict[str, Any]) -> RewardSpec:
    """`reward`: a topic field (`source: topic`, the default) or the success signal (`source: success`)."""
    r = ctx.get(data, "reward", "", dict)
    rsource = ctx.get(r, "source", "reward", str, "topic")
    if rsource not in _REWARD_SOURCES:
        raise ctx.fail("reward.source", f"is {rsource!r}", f"use one of {_REWARD_SOURCES}")
    if rsource == "success":
        _known_keys(ctx, r, "reward", ("source",))  # source: success reads no topic
    return RewardSpec(rsource, _signal(ctx, r, "reward", ("source",)) if rsource == "topic" else None)


def _parse_success(ctx: Ctx, data: dict[str, Any]) -> SignalSpec:
    """`success`: the signal that says the task is done. `value`: the field's value that means success
    (an enumerated task state), instead of any value above 0.5; a std_msgs/Empty needs no field (each
    message is a success)."""
    raw = dict(ctx.get(data, "success", "", dict))
    if raw.get("type") == EMPTY_TYPE:
        if "value" in raw:
            raise ctx.fail("success.value", "a std_msgs/msg/Empty has no value", "remove success.value")
        raw.setdefault("field", EMPTY_FIELD)
    signal = _signal(ctx, raw, "success", ("value",))
    value = raw.get("value")
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise ctx.fail("success.value", f"is {value!r}", "give the number the field holds on success")
    return dataclasses.replace(signal, value=float(value)) if value is not None else signal


def _parse_episode(ctx: Ctx, data: dict[str, Any]) -> tuple[SignalSpec | None, bool]:
    """`episode`: (the episode index signal or None for `source: bag`, whether it is held)."""
    e_raw = ctx.get(data, "episode", "", dict)
    e_source = ctx.get(e_raw, "source", "episode", str, "topic")
    if e_source not in ("topic", "bag"):
        raise ctx.fail("episode.source", f"is {e_source!r}", "use topic (an episode index signal) or bag "
                       "(one bag is one episode)")
    episode = _signal(ctx, {k: v for k, v in e_raw.items() if k != "source"}, "episode", ("held",)) \
        if e_source == "topic" else None
    if e_source == "bag" and set(e_raw) - {"source"}:
        raise ctx.fail("episode", f"source: bag takes no other keys, got {sorted(map(str, set(e_raw) - {'source'}))}",
                       "remove them")
    episode_held: bool = ctx.get(e_raw, "held", "episode", bool, False) if episode is not None else True
    return episode, episode_held


def _parse_signals(ctx: Ctx, data: dict[str, Any]) -> dict[str, SignalSpec]:
    """`signals`: further named scalar signals (e.g. the simulator's shaped reward)."""
    signals = {}
    for key, s in ctx.get(data, "signals", "", dict, {}).items():
        signals[str(key)] = _signal(ctx, s, f"signals.{key}")
    return signals


def _claim_signal_topics(ctx: Ctx, reward: RewardSpec, success: SignalSpec, episode: SignalSpec | None,
                         signals: dict[str, SignalSpec]) -> None:
    """Each signal's topic keeps one type across the spec."""
    for sname, s in [("reward", reward.signal), ("success", success), ("episode", episode), *signals.items()]:
        if s is not None:
            ctx.claim(s.topic, s.type, f"{sname}.type")


def _parse_extra_topics(ctx: Ctx, data: dict[str, Any]) -> tuple[TopicSpec, ...]:
    """`extra_topics`: topics recorded but not read."""
    extras = []
    for i, t in enumerate(ctx.get(data, "extra_topics", "", list, [])):
        _known_keys(ctx, t, f"extra_topics[{i}]", ("topic", "type"))
        topic = ctx.topic(ctx.get(t, "topic", f"extra_topics[{i}]", str), f"extra_topics[{i}].topic")
        msgtype = ctx.msgtype(ctx.get(t, "type", f"extra_topics[{i}]", str), f"extra_topics[{i}].type")
        ctx.claim(topic, msgtype, f"extra_topics[{i}].type")
        extras.append(TopicSpec(topic, msgtype))
    return tuple(extras)


def _check_robomimic(ctx: Ctx, block: Any, names: list[str]) -> None:
    """The optional `robomimic` block (robomimic low-dim key -> the features it holds, in order; read by
    fdq_core.data.robomimic_spec): each feature named once, and only features of this spec."""
    if block is None:
        return
    if not isinstance(block, dict) or not all(isinstance(v, list) and v for v in block.values()):
        bad = [k for k, v in block.items() if not (isinstance(v, list) and v)] if isinstance(block, dict) else []
        raise ctx.fail(f"robomimic.{bad[0]}" if bad else "robomimic", "must map each robomimic key to a list of feature names",
                       "e.g. object: [cube_pos, cube_quat, gripper_to_cube_pos]")
    listed = [str(n) for v in block.values() for n in v]
    unknown = [n for n in listed if n not in names]
    twice = sorted({n for n in listed if listed.count(n) > 1})
    if unknown or twice:
        raise ctx.fail("robomimic", f"names {unknown} (not features of this spec)" if unknown
                       else f"names {twice} more than once", f"use each of {names} once")


def _tf_frames(ctx: Ctx, f: dict[str, Any], entry: str) -> tuple[str, str]:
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


def _difference_feature(ctx: Ctx, f: dict[str, Any], fname: str, entry: str) -> FeatureSpec:
    """`difference: [a, b]`: a derived block, feature a minus feature b (checked once all are read)."""
    pair = ctx.get(f, "difference", entry, list)
    if len(pair) != 2 or not all(isinstance(x, str) for x in pair):
        raise ctx.fail(f"{entry}.difference", f"is {pair!r}", "name two features: [a, b] gives a - b")
    extra = set(f) - {"name", "difference", "dim"}
    if extra:
        raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}",
                       "a derived feature takes name and difference only (its values come from the two features)")
    return FeatureSpec(fname, "", "", (), None, difference=(pair[0], pair[1]))


def _check_differences(ctx: Ctx, features: list[FeatureSpec]) -> None:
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


def _topic_timings(ctx: Ctx, data: dict[str, Any], alignment: AlignmentSpec, rate: float, horizon: int,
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
