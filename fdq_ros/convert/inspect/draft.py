"""The draft task spec: what `--spec-out` writes, built as data and dumped by one small dumper.

Each part of the spec (header, alignment, observation, command, reward / success / episode, extra
topics) is a function returning nodes (fdq_ros.convert.inspect.dump): the entries `load_task_spec`
reads, each with the comment that says what was measured or guessed for it, so that what the draft
says and how it is laid out as YAML are separate concerns. It is a draft: GUESS marks a guess, NOTE
what it could not decide, PLACEHOLDER what the user must fill in.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fdq_ros.convert.inspect.commands import command_entry, frame_entries
from fdq_ros.convert.inspect.dump import Blank, Comment, Entry, Node, Quoted, Verbatim, dump
from fdq_ros.convert.inspect.guesses import (
    DEFAULT_HORIZON,
    SIGNAL_ROLES,
    TfChainGuess,
    feature_base,
    observation_blocks,
    observed,
)
from fdq_ros.convert.inspect.reading import EMPTY, JOINT_STATE, SCALAR_TYPES, InspectError
from fdq_ros.convert.inspect.statistics import GAP_FACTOR, MAX_STAMP_SKEW_S, TopicSummary
from fdq_ros.convert.inspect.table import fmt_or_dash
from fdq_ros.convert.inspect.timing import TimingGuess
from fdq_ros.spec.task_spec import TF_STATIC_TOPIC, TF_TOPIC

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary

PLACEHOLDER_TOPIC = "/REPLACE_ME/task_state"  # the draft's success topic when the bag has none
TF_POSITION = ["translation.x", "translation.y", "translation.z"]  # a tf feature's fields
TF_QUATERNION = ["rotation.x", "rotation.y", "rotation.z", "rotation.w"]
# words in a position block's name that make it the end effector's / an object's (the difference example)
EEF_TOKENS = {"eef", "ee", "hand", "gripper", "tool", "tcp", "flange", "wrist", "effector", "endeffector", "fingertip"}
OBJECT_TOKENS = {"cube", "object", "obj", "can", "block", "box", "bottle", "cup", "mug", "item", "marker", "tag",
                 "target", "part", "peg", "ball"}

TimingEntry = tuple[str, dict[str, Any], str]  # an alignment.topics entry: (topic, keys, comment)


def draft_spec(summary: BagSummary, name: str | None = None) -> str:
    """A draft task spec (YAML text with comments) that parse_task_spec accepts; raises InspectError
    when no command topic can be chosen."""
    return dump(draft_nodes(summary, name))


def draft_nodes(summary: BagSummary, name: str | None = None) -> list[Node]:
    """The draft task spec as nodes (draft_spec dumps them)."""
    g = summary.guess
    totals = summary.totals
    if g.command is None or g.control_rate_hz is None:
        raise InspectError("cannot draft a task spec: no command-like topic (a Twist / TwistStamped, a Float64 or "
                           "Float64MultiArray named like a command, a JointState named like a command, a "
                           "JointTrajectory) in the bag(s) -> name the command topic(s) with --command TOPIC")
    name = name or feature_base(Path(summary.bags[0].path).stem) or "draft"
    parts = [p.topic for p in g.parts]
    seen = [s for s in totals.values() if observed(s, parts)]
    if not seen and not g.tf_chains:
        raise InspectError("cannot draft a task spec: no stamped JointState, PoseStamped or Vector3Stamped "
                           "topic and no moving tf frame to observe besides the command -> record the robot's "
                           "state stamped")
    used: set[str] = {*parts, *(s.topic for s in seen)}
    tf_timing = g.timing.get(TF_TOPIC) if g.tf_chains else None
    if g.tf_chains:
        used |= {TF_TOPIC, TF_STATIC_TOPIC}  # read by the tf features, recorded for them
    signals, signal_timing = _signals(summary, used)
    entries = _timing_entries(summary, seen, tf_timing) + _part_entries(summary) + signal_timing
    by_log = _clocks_apart(summary, used, entries)
    return [
        *_header(summary, name, g.command, g.control_rate_hz),
        _alignment(summary, g.control_rate_hz, entries, by_log),
        Blank(),
        Entry("observation", block=_observation(summary, seen, tf_timing)),
        Blank(),
        command_entry(summary, g.parts),
        Blank(),
        *signals,
        *_extra_topics(summary, used),
    ]


def _part_entries(summary: BagSummary) -> list[TimingEntry]:
    """The alignment.topics entries of the command parts (an unstamped one: stamp: log, written out;
    the step part only where its stamps are zero: stamp: log)."""
    g = summary.guess
    out = []
    for p in g.parts:
        t = g.timing.get(p.topic)
        if t is None:
            continue
        entry = {"stamp": "log", **t.entry(True)} if not p.stamped else t.entry(True)
        if entry:
            out.append((p.topic, entry, t.why))
    return out


def _sources(paths: Sequence[str], listed: int = 3) -> str:
    """The bags a draft was written from: all of a few; of a folder of per-episode bags, how many in which folders."""
    if len(paths) <= listed:
        return ", ".join(paths)
    folders = list(dict.fromkeys(str(Path(p).parent) for p in paths))
    where = ", ".join(folders[:listed]) + (f" and {len(folders) - listed} more" if len(folders) > listed else "")
    return f"{len(paths)} bags ({paths[0]} ... {paths[-1]}) in {len(folders)} folder(s): {where}"


def _header(summary: BagSummary, name: str, command: str, rate: float) -> list[Node]:
    """The comment that says what this is, and the spec's top-level scalars."""
    g = summary.guess
    out: list[Node] = [
        Comment(f"DRAFT task spec written by fdq-inspect from {_sources([b.path for b in summary.bags])}."),
        Comment("GUESS marks what was guessed from the bag, NOTE what it could not decide. Check every entry,"),
        Comment("then: fdq-convert BAG... --spec THIS_FILE --out data.hdf5"),
    ]
    if g.fresh_at_commands is not None:
        out.append(Comment(f"Preview: with this timing every observation topic has a sample within its window at "
                           f"{100 * g.fresh_at_commands:.1f}% of the {command} stamps."))
    other = [t for t, s in summary.totals.items() if s.other_clock]
    if other:
        out.append(Comment(f"NOTE: the stamps of {', '.join(other)} are on another clock than the receive times "
                           "(sim time, or an unsynchronised machine): their latency and lying stamps are not judged"))
    out += [Comment(f"NOTE: {n}") for n in _lying_notes(summary)]
    out += [Comment(f"NOTE: {n}") for n in g.step_notes]
    steps = "commands" if g.step_source == "command" else f"steps of the {rate:g} Hz grid"
    why = (f"GUESS: the longest episode seen, in {steps}" if g.longest_episode_steps else
           "GUESS: default, no episode seen")
    return out + [
        Entry("schema_version", 1),
        Entry("name", Quoted(name)),
        Entry("description", Quoted("Drafted by fdq-inspect; describe the task here.")),
        Entry("env", {"suite": "none", "name": Quoted(name)}, "read by the simulator only"),
        Entry("control_rate_hz", float(rate), g.control_rate_why),
        Entry("horizon", g.longest_episode_steps or DEFAULT_HORIZON, why),
        Entry("success_ends_episode", True),
    ]


def _timing_entries(summary: BagSummary, seen: Sequence[TopicSummary],
                    tf_timing: TimingGuess | None) -> list[TimingEntry]:
    """The alignment.topics entries of the observed topics and of /tf (where the defaults do not do)."""
    timing = summary.guess.timing
    out = [(s.topic, timing[s.topic].entry(True), timing[s.topic].why) for s in seen
           if s.topic in timing and timing[s.topic].entry(True)]
    if tf_timing is not None and tf_timing.entry(True):
        out.append((TF_TOPIC, tf_timing.entry(True), f"the tf poses' chains, {tf_timing.why}"))
    return out


def _lying_notes(summary: BagSummary) -> list[str]:
    """One line per topic with lying stamps (statistics: further than max_stamp_skew_s from its typical latency)."""
    skew = summary.max_stamp_skew_s
    return [f"{t}: {s.lying_stamps} lying stamp(s): receive time - stamp up to {s.lying_max_s:.3g} s from its typical "
            f"latency ({s.latency_ms:.1f} ms), more than {skew:g} s: the converter would place those messages at "
            "the wrong time -> fix the publisher's clock, or place it by receive time (stamp: log)"
            for t, s in summary.totals.items() if s.lying_stamps and s.lying_max_s is not None
            and s.latency_ms is not None]


def _clocks_apart(summary: BagSummary, used: set[str], entries: Sequence[TimingEntry]) -> str | None:
    """Why every topic must be placed by receive time, or None: the used header stamps are on another
    clock than the receive times and some used topic is placed by receive time (the converter refuses
    to pair the two: fdq_ros/convert/converter.py `_check_one_clock`)."""
    totals = summary.totals
    logged = {t for t, entry, _why in entries if entry.get("stamp") == "log"}
    other = sorted(t for t in used if t in totals and totals[t].other_clock)
    by_log = sorted(t for t in used if t in totals and t != TF_STATIC_TOPIC and (not totals[t].stamped or t in logged))
    if not other or not by_log:
        return None
    return (f"GUESS: receive time for every topic: the header stamps of {', '.join(other)} are on another clock "
            f"(sim time?) and {', '.join(by_log)} has none to place it on that clock")


def _alignment(summary: BagSummary, rate: float, entries: Sequence[TimingEntry], by_log: str | None = None) -> Entry:
    parts = summary.guess.parts
    block: list[Node] = [
        Entry("stamp", "header", "align on header.stamp (the publishers' clock), not on receive time")
        if by_log is None else Entry("stamp", "log", by_log),
        Entry("tolerance_s", Verbatim(f"{round(0.5 / rate, 6):g}"),
              "half a control period: the default max_age_s of every topic"),
        Entry("step_source", "command", "one transition per command message; `grid` for one per period")
        if summary.guess.step_source == "command" else
        Entry("step_source", "grid", "GUESS: one transition per control period, the commands much faster than "
                                     "the observations (see the NOTE at the top)"),
    ]
    if len(parts) > 1:
        block.append(Entry("step_part", parts[0].name, f"{parts[0].topic}'s messages make the steps (the control "
                                                        "rate); the other parts are paired with each step"))
    if summary.max_stamp_skew_s != MAX_STAMP_SKEW_S:
        block.append(Entry("max_stamp_skew_s", float(summary.max_stamp_skew_s), "as given to fdq-inspect"))
    if entries:
        topics: list[Node] = []
        for topic, entry, comment in entries:
            topics += [Comment(f"{topic}: {comment}"), Entry(topic, entry)]
        block.append(Entry("topics", comment="max_age_s: how old a topic's latest sample may be at a step; "
                                             "delay_s: it counts from stamp + delay", block=topics))
    return Entry("alignment", block=block)


def _topic_comment(s: TopicSummary, timing: TimingGuess | None) -> list[Node]:
    out: list[Node] = [Comment(
        f"{s.topic}: {fmt_or_dash(s.rate_hz, '.1f')} Hz, {s.count} messages"
        + (f", latency {s.latency_ms:.1f} ms (p95 {s.latency_p95_ms:.1f})"
           if s.latency_ms is not None and not s.other_clock else "")
        + (f", ~{s.missed} missing ({100 * s.missed_fraction:.1f}%)" if s.missed else "")
        + (": timing in alignment.topics" if timing is not None and timing.entry(True) else ""))]
    out += [Comment(f"NOTE: {n}") for n in (timing.notes if timing is not None else [])]
    return out


def _unique(name: str, taken: set[str]) -> str:
    """`name`, with underscores appended until no other feature has it (then it is taken)."""
    while name in taken:
        name += "_"
    taken.add(name)
    return name


def _observation(summary: BagSummary, seen: Sequence[TopicSummary], tf_timing: TimingGuess | None) -> list[Node]:
    """The observation features: read from topics, looked up in tf, and (commented out) a difference of
    two positions."""
    out: list[Node] = []
    taken: set[str] = set()  # feature names
    positions: list[tuple[str, str | None]] = []  # (feature, frame) of the position blocks read from topics
    for s in seen:
        out += _topic_comment(s, summary.guess.timing.get(s.topic))
        if s.topic in summary.guess.state:
            out.append(Comment(f"{s.topic}: {summary.guess.state[s.topic]}"))
        for fname, fields, names, comment in observation_blocks(s):
            fname = _unique(fname, taken)
            block: list[Node] = [Entry("name", fname, comment), Entry("topic", s.topic), Entry("type", s.type),
                                 Entry("fields", fields)]
            if names:
                block.append(Entry("names", names))
            block += frame_entries(s)
            out.append(Entry(None, block=block))
            if fields[0] == "pose.position.x":
                positions.append((fname, s.content.get("frame_id")))
    tf_positions: list[tuple[str, str | None]] = []
    for c in summary.guess.tf_chains:
        out += _tf_features(c, tf_timing, taken, tf_positions)
    return out + _difference_example(tf_positions + positions)


def _tf_features(c: TfChainGuess, tf_timing: TimingGuess | None, taken: set[str],
                 positions: list[tuple[str, str | None]]) -> list[Node]:
    """A tf chain's position and quaternion features (its position feature added to `positions`)."""
    out: list[Node] = [Comment(f"tf: {c.child} in {c.parent}, composed from {'; '.join(c.edges)}"
                               + (": timing in alignment.topics./tf"
                                  if tf_timing is not None and tf_timing.entry(True) else ""))]
    out += [Comment(f"NOTE: {n}") for n in (c.timing.notes if c.timing is not None else [])]
    for suffix, fields, what in (("pos", TF_POSITION, "position"), ("quat", TF_QUATERNION, "quaternion x, y, z, w")):
        fname = _unique(f"{feature_base(c.child)}_{suffix}", taken)
        out.append(Entry(None, block=[
            Entry("name", fname, f"GUESS: {c.child} moves (/tf) and is a leaf of the tf tree: its {what} "
                                 f"in {c.parent}, the tree's root"),
            Entry("tf", {"parent": Quoted(c.parent), "child": Quoted(c.child)}),
            Entry("fields", fields),
        ]))
        if suffix == "pos":
            positions.append((fname, c.parent))
    return out


def _name_tokens(name: str) -> set[str]:
    return {t for t in re.split(r"[^a-z]+", name.lower()) if t}


def _difference_example(positions: Sequence[tuple[str, str | None]]) -> list[Node]:
    """A commented-out `difference` block, the object's position minus the end effector's (robomimic's
    gripper_to_cube_pos), where the draft has position blocks named like both: which pair is meant,
    and whether it is wanted at all, the user decides. tf positions come first in `positions` (on a
    robot the end effector's pose usually lives in tf)."""
    eef = next(((n, f) for n, f in positions if _name_tokens(n) & EEF_TOKENS), None)
    obj = next(((n, f) for n, f in positions
                if _name_tokens(n) & OBJECT_TOKENS and not _name_tokens(n) & EEF_TOKENS), None)
    if eef is None or obj is None:
        return []

    def stem(n: str) -> str:
        return re.sub(r"_(position|pos)$", "", n)

    out: list[Node] = [Comment(f"GUESS (commented out: you decide): the object's position relative to the end "
                               f"effector, {obj[0]} - {eef[0]}, computed by the converter and the policy node alike")]
    if eef[1] and obj[1] and eef[1] != obj[1]:
        out.append(Comment(f"NOTE: {eef[0]} is in frame {eef[1]}, {obj[0]} in {obj[1]}: their difference means "
                           "something only in one frame"))
    out.append(Entry(None, block=[Entry("name", f"{stem(eef[0])}_to_{stem(obj[0])}"),
                                  Entry("difference", [obj[0], eef[0]])], commented_out=True))
    return out


def _known_type(msgtype: str) -> bool:
    from fdq_ros.spec.task_spec import known_message_types

    return msgtype in set(known_message_types())


def _extra_topics(summary: BagSummary, used: set[str]) -> list[Node]:
    """The recorded topics no feature or signal reads, and a comment for each of a type the spec
    cannot name."""
    totals = summary.totals
    extras = [(t, s) for t, s in totals.items() if t not in used and s.type != "?" and _known_type(s.type)]
    unknown = [(t, s) for t, s in totals.items() if t not in used and not _known_type(s.type)]
    out: list[Node] = []
    if extras:
        out.append(Entry("extra_topics", comment="recorded, not used as features",
                         block=[Entry(None, {"topic": t, "type": s.type}) for t, s in extras]))
    return out + [Comment(f"not listed: {t} ({s.type}) is not a standard ROS 2 Jazzy type") for t, s in unknown]


def _at_rate(s: TopicSummary, rate: float) -> bool:
    """Published at every control step (or faster)."""
    return bool(s.periodic and s.rate_hz and s.rate_hz >= 0.9 * rate)


StampedSignal = tuple[str, str, str | None]  # a signal entry of a stamped JointState: (topic, field, name)


def _signal_field(s: TopicSummary, role: str) -> tuple[str, str | None] | None:
    """(field, name) of `role` in a stamped signal JointState."""
    names = s.content.get("names") or []
    for i, n in enumerate(names):
        if n.lower() == role:
            return f"position[{i}]", n
    return None


def _signals(summary: BagSummary, used: set[str]) -> tuple[list[Node], list[TimingEntry]]:
    """The reward / success / episode (and `signals`) entries, and the alignment.topics entries of
    the signals placed by receive time; the topics they read are added to `used`."""
    g = summary.guess
    rate = float(g.control_rate_hz or 1.0)
    stamped: dict[str, StampedSignal] = {}  # role -> a stamped JointState entry
    scalar: dict[str, TopicSummary] = {}  # role -> a std_msgs scalar without header
    for role in SIGNAL_ROLES:
        topic = getattr(g, role)
        if topic is None:
            continue
        s = summary.totals[topic]
        if s.type == JOINT_STATE:
            found = _signal_field(s, role)
            if found is not None:
                stamped[role] = (topic, *found)
                used.add(topic)
        elif s.type in SCALAR_TYPES or (role == "success" and s.type == EMPTY):
            scalar[role] = s
    out: list[Node] = []
    if "reward" in scalar and not _at_rate(scalar["reward"], rate):
        s = scalar.pop("reward")
        out.append(Comment(f"NOTE: {s.topic} ({s.type}) looks like a reward by its name but has {s.count} messages, "
                           "not one per control step: the converter needs one in every step, so the draft uses the "
                           "sparse success reward"))
    timing: list[TimingEntry] = []
    for role, s in scalar.items():
        used.add(s.topic)
        t = g.timing.get(s.topic)
        if t is None:
            continue
        out += [Comment(f"NOTE: {role} {s.topic}: {n}") for n in t.notes]
        if t.delay_s:
            timing.append((s.topic, {"delay_s": t.delay_s}, t.why))
    out += [_reward(stamped, scalar), _success(summary, stamped, scalar, rate),
            _episode(summary, stamped, scalar, rate)]
    more = _more_signals(summary, stamped)
    if more is not None:
        out.append(more)
    return out + [Blank()], timing


def _stamped_entry(key: str, comment: str, signal: StampedSignal, source: bool = False) -> Entry:
    topic, fld, name = signal
    block: list[Node] = [Entry("source", "topic")] if source else []
    block += [Entry("topic", topic), Entry("type", JOINT_STATE), Entry("field", Quoted(fld)),
              Entry("name", Quoted(name))]
    return Entry(key, comment=comment, block=block)


def _scalar_block(s: TopicSummary) -> list[Node]:
    return [Entry("topic", s.topic), Entry("type", s.type), Entry("field", "data")]


def _reward(stamped: dict[str, StampedSignal], scalar: dict[str, TopicSummary]) -> Entry:
    if "reward" in stamped:
        return _stamped_entry("reward", "GUESS: by its name", stamped["reward"], source=True)
    if "reward" in scalar:
        return Entry("reward", comment="GUESS: by its name; no header stamp: placed by receive time",
                     block=[Entry("source", "topic"), *_scalar_block(scalar["reward"])])
    return Entry("reward", comment="sparse: 1.0 when the success signal is set at the next step",
                 block=[Entry("source", "success")])


def _success(summary: BagSummary, stamped: dict[str, StampedSignal], scalar: dict[str, TopicSummary],
             rate: float) -> Entry:
    g = summary.guess
    if "success" in stamped:
        return _stamped_entry("success", g.success_why or "GUESS: by its name", stamped["success"])
    notes = [Comment(f"NOTE: {n}") for n in g.role_notes if g.success is not None and n.startswith(g.success)]
    if "success" in scalar:
        s = scalar["success"]
        why = f"{g.success_why}; no header stamp: placed by receive time"
        if not _at_rate(s, rate):  # the converter holds it within its episode only, up to the next one
            why += "; it counts in the episode it is published in (or right after its last command)"
        if s.type == EMPTY:  # each message is a success: no field
            return Entry("success", comment=why, block=[*notes, Entry("topic", s.topic), Entry("type", s.type)])
        value: list[Node] = [] if g.success_value is None else [
            Entry("value", int(g.success_value) if g.success_value.is_integer() else g.success_value,
                  comment="GUESS: the task state's success code (see the NOTE)")]
        return Entry("success", comment=why, block=notes + _scalar_block(s) + value)
    return Entry("success", comment="PLACEHOLDER: no success-like topic in the bag (a std_msgs Bool or integer flag "
                                    "named like success, done, goal or complete, or a stamped JointState entry named "
                                    "success)",
                 block=[Comment("-> name the topic that says the task succeeded; the converter refuses this "
                                "placeholder topic"),
                        Entry("topic", PLACEHOLDER_TOPIC), Entry("type", JOINT_STATE),
                        Entry("field", Quoted("position[0]")), Entry("name", "success")])


def _episode(summary: BagSummary, stamped: dict[str, StampedSignal], scalar: dict[str, TopicSummary],
             rate: float) -> Entry:
    g = summary.guess
    if "episode" in stamped:
        return _stamped_entry("episode", "GUESS: by its name", stamped["episode"])
    if "episode" in scalar:
        s = scalar["episode"]
        held = not _at_rate(s, rate)
        cmd_count = summary.totals[g.command].count if g.command else 0
        block = _scalar_block(s) + ([Entry("held", True)] if held else [])
        return Entry("episode", comment="GUESS: by its name; no header stamp: placed by receive time"
                     + (f"; {s.count} messages for {cmd_count} commands: published once per episode, held until it "
                        "changes (GUESS)" if held else ""), block=block)
    bags = len(summary.bags)
    if bags > 1:
        why = f"GUESS: no episode topic in the {bags} bags: one bag is one episode"
    else:
        pauses = summary.totals[g.command].gaps if g.command else 0
        why = ("GUESS: no episode topic: the bag is one episode, split where the commands pause longer than "
               f"alignment.gap_s (one period + tolerance_s); {pauses} pause(s) > {GAP_FACTOR:g} periods seen")
    return Entry("episode", comment=why, block=[Entry("source", "bag")])


def _more_signals(summary: BagSummary, stamped: dict[str, StampedSignal]) -> Entry | None:
    """The further named entries of the stamped signal topics, as `signals`."""
    more: list[Node] = []
    for topic in sorted({t for t, _f, _n in stamped.values()}):
        taken = {n for t, _f, n in stamped.values() if t == topic}
        for i, n in enumerate(summary.totals[topic].content.get("names") or []):
            if n not in taken and re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", n):
                more.append(Entry(n, {"topic": topic, "type": JOINT_STATE, "field": Quoted(f"position[{i}]"),
                                      "name": Quoted(n)}))
    return Entry("signals", comment="the other named entries of the signal topic", block=more) if more else None
