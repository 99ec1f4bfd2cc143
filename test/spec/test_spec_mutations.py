"""Every spec mistake is one line naming the entry, never a traceback (issue 37, item 5).

Two valid specs (config/lift.yaml, the one-topic command; CELL below, issue 37's multi-part command:
a TwistStamped arm part and a Float64 gripper part, joint states, a tf pose, a tracker pose, a
derived block, a std_msgs/Bool success, `episode: {source: bag}`) are mutated systematically
(`_mutations`): the spec tree is walked and at every node

- every key is deleted (a required key must be refused, an optional one gives a valid spec),
- every value is replaced by one of each wrong type (int, float, string, list, mapping, null, bool,
  date),
- every value gets the bad values of its kind (`_bad_values`: out-of-range numbers, bad topic names,
  bad type names, bad field paths, wrong name / axis counts, low >= high, ...),
- every mapping gets an unknown key,

and, per command part / feature / timing entry, the cross-entry mistakes (`_cross_entry`): two parts
on one topic, a part named like another, `names` on a type without a name array, a part or feature
on a topic the bag lacks, a command topic that is also an observation topic, `step_part` naming no
part, mean with step_source command, timing for a topic the spec lacks, a negative observation
delay, ...

Each mutation goes through (a) `parse_task_spec`: a TaskSpecError (never a KeyError / TypeError /
OverflowError ...) whose one-line message names the entry (`names_entry`: the entry the message is
about is the mutated key's path, or its entry / section); (b) `fdq-convert` in-process on a tiny
bag of CELL's topics: exit 2, exactly the parser's line on stderr, nothing on stdout, no dataset or
temp file left (a part or feature on a topic the bag lacks: refused once the bag is open, naming
the topic). A spec the parser accepts converts for real (0.2 s each), so one per (base, section,
kind, wrong type) does. (c) The policy node's spec loader (`PolicyNode._load_spec`, then
`check_policy_matches_spec`, as PolicyNode.__init__ runs them, no ROS started), on one mutation
per (base, kind of entry, kind of mutation): the parser's TaskSpecError, or for a valid spec a
one-line PolicyMismatchError. The node's whole `main` (rclpy init, parameters, the policy file
loaded, exit 2 and one stderr line) runs on 25 of them.

Accepted mutations (each says why in `accept(...)`): deleting an optional key (its default); null
for gap_s / names / axes / step_part / robomimic (not given); anything as `description` or inside
`env.options` (free text, suite.make kwargs; a YAML date is kept as its text); a relative topic name
(made absolute); step_source grid, aggregate mean with step_source grid, step_part by topic or, for
the one-topic command, `command`; std_msgs/Bool for a `data` command part or an extra topic (a 0/1
number; recorded only); a negative delay on a signal topic; a part or feature on a topic the bag
lacks (the converter's to refuse). Either way (`either(...)`): an int where a float is expected and
a number for bounds (the value decides: high: 7 is valid, low: 7 is not).
"""

from __future__ import annotations

import copy
import datetime
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from fdq_ros.spec.task_spec import TaskSpec, TaskSpecError, parse_task_spec

REPO = Path(__file__).resolve().parents[2]

CELL_TEXT = """\
schema_version: 1
name: cell_twist
description: A Lift-like arm cell with a MoveIt Servo arm command and a Float64 gripper command.
env: {suite: none, name: CellLift, options: {seed: 1}}
control_rate_hz: 20.0
horizon: 80
success_ends_episode: true
alignment:
  stamp: header
  tolerance_s: 0.025
  step_source: command
  step_part: arm
  gap_s: 0.2
  max_stamp_skew_s: 0.25
  topics:
    /joint_states: {max_age_s: 0.06}
    /tf: {max_age_s: 0.06}
    /tracker/object_pose: {delay_s: 0.041, max_age_s: 0.25}
    /gripper/command: {stamp: log, max_age_s: 0.1}
    /task/done: {stamp: log, delay_s: -0.01}
observation:
  - name: finger_pos
    topic: /joint_states
    type: sensor_msgs/msg/JointState
    fields: ["position[7]", "position[8]"]
    names: [fr3_finger_joint1, fr3_finger_joint2]
    dim: 2
  - name: tool0_pos
    tf: {parent: world, child: tool0}
    fields: [translation.x, translation.y, translation.z]
  - name: object_pos
    topic: /tracker/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: tool0_to_object
    difference: [object_pos, tool0_pos]
command:
  - name: arm
    topic: /servo_node/delta_twist_cmds
    type: geometry_msgs/msg/TwistStamped
    fields: [twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z]
    axes: [vx, vy, vz, wx, wy, wz]
    dim: 6
    low: -1.0
    high: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    safe_command: 0.0
    aggregate: latest
  - name: gripper
    topic: /gripper/command
    type: std_msgs/msg/Float64
    fields: [data]
    low: -1.0
    high: 1.0
reward: {source: success}
success: {topic: /task/done, type: std_msgs/msg/Bool, field: data}
episode: {source: bag}
"""

BASES: dict[str, dict[str, Any]] = {
    "lift": yaml.safe_load((REPO / "config" / "lift.yaml").read_text()),
    "cell": yaml.safe_load(CELL_TEXT),
}
DELETE = object()  # an edit that deletes the key
UNKNOWN_KEY = "bogus_key"
WRONG_TYPES: dict[str, Any] = {
    "int": 7, "float": 2.5, "str": "oops", "list": [1, 2], "mapping": {"k": 1}, "null": None, "bool": True,
    "date": datetime.date(2024, 1, 1),  # what YAML makes of `2024-01-01`
}
HUGE_INT = 10**400  # YAML reads 400 digits as an int, which no float holds
_FLOAT_KEYS = {"control_rate_hz", "tolerance_s", "gap_s", "max_stamp_skew_s", "max_age_s", "delay_s"}
_BOUND_KEYS = {"low", "high", "safe_command"}  # a number or one per field


@dataclass(frozen=True)
class Outcome:
    """What the parser must do: refuse (the default), accept (`why` its spec is valid) or either
    (`why` the value decides)."""

    kind: str = "refuse"
    why: str = ""


REFUSE = Outcome()


def accept(why: str) -> Outcome:
    return Outcome("accept", why)


def either(why: str) -> Outcome:
    return Outcome("either", why)


@dataclass(frozen=True)
class Mutation:
    id: str
    base: str
    path: tuple  # the key mutated (the entry the message must name)
    edits: tuple  # ((path, value or DELETE), ...) applied in order
    kind: str  # delete / type / value / unknown_key / cross
    outcome: Outcome = REFUSE
    # other entries a message may name instead (a mistake found where it clashes with another entry)
    also: tuple[tuple, ...] = ()
    bag_topic: str = ""  # the parser accepts; the converter must refuse naming this topic, after opening the bag

    def apply(self) -> dict[str, Any]:
        data = copy.deepcopy(BASES[self.base])
        for path, value in self.edits:
            parent = data
            for key in path[:-1]:  # a timing entry may be added to a spec without alignment.topics
                parent = parent.setdefault(key, {}) if isinstance(parent, dict) else parent[key]
            if value is DELETE:
                del parent[path[-1]]
            else:
                parent[path[-1]] = copy.deepcopy(value)
        return data


# -- paths ----------------------------------------------------------------------------------------


def _get(data: Any, path: tuple) -> Any:
    for key in path:
        data = data[key]
    return data


def render(path: tuple) -> str:
    """("command", 0, "low") -> "command[0].low", as the parser names entries."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out


def pattern(path: tuple) -> str:
    """The path's kind: indices dropped, the names of topics / signals / robomimic keys starred
    ("observation[1].fields[0]" -> "observation.fields", "alignment.topics./tf.stamp" ->
    "alignment.topics.*.stamp")."""
    out: list[str] = []
    for key in path:
        if isinstance(key, int):
            continue
        starred = out in (["alignment", "topics"], ["signals"], ["robomimic"], ["env", "options"])
        out.append("*" if starred else str(key))
    return ".".join(out)


def _entry(path: tuple) -> tuple:
    """The least a message must name: the entry of a section that has several (`command[0]`,
    `observation[2]`, `extra_topics[0]`, `alignment.tolerance_s`, `alignment.topics./tf`,
    `signals.step`), else the section (`env`, `reward`, `success`, `episode`, a one-topic `command`,
    `robomimic`, a top-level key)."""
    if path[:2] == ("alignment", "topics"):
        return path[:3]
    if len(path) > 1 and (isinstance(path[1], int) or path[0] in ("alignment", "signals")):
        return path[:2]
    return path[:1]


def _normalised(message: str) -> str:
    """The parser names list entries with their name, `observation[1] (tool0_pos).tf`: drop the name."""
    return re.sub(r"\] \([^()]*\)", "]", message)


def names_entry(message: str, m: Mutation) -> bool:
    """The entry the message is about (`task spec FILE: ENTRY: problem -> fix`) is the mutated key, or
    a part of its path down to its entry (`_entry`), or one of `m.also`; an unknown key is named by
    its entry, and its name is in the message."""
    entry = _normalised(message.split("mutated.yaml: ", 1)[-1]).split(": ", 1)[0]
    if m.kind == "unknown_key":
        if UNKNOWN_KEY not in message:
            return False
        if len(m.path) == 1:  # a top-level key: its name is the entry
            return entry == UNKNOWN_KEY
    for target in (m.path[:-1] if m.kind == "unknown_key" else m.path, *m.also):
        least = min(len(target), len(_entry(target))) if target not in m.also else len(target)
        for depth in range(len(target), least - 1, -1):
            if re.match(re.escape(render(target[:depth])) + r"(?!\w)", entry):
                return True
    return False


# -- the mutations --------------------------------------------------------------------------------


def _walk(node: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, (*path, i))


def _type_name(value: Any) -> str:
    for name, sample in WRONG_TYPES.items():
        if type(value) is type(sample):
            return name
    return "dict" if isinstance(value, dict) else type(value).__name__


def _observation_topics(data: dict) -> set[str]:
    out = {f["topic"] for f in data["observation"] if "topic" in f}
    return out | ({"/tf"} if any("tf" in f for f in data["observation"]) else set())


def _stamped(data: dict, topic: str) -> bool:
    """Whether `topic`'s type (as the spec gives it) carries header stamps."""
    from fdq_ros.spec.message_defs import has_stamps

    entries = [*data["observation"], *_parts(data), data["success"], data["reward"], data["episode"],
               *data.get("signals", {}).values(), *data.get("extra_topics", [])]
    return topic == "/tf" or any(has_stamps(e["type"]) for e in entries if e.get("topic") == topic)


def _parts(data: dict) -> list[dict]:
    return data["command"] if isinstance(data["command"], list) else [data["command"]]


def _type_at(data: dict, path: tuple) -> str:
    """The message type whose field paths the entry at `path` (a `fields[j]` or a `field`) names."""
    owner = _get(data, path[: max(i for i, k in enumerate(path) if k in ("fields", "field"))])
    return "geometry_msgs/msg/Transform" if "tf" in owner else owner["type"]


def _required(data: dict, path: tuple) -> bool:
    p = pattern(path)
    key = path[-1]
    if isinstance(key, int):
        return False
    if p in ("name", "env", "control_rate_hz", "horizon", "observation", "command", "reward", "success", "episode",
             "env.suite", "env.name", "observation.name", "observation.topic", "observation.type",
             "observation.fields", "observation.tf", "observation.difference", "observation.tf.parent",
             "observation.tf.child", "command.topic", "command.type", "command.fields", "command.low",
             "command.high", "extra_topics.topic", "extra_topics.type"):
        return True
    if p == "command.name":
        return isinstance(data["command"], list)
    if p in ("reward.topic", "reward.type", "reward.field", "success.topic", "success.type", "success.field",
             "episode.topic", "episode.type", "episode.field", "signals.*.topic", "signals.*.type",
             "signals.*.field"):
        return True
    if p in ("reward.source", "episode.source"):  # the default is topic: its keys are then missing
        return _get(data, path) != "topic"
    return False


def _bad_field_paths(msgtype: str, value: str) -> list[tuple[str, Any]]:
    from fdq_ros.spec.message_defs import has_header

    steps = value.split(".")
    out = [("unknown_field", "nope"), ("sub_of_number", f"{value}.nope"), ("other_topic", "/other.data"),
           ("empty", ""), ("double_dot", value.replace(".", "..", 1) if "." in value else f"{value}..x")]
    if value.endswith("]"):
        out += [("array_without_index", value[: value.rindex("[")]), ("negative_index", re.sub(r"\[\d+\]$", "[-1]", value)),
                ("index_on_index", f"{value}[0]")]
    else:
        out.append(("index_on_scalar", f"{value}[0]"))
    if len(steps) > 1:
        out.append(("message_not_number", ".".join(steps[:-1])))
    if msgtype != "geometry_msgs/msg/Transform" and has_header(msgtype):
        out += [("string_field", "header.frame_id"), ("stamp_message", "header.stamp")]
    return out


def _bad_values(data: dict, path: tuple, value: Any) -> list[tuple]:
    """The out-of-range / ill-formed values of the entry at `path` (wrong types are elsewhere)."""
    p, key = pattern(path), path[-1]
    rate = float(data["control_rate_hz"])
    out: list[tuple] = []  # (label, value, outcome[, other entries the message may name])
    if isinstance(key, int):  # an item of a list: `p` is the list's pattern
        if p in ("observation.fields", "command.fields"):
            out += [(n, v, REFUSE) for n, v in _bad_field_paths(_type_at(data, path), value)]
        elif p in ("observation.difference", "robomimic.*"):
            out.append(("no_feature", "nope", REFUSE))
        elif p in ("command.low", "command.high", "command.safe_command"):
            out += [("nan", math.nan, REFUSE), ("inf", math.inf, REFUSE)]
        return out
    if p == "schema_version":
        out += [("zero", 0, REFUSE), ("future", 2, REFUSE)]
    elif p == "name":
        out += [("empty", "", REFUSE), ("a_path", "a/b", REFUSE), ("leading_dash", "-x", REFUSE), ("long", "x" * 200, REFUSE)]
    elif p == "control_rate_hz":
        out += [(n, v, REFUSE) for n, v in (("zero", 0.0), ("negative", -20.0), ("huge", 20000.0),
                                             ("inf", math.inf), ("nan", math.nan))]
    elif p == "horizon":
        out += [("zero", 0, REFUSE), ("negative", -3, REFUSE), ("huge", 10**12, REFUSE), ("huge_int", HUGE_INT, REFUSE)]
    elif p in ("alignment.stamp", "alignment.topics.*.stamp"):
        out += [("unknown", "bogus", REFUSE), ("upper_case", "HEADER", REFUSE)]
        if p != "alignment.stamp" and value == "log" and not _stamped(data, path[2]):
            out.append(("header_on_unstamped", "header", REFUSE))
    elif p == "alignment.step_source":
        out += [("unknown", "bogus", REFUSE), ("grid", "grid", accept("grid with latest commands is a valid alignment"))]
    elif p == "alignment.tolerance_s":
        out += [(n, v, REFUSE) for n, v in (("zero", 0.0), ("negative", -0.01), ("one_period", 1.0 / rate),
                                             ("one_second", 1.0), ("nan", math.nan))]
    elif p == "alignment.gap_s":
        out += [("below_a_period", 0.5 / rate, REFUSE), ("zero", 0.0, REFUSE), ("negative", -1.0, REFUSE),
                ("nan", math.nan, REFUSE)]
    elif p == "alignment.max_stamp_skew_s":
        out += [("zero", 0.0, REFUSE), ("negative", -1.0, REFUSE), ("over_an_hour", 4000.0, REFUSE)]
    elif p == "alignment.step_part":
        out += [("no_part", "nope", REFUSE), ("upper_case", "ARM", REFUSE),
                ("by_topic", _parts(data)[0]["topic"], accept("a part may be named by its topic"))]
    elif p == "alignment.topics.*.max_age_s":
        out += [(n, v, REFUSE) for n, v in (("zero", 0.0), ("negative", -0.1), ("over_an_episode", 1e6), ("nan", math.nan))]
    elif p == "alignment.topics.*.delay_s":
        out += [("ten_periods", 10.0 / rate, REFUSE), ("nan", math.nan, REFUSE)]
        if path[2] not in _observation_topics(data):
            out.append(("negative", -0.01, accept("a signal or command topic may move back to its tick")))
    elif key == "topic":
        out += [(n, v, REFUSE) for n, v in (("empty", ""), ("space", "bad topic"), ("double_slash", "/a//b"),
                                             ("trailing_slash", "/a/"), ("digit_first", "/9a"), ("dash", "/a-b"))]
        out.append(("relative", value.lstrip("/"), accept("a relative topic name is made absolute")))
    elif key == "type":
        pkg, _, name = value.split("/")
        out += [("ros1_form", f"{pkg}/{name}", REFUSE), ("unknown", "nope_msgs/msg/Nope", REFUSE),
                ("lower_case", value.lower(), REFUSE), ("no_package", name, REFUSE)]
        owner = _get(data, path[:-1])
        if value != "std_msgs/msg/Bool":  # then the field paths are checked against Bool's
            ok = owner.get("fields", [owner.get("field")]) == ["data"] or path[0] == "extra_topics"
            out.append(("other_type", "std_msgs/msg/Bool", accept(
                "Bool's data is a number (0 / 1); an extra topic is only recorded") if ok else REFUSE,
                ((*path[:-1], "fields" if "fields" in owner else "field"),)))
    elif p in ("observation.fields", "command.fields"):
        out += [("empty", [], REFUSE)]
        if p == "command.fields":
            out.append(("repeated", [*value, value[0]], REFUSE))
    if p in ("reward.field", "success.field", "episode.field", "signals.*.field"):
        out += [(n, v, REFUSE) for n, v in _bad_field_paths(_type_at(data, path), value)]
    if p in ("observation.names", "command.names", "command.axes"):
        out += [("one_short", value[:-1], REFUSE), ("one_more", [*value, "extra"], REFUSE),
                ("repeated", [value[0]] * len(value), REFUSE)]
        if key == "axes":
            out.append(("empty_names", [""] * len(value), REFUSE))
    elif p in ("observation.dim", "command.dim"):
        out += [("one_more", value + 1, REFUSE), ("zero", 0, REFUSE), ("negative", -1, REFUSE)]
    elif p in ("command.low", "command.high", "command.safe_command"):
        part = _get(data, path[:-1])
        n = len(part["fields"])
        if key == "low":
            out += [("equal_high", 1.0, REFUSE), ("above_high", 2.0, REFUSE), ("one_axis_above", [-1.0] * (n - 1) + [1.5], REFUSE)]
        elif key == "high":
            out += [("equal_low", -1.0, REFUSE), ("below_low", -2.0, REFUSE), ("one_axis_below", [1.0] * (n - 1) + [-1.5], REFUSE)]
        else:
            out += [("above", 5.0, REFUSE), ("below", -5.0, REFUSE), ("one_axis_outside", [0.0] * (n - 1) + [1.5], REFUSE)]
        out += [("too_many", [0.0] * (n + 1), REFUSE), ("nan", math.nan, REFUSE), ("inf", math.inf, REFUSE),
                ("strings", ["a"] * n, REFUSE), ("huge_int", -HUGE_INT if key == "low" else HUGE_INT, REFUSE)]
    elif p == "command.aggregate":
        n = len(_get(data, path[:-1])["fields"])
        out += [("unknown", "bogus", REFUSE), ("mean_with_step_source_command", "mean", REFUSE),
                ("sum_with_step_source_command", "sum", REFUSE), ("list_too_long", ["sum"] * (n + 1), REFUSE),
                ("latest_mixed", ["latest"] + ["sum"] * (n - 1), REFUSE)]
    elif p == "command.name":
        out += [("space", "bad name", REFUSE), ("empty", "", REFUSE), ("digit_first", "9a", REFUSE)]
    elif p == "observation.name":  # the second of two equal names is the one reported
        other = 1 if path[1] == 0 else 0
        out += [("empty", "", REFUSE), ("blank", " ", REFUSE)]
        out.append(("repeats", data["observation"][other]["name"], REFUSE, (("observation", 1),) if other else ()))
    elif p in ("observation.tf.parent", "observation.tf.child"):
        other = _get(data, path[:-1])["child" if key == "parent" else "parent"]
        out += [("empty", "", REFUSE), ("leading_slash", f"/{value}", REFUSE), ("space", f" {value}", REFUSE),
                ("same_as_other", other, REFUSE)]
    elif p == "observation.difference":
        a, b = value
        derived = _get(data, path[:-1])["name"]
        out += [("one", [a], REFUSE), ("three", [a, b, a], REFUSE), ("no_feature", [a, "nope"], REFUSE),
                ("derived_operand", [a, derived], REFUSE), ("other_size", [a, data["observation"][0]["name"]], REFUSE)]
    elif p in ("reward.source", "episode.source"):
        out.append(("unknown", "bogus", REFUSE))
        if p == "reward.source" and value == "topic":  # the topic keys are then left over
            out.append(("success_with_topic_keys", "success", REFUSE))
    if key in _FLOAT_KEYS:  # beyond a float (an OverflowError once converted), infinite, YAML 1.1's text
        out += [("huge_int", HUGE_INT, REFUSE), ("exponent_text", "1e-2", REFUSE)]
        out += [("inf", math.inf, REFUSE)] if p != "control_rate_hz" else []
    if p == "robomimic.*":
        out += [("empty", [], REFUSE), ("no_feature", ["nope"], REFUSE), ("twice", [*value, value[0]], REFUSE)]
    return out


def _type_outcome(data: dict, path: tuple, original: Any, kind: str) -> Outcome:
    """Which wrong types the parser may take, and why the spec is still valid then."""
    p, key = pattern(path), path[-1]
    if p == "description" or p.startswith("env.options."):
        return accept("free text / extra suite.make kwargs: not read by the parser")
    if key in _FLOAT_KEYS and kind == "int":
        return either("an int is accepted where a float is expected; the value then decides")
    if kind in ("int", "float") and (key in _BOUND_KEYS or isinstance(key, int) and path[-2] in _BOUND_KEYS):
        return either("a number (an int too) stands for every field or is one field's; the bounds then decide")
    if kind == "null" and key in ("gap_s", "names", "axes", "step_part", "robomimic"):
        return accept("null means not given: the default")
    return REFUSE


def _mutations() -> list[Mutation]:
    out: list[Mutation] = []
    for base, data in BASES.items():
        for path, value in _walk(data):
            parent = _get(data, path[:-1]) if path else None
            if isinstance(value, dict):
                opts = pattern(path) == "env.options"
                out.append(Mutation(f"{base}:{render(path) or 'top'}:unknown_key", base, (*path, UNKNOWN_KEY),
                                    (((*path, UNKNOWN_KEY), 1),), "unknown_key",
                                    accept("extra suite.make kwargs") if opts else REFUSE))
            if not path or len(path) > 2 and isinstance(path[-1], int) and path[-1] > 0:
                continue  # the later items of a list inside an entry are mutated as its first is
            if isinstance(parent, dict):
                outcome = REFUSE if _required(data, path) else accept("an optional key: its default")
                out.append(Mutation(f"{base}:{render(path)}:delete", base, path, ((path, DELETE),), "delete", outcome))
            for kind, wrong in WRONG_TYPES.items():
                if _type_name(value) == kind or isinstance(value, dict) and kind == "mapping":
                    continue
                if kind == "date" and not isinstance(value, str) or kind == "float" and isinstance(value, (list, dict)):
                    continue  # an unquoted date where text is expected; a float where a scalar is
                out.append(Mutation(f"{base}:{render(path)}:type={kind}", base, path, ((path, wrong),), "type",
                                    _type_outcome(data, path, value, kind)))
            for label, bad, outcome, *also in _bad_values(data, path, value):
                out.append(Mutation(f"{base}:{render(path)}:{label}", base, path, ((path, bad),), "value", outcome,
                                    also=also[0] if also else ()))
        out += _cross_entry(base, data)
    ids = [m.id for m in out]
    assert len(ids) == len(set(ids)), sorted({i for i in ids if ids.count(i) > 1})
    return out


def _cross_entry(base: str, data: dict) -> list[Mutation]:
    """Mistakes between entries, generated per command part / feature / topic."""
    from fdq_ros.spec.message_defs import has_stamps, name_array_field

    out: list[Mutation] = []
    legacy = isinstance(data["command"], dict)
    parts = _parts(data)
    cpath = (lambda i: ("command",)) if legacy else (lambda i: ("command", i))
    timing = data.get("alignment", {}).get("topics", {})
    obs_topics = _observation_topics(data)

    def add(name: str, path: tuple, edits: tuple, outcome: Outcome = REFUSE, **kw: Any) -> None:
        out.append(Mutation(f"{base}:{render(path) or 'top'}:{name}", base, path, edits, "cross", outcome, **kw))

    add("empty_list", ("command",), ((("command",), []),))
    add("empty_mapping", ("command",), ((("command",), {}),))
    add("empty_list", ("observation",), ((("observation",), []),))
    for i, part in enumerate(parts):
        pp = cpath(i)
        if "names" not in part and name_array_field(part["type"]) is None:
            add("names_without_name_array", (*pp, "names"), (((*pp, "names"), [f"n{k}" for k in range(len(part["fields"]))]),))
        add("observation_topic", (*pp, "topic"), (((*pp, "topic"), data["observation"][0]["topic"]),))
        lacking = part["topic"] + "_elsewhere"
        edits: tuple = (((*pp, "topic"), lacking),)
        if part["topic"] in timing:  # the part's timing entry moves with it
            edits += ((("alignment", "topics", part["topic"]), DELETE), (("alignment", "topics", lacking), timing[part["topic"]]))
        add("topic_the_bag_lacks", (*pp, "topic"), edits, accept("a topic the bag lacks is the converter's to refuse"),
            bag_topic=lacking)
        add("negative_command_delay", ("alignment", "topics", part["topic"], "delay_s"),
            ((("alignment", "topics", part["topic"]), {**timing.get(part["topic"], {}), "delay_s": -0.01}),),
            accept("only an observation's delay must be >= 0 (docs/task_spec.md); a command part's may move it back"))
        add("mean_with_grid", (*pp, "aggregate"), ((("alignment", "step_source"), "grid"), ((*pp, "aggregate"), "mean")),
            accept("mean with step_source grid is the documented teleop setting"))
        if i > 0:
            first = parts[0]
            add("same_topic_as_part0", (*pp, "topic"), (((*pp, "topic"), first["topic"]),), also=((*pp, "type"),))
            same = {k: first[k] for k in ("topic", "type", "fields")}
            add("same_topic_and_type_as_part0", (*pp, "topic"),
                tuple(((*pp, k), v) for k, v in same.items()), also=((*pp, "fields"),))
            add("name_of_part0", (*pp, "name"), (((*pp, "name"), first["name"]),))
    if legacy:
        add("step_part_no_part", ("alignment", "step_part"), ((("alignment", "step_part"), "nope"),))
        add("step_part_legacy_name", ("alignment", "step_part"), ((("alignment", "step_part"), "command"),),
            accept("the one-topic command's part is named command"))
    for i, f in enumerate(data["observation"]):
        fp = ("observation", i)
        if "topic" in f:
            if "names" not in f and name_array_field(f["type"]) is None:
                add("names_without_name_array", (*fp, "names"), (((*fp, "names"), [f"n{k}" for k in range(len(f["fields"]))]),))
            add("command_topic", (*fp, "topic"), (((*fp, "topic"), parts[0]["topic"]),),
                also=(cpath(0) + ("topic",), (*fp, "type")))
            lacking = f["topic"] + "_elsewhere"
            edits = tuple((("observation", j, "topic"), lacking) for j, g in enumerate(data["observation"])
                          if g.get("topic") == f["topic"])
            if f["topic"] in timing:
                edits += ((("alignment", "topics", f["topic"]), DELETE), (("alignment", "topics", lacking), timing[f["topic"]]))
            if not any(m.bag_topic == lacking for m in out):
                add("topic_the_bag_lacks", (*fp, "topic"), edits, accept("a topic the bag lacks is the converter's to refuse"),
                    bag_topic=lacking)
        if "tf" in f:
            add("tf_with_topic", (*fp, "topic"), (((*fp, "topic"), "/tf"),), also=((*fp, UNKNOWN_KEY),))
    for topic in sorted(obs_topics):
        add("negative_delay", ("alignment", "topics", topic, "delay_s"),
            ((("alignment", "topics", topic), {**timing.get(topic, {}), "delay_s": -0.01}),))
    for topic in sorted({s["topic"] for s in [data.get("success"), data.get("reward"), data.get("episode")]
                         if isinstance(s, dict) and "topic" in s}):
        add("negative_signal_delay", ("alignment", "topics", topic, "delay_s"),
            ((("alignment", "topics", topic), {**timing.get(topic, {}), "delay_s": -0.01}),),
            accept("a signal may move back to the tick it reports"))
    add("timing_for_no_topic", ("alignment", "topics", "/nope"), ((("alignment", "topics", "/nope"), {"max_age_s": 0.1}),))
    for j, e in enumerate(data.get("extra_topics", [])):
        if not has_stamps(e["type"]):
            add("header_stamp_on_unstamped", ("alignment", "topics", e["topic"], "stamp"),
                ((("alignment", "topics", e["topic"]), {"stamp": "header"}),))
        add("other_topics_name", ("extra_topics", j, "topic"),
            ((("extra_topics", j, "topic"), data["observation"][0]["topic"]),), also=(("extra_topics", j, "type"),))
    return out


MUTATIONS = _mutations()
BY_ID = {m.id: m for m in MUTATIONS}


# -- the tiny bag ---------------------------------------------------------------------------------

CELL_TYPES = {
    "/joint_states": "sensor_msgs/msg/JointState", "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage", "/tracker/object_pose": "geometry_msgs/msg/PoseStamped",
    "/servo_node/delta_twist_cmds": "geometry_msgs/msg/TwistStamped", "/gripper/command": "std_msgs/msg/Float64",
    "/task/done": "std_msgs/msg/Bool",
}
JOINTS = [f"fr3_joint{i}" for i in range(1, 8)] + ["fr3_finger_joint1", "fr3_finger_joint2"]
T0_NS, PERIOD_NS, TICKS = 1_000_000_000_000, 50_000_000, 12


def _header(ns: int, frame: str = "world") -> dict:
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame}


def _transform(ns: int, parent: str, child: str, x: float) -> dict:
    return {"header": _header(ns, parent), "child_frame_id": child,
            "transform": {"translation": {"x": x, "y": 0.0, "z": 0.5}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}


def write_cell_bag(path: Path) -> Path:
    """One episode of CELL's topics at 20 Hz, TICKS ticks, every stamp on a tick: a bare .mcap."""
    from mcap_ros2.writer import Writer as McapWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    records: list[tuple[int, str, dict]] = [(T0_NS - 1, "/tf_static", {"transforms": [_transform(T0_NS, "world", "base_link", 0.1)]})]
    for k in range(TICKS):
        t = T0_NS + k * PERIOD_NS
        records += [
            (t + 1_000_000, "/joint_states", {"header": _header(t), "name": JOINTS, "position": [0.01 * k] * 9,
                                               "velocity": [], "effort": []}),
            (t + 1_200_000, "/tf", {"transforms": [_transform(t, "base_link", "tool0", 0.01 * k)]}),
            (t + 41_000_000, "/tracker/object_pose", {"header": _header(t), "pose": {
                "position": {"x": 0.5, "y": 0.0, "z": 0.02 * k}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}),
        ]
        if k < TICKS - 1:
            v = {"x": 0.1, "y": -0.1, "z": 0.05 * (k % 3)}
            records += [(t + 4_000_000, "/servo_node/delta_twist_cmds",
                         {"header": _header(t, "base_link"), "twist": {"linear": v, "angular": v}}),
                        (t + 5_000_000, "/gripper/command", {"data": 0.5})]
    records.append((T0_NS + (TICKS - 1) * PERIOD_NS + 3_000_000, "/task/done", {"data": True}))
    records.sort(key=lambda r: r[0])
    with path.open("wb") as stream:
        writer = McapWriter(stream)
        schemas = {}
        for msgtype in sorted(set(CELL_TYPES.values())):
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            schemas[msgtype] = writer.register_msgdef(msgtype, text)
        for log, topic, msg in records:
            writer.write_message(topic, schemas[CELL_TYPES[topic]], msg, log_time=log, publish_time=log)
        writer.finish()
    return path


@pytest.fixture(scope="module")
def cell_bag(tmp_path_factory) -> Path:
    return write_cell_bag(tmp_path_factory.mktemp("cell_bag") / "cell.mcap")


@pytest.fixture(scope="module")
def policies(tmp_path_factory) -> dict[str, Any]:
    """A tiny exported policy per base spec, loaded once (the node's `_load_policy`)."""
    from policy_helpers import train_tiny_policy

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    out = {}
    for base, data in BASES.items():
        path = train_tiny_policy(parse_task_spec(data, base), tmp_path_factory.mktemp(f"policy_{base}"), steps=2)
        out[base] = PolicyNode._load_policy(PolicyNodeConfig(policy=str(path)))
    return out


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Iterator[Path]:
    """One folder for every mutation's spec file and dataset (each test leaves it empty), and
    fdq-convert's argument parser built once: `main` builds the same parser on every call, which is
    half of a refused conversion's time (typing.get_type_hints per option)."""
    import functools

    from fdq_ros.convert import converter

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(converter, "build_parser", functools.cache(converter.build_parser))
        yield tmp_path_factory.mktemp("mutated")


def _representative(mutations: list[Mutation], key: Any) -> set[str]:
    """The ids of the first mutation of each `key(m)`."""
    seen: dict[Any, str] = {}
    for m in mutations:
        seen.setdefault(key(m), m.id)
    return set(seen.values())


# fdq-convert converts a valid spec for real (0.2 s each: the bag's types are generated per reader):
# one accepted mutation per (base, section, kind, wrong type); every refused one, and every one on a topic the bag lacks.
CONVERT_ACCEPTED = _representative([m for m in MUTATIONS if m.outcome.kind != "refuse" and not m.bag_topic],
                                   lambda m: (m.base, m.path[0], m.kind, m.id.rsplit(":", 1)[1] if m.kind == "type" else ""))
# the policy node's spec loader: one mutation per (base, kind of entry, kind of mutation)
POLICY_LOADER = _representative(MUTATIONS, lambda m: (m.base, pattern(m.path), m.kind))


# -- the checks -----------------------------------------------------------------------------------


def _parse(m: Mutation) -> TaskSpec | TaskSpecError:
    try:
        return parse_task_spec(m.apply(), source="mutated.yaml")
    except TaskSpecError as err:
        return err


def _check_refusal(message: str, m: Mutation, where: str) -> None:
    assert "\n" not in message, f"{where}: a message of several lines: {message!r}"
    assert "Traceback" not in message, f"{where}: {message}"
    assert names_entry(message, m), f"{where}: the message does not name {render(m.path)}: {message}"


def _write(m: Mutation, path: Path) -> Path:
    path.write_text(yaml.dump(m.apply(), Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False))
    return path


def test_the_base_specs_are_valid_and_the_base_cell_spec_converts_the_bag(cell_bag, tmp_path, capsys):
    from fdq_ros.convert.converter import main

    for base, data in BASES.items():
        parse_task_spec(data, base)
    spec = tmp_path / "cell.yaml"
    spec.write_text(CELL_TEXT)
    out = tmp_path / "out.hdf5"
    rc = main([str(cell_bag), "--spec", str(spec), "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert out.is_file()


def test_mutations_are_many_and_of_every_kind():
    kinds = {m.kind for m in MUTATIONS}
    assert kinds == {"delete", "type", "value", "unknown_key", "cross"}
    assert len(MUTATIONS) > 1500
    for base, data in BASES.items():  # every key of both specs is mutated (a list's first item for its items)
        mutated = {m.path for m in MUTATIONS if m.base == base}
        assert {p for p, _ in _walk(data) if p and not (len(p) > 2 and isinstance(p[-1], int) and p[-1])} <= mutated


def test_names_on_a_type_without_a_name_array_say_what_to_do_instead():
    cases = [m for m in MUTATIONS if m.id.endswith(":names_without_name_array")]
    assert {m.path[0] for m in cases} == {"observation", "command"}
    for m in cases:
        message = str(_parse(m))
        assert "has no name array" in message and "drop names" in message, message
        assert ("axes:" in message) == (m.path[0] == "command"), message  # a feature has no axes


def test_a_float_yaml_reads_as_text_says_how_to_write_it():
    cases = [m for m in MUTATIONS if m.id.endswith(":exponent_text")]
    assert len(cases) > 10
    for m in cases:
        assert "write 1.0e-3 or 0.001" in str(_parse(m)), str(_parse(m))


@pytest.mark.parametrize("m", MUTATIONS, ids=[m.id for m in MUTATIONS])
def test_a_mutated_spec_is_one_line_naming_the_entry(m, cell_bag, policies, work, capsys):
    from fdq_ros.convert.converter import main as convert

    # (a) the parser: a TaskSpecError (anything else raises here, failing the test) of one line
    result = _parse(m)
    if m.outcome.kind == "accept":
        assert isinstance(result, TaskSpec), f"refused although valid ({m.outcome.why}): {result}"
    elif m.outcome.kind == "refuse":
        assert isinstance(result, TaskSpecError), "accepted: " + render(m.path)
    if isinstance(result, TaskSpecError):
        _check_refusal(str(result), m, "parser")
    refused = isinstance(result, TaskSpecError)
    spec_file = _write(m, work / "mutated.yaml")
    from_file = str(result).replace("mutated.yaml", str(spec_file), 1) if refused else ""  # as read from the file

    # (b) fdq-convert on the tiny bag: exit 2, one stderr line, no dataset
    out = work / "out.hdf5"
    if refused or m.bag_topic or m.id in CONVERT_ACCEPTED:
        try:
            rc = convert([str(cell_bag), "--spec", str(spec_file), "--out", str(out), "--no-progress"])
            captured = capsys.readouterr()
            err = captured.err
            lines = err.splitlines()
            if refused or m.bag_topic:
                assert rc == 2 and len(lines) == 1 and not captured.out, f"fdq-convert: exit {rc}, stderr: {err!r}"
                assert not out.exists() and [p.name for p in work.iterdir()] == ["mutated.yaml"], "left behind"
                if refused:
                    assert lines[0] == f"fdq-convert: error: {from_file}"
                else:  # refused once the bag is open, naming the topic
                    assert lines[0].startswith("fdq-convert: error: ") and m.bag_topic in lines[0], err
            else:  # a valid spec: converted, or refused in one line (the lift spec: the bag lacks its topics)
                assert rc in (0, 2) and "Traceback" not in err, err
                assert (len(lines) == 1 and not out.exists()) if rc else out.is_file(), err
        finally:  # a failing mutation leaves nothing for the next
            for left in work.iterdir():
                if left != spec_file:
                    left.unlink()

    # (c) the policy node's spec loader, as PolicyNode.__init__ runs it
    if m.id in POLICY_LOADER:
        _check_policy_loader(m, result, spec_file, from_file, policies[m.base])


def _check_policy_loader(m: Mutation, result: Any, spec_file: Path, from_file: str, policy: Any) -> None:
    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.spec.contract import PolicyMismatchError, check_policy_matches_spec

    config = PolicyNodeConfig(policy=policy.path, task=str(spec_file))
    try:
        spec = PolicyNode._load_spec(config, policy)
        check_policy_matches_spec(policy.metadata, spec, policy.path)
    except TaskSpecError as exc:
        assert isinstance(result, TaskSpecError), f"the policy loader refused a spec the parser took: {exc}"
        assert str(exc) == from_file
    except PolicyMismatchError as exc:  # a valid spec of another contract than the policy's: one line
        assert isinstance(result, TaskSpec) and "\n" not in str(exc), str(exc)
    else:
        assert isinstance(result, TaskSpec)


# the node's whole main: one refused mutation of the cell spec per section, one per (base, kind of
# mutation), and the multi-part command's own mistakes
_REFUSED = [m for m in MUTATIONS if m.outcome.kind == "refuse"]
NODE_MAIN = sorted(_representative([m for m in _REFUSED if m.base == "cell"], lambda m: m.path[0])
                   | _representative(_REFUSED, lambda m: (m.base, m.kind))
                   | {"cell:command[1].names:names_without_name_array", "cell:command[1].topic:same_topic_and_type_as_part0",
                      "cell:command[1].name:name_of_part0", "cell:alignment.step_part:no_part",
                      "cell:alignment.topics./tracker/object_pose.delay_s:negative_delay"})


@pytest.mark.parametrize("mid", NODE_MAIN)
def test_the_policy_nodes_main_exits_2_with_one_line(mid, policies, tmp_path, capfd):
    from fdq_ros.nodes.policy import main

    m = BY_ID[mid]
    spec_file = _write(m, tmp_path / "mutated.yaml")
    with pytest.raises(SystemExit) as exit_info:
        main(["--ros-args", "-p", f"policy:={policies[m.base].path}", "-p", f"task:={spec_file}"])
    err = capfd.readouterr().err
    assert exit_info.value.code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("policy: error: task spec "), err
    _check_refusal(lines[0], m, "policy node")
