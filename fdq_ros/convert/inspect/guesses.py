"""Guesses: the command parts, the state and the success topic (by role: roles), the episode and
reward signals, which topics and tf frames the draft observes, how many episodes there are and how
long the longest is, and every topic's timing against the step part.

Kept apart from the statistics (what was measured) and from the draft (how it is written): every
choice the draft makes for the user is made here, with the reason the draft prints next to it.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fdq_ros.convert.inspect.reading import (
    BOOL,
    JOINT_STATE,
    POSE_STAMPED,
    SCALAR_TYPES,
    TF_MESSAGE,
    VECTOR3_STAMPED,
    TopicRecord,
)
from fdq_ros.convert.inspect.roles import (
    EPISODE_NAME,
    PartGuess,
    given_parts,
    guess_parts,
    guess_success,
    is_signal_joint_state,
    set_count,
    state_roles,
)
from fdq_ros.convert.inspect.roles import command_candidates as _candidates
from fdq_ros.convert.inspect.statistics import TopicSummary, nice_rate
from fdq_ros.convert.inspect.steps import grid_steps, guess_steps
from fdq_ros.convert.inspect.timing import (
    TimingGuess,
    observation_timing,
    part_timing,
    signal_timing,
    stale_at_commands,
    step_part_timing,
)
from fdq_ros.spec.task_spec import TF_TOPIC

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary

EPISODE_HINT = EPISODE_NAME
REWARD_HINT = re.compile(r"reward", re.IGNORECASE)
SIGNAL_ROLES = ("success", "episode", "reward")
DEFAULT_HORIZON = 400  # the draft's horizon when no episode can be seen


@dataclass
class TfChainGuess:
    """A tf pose the draft proposes: frame `child` (a leaf of the /tf + /tf_static tree whose own edge
    is on /tf) in frame `parent` (its tree's root). `timing`: the draft's rule applied to the chain's
    composed stream (the stamps of its /tf edges), as to an observation topic."""

    parent: str
    child: str
    stream: str  # as the converter names it: tf:PARENT->CHILD
    edges: list[str]  # the chain, root first: 'world -> panda_link0 (static, /tf_static)'
    dynamic: list[tuple[str, str]]  # (parent, child) of the chain's /tf edges
    timing: TimingGuess | None = None


@dataclass
class Guess:
    """What the draft spec would use, and why (each a topic or None)."""

    command: str | None = None  # the step part's topic (the one of a one-topic command)
    command_why: str = ""
    control_rate_hz: float | None = None
    control_rate_why: str = ""
    step_source: str = "command"  # command, or grid where the step part is much faster than every observation
    aggregate: str | None = None  # the step part's command.aggregate on the grid
    step_notes: list[str] = field(default_factory=list)  # why the steps come from where they do
    parts: list[PartGuess] = field(default_factory=list)  # the command parts, in action order (step part first)
    state: dict[str, str] = field(default_factory=dict)  # JointState topic -> why it is state, not a command
    success_why: str = ""
    success_value: float | None = None  # an enumerated task state's success code (success.value)
    # what the roles could not settle: candidates left out, a success topic that does not fit
    role_notes: list[str] = field(default_factory=list)
    success: str | None = None
    episode: str | None = None
    reward: str | None = None
    episodes: int | None = None  # counted from the episode topic
    successes: int | None = None  # counted from the success topic
    longest_episode_steps: int | None = None  # commands in the longest episode (the horizon guess)
    # alignment preview: per stamped topic, the share of command stamps at which the topic's latest
    # sample stamped at or before is missing or older than half a control period (what the
    # converter's default rule would drop as missing/stale)
    stale_at_commands: dict[str, float] = field(default_factory=dict)
    # the draft's per-topic timing (observation topics, then signals placed by receive time)
    timing: dict[str, TimingGuess] = field(default_factory=dict)
    # share of the command stamps at which every observation topic has a sample under that timing
    fresh_at_commands: float | None = None
    # the tf poses the draft proposes (one per moving leaf frame, in its tree's root); their timing
    # is the /tf entry of `timing`
    tf_chains: list[TfChainGuess] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def has_stamps(s: TopicSummary) -> bool:
    """A header stamp to align on (a TFMessage has one per transform)."""
    return s.stamped or s.type == TF_MESSAGE


def command_candidates(summary: BagSummary) -> list[TopicSummary]:
    """Topics that could be a command part, most plausible first (roles.command_candidates)."""
    return _candidates(summary.totals)


def feature_base(topic: str) -> str:
    """A topic (or frame, or bag) name as a feature name's stem."""
    return re.sub(r"[^A-Za-z0-9_]", "_", topic.strip("/")) or "topic"


def observation_blocks(s: TopicSummary) -> list[tuple[str, list[str], list[str] | None, str]]:
    """(feature name, fields, names or None, comment) for a topic the draft can read."""
    base = feature_base(s.topic)
    if s.type == JOINT_STATE:
        names = s.content.get("names") or []
        blocks = []
        for key in ("position", "velocity"):
            n = s.content.get(key, 0)
            if n:
                fields = [f"{key}[{i}]" for i in range(n)]
                blocks.append((f"{base}_{key}", fields, names if len(names) == n else None, ""))
        return blocks
    if s.type == POSE_STAMPED:
        return [
            (f"{base}_position", ["pose.position.x", "pose.position.y", "pose.position.z"], None, ""),
            (f"{base}_orientation", ["pose.orientation.x", "pose.orientation.y", "pose.orientation.z",
                                     "pose.orientation.w"], None, "quaternion x, y, z, w"),
        ]
    if s.type == VECTOR3_STAMPED:
        return [(base, ["vector.x", "vector.y", "vector.z"], None, "")]
    return []


def observed(s: TopicSummary, commands: Collection[str]) -> bool:
    """A topic the draft observes: stamped, of a type it reads, neither a command part nor signals."""
    return s.topic not in commands and s.stamped and not is_signal_joint_state(s) and bool(observation_blocks(s))


def make_guess(summary: BagSummary, command: Sequence[str] | None) -> Guess:
    """Everything the draft chooses for `summary` (`command`: the --command topics in part order, or
    None / empty to guess them)."""
    g = Guess()
    totals = summary.totals
    if command:
        g.parts = given_parts(totals, command)
    else:
        g.parts, g.role_notes = guess_parts(totals)
    if g.parts:
        step = totals[g.parts[0].topic]
        g.command, g.command_why = step.topic, g.parts[0].why
        g.control_rate_hz = nice_rate(step.rate_hz) if step.rate_hz else None
    g.state = state_roles(totals, g.parts)
    for role, hint in (("episode", EPISODE_HINT), ("reward", REWARD_HINT)):
        setattr(g, role, _signal_topic(summary, role, hint))
    if g.episode is not None:
        g.episodes = _episode_count(summary, g.episode)
    g.success = _signal_topic(summary, "success", None)
    if g.success is None:
        g.success, g.success_why, note, g.success_value = guess_success(totals, _episodes_seen(summary, g))
        g.role_notes += [note] if note else []
    else:
        g.success_why = "GUESS: the entry named success of a stamped JointState of named signals"
    if g.success is not None:
        # an enumerated task state's rises count every verdict, failures too: not a success count
        g.successes = set_count(totals[g.success]) if g.success_value is None else None
    if g.command is not None and g.control_rate_hz is not None:  # a step part always has a rate (roles)
        _alignment(summary, g, g.command)
    return g


def _episodes_seen(summary: BagSummary, g: Guess) -> int:
    """How many episodes the bags hold: by the episode topic, else one per bag, else the step part's
    pauses split the one bag."""
    if g.episodes:
        return g.episodes
    if len(summary.bags) > 1:
        return len(summary.bags)
    return (summary.totals[g.command].gaps + 1) if g.command is not None else 1


def _signal_topic(summary: BagSummary, role: str, hint: re.Pattern[str] | None) -> str | None:
    """The topic of a signal role: a stamped JointState entry by that name, else (with `hint`) a
    std_msgs scalar named like it (an episode index is no Bool)."""
    for s in summary.totals.values():
        if is_signal_joint_state(s) and role in [n.lower() for n in s.content["names"]]:
            return s.topic
    if hint is None:
        return None
    for s in summary.totals.values():
        if s.type in SCALAR_TYPES and hint.search(s.topic) and not (role == "episode" and s.type == BOOL):
            return s.topic
    return None


def episode_starts(totals: dict[str, TopicSummary], records: Sequence[dict[str, TopicRecord]]
                   ) -> list[list[int]] | None:
    """Per bag, the receive times where an episode starts by the episode topic the draft would use
    (None without one): holes in a stream across them are the episodes' ends, not drops."""
    topic = next((s.topic for s in totals.values()
                  if is_signal_joint_state(s) and "episode" in [n.lower() for n in s.content["names"]]), None)
    if topic is None:
        topic = next((s.topic for s in totals.values()
                      if s.type in SCALAR_TYPES and s.type != BOOL and EPISODE_HINT.search(s.topic)), None)
    if topic is None:
        return None
    return [_episode_starts(r[topic]) if topic in r else [] for r in records]


def _alignment(summary: BagSummary, g: Guess, command: str) -> None:
    """The steps (control rate, step source), the horizon, the tf poses and every topic's timing,
    against the command's stamps."""
    totals = summary.totals
    g.tf_chains = tf_chain_guesses(summary)
    parts = {p.topic for p in g.parts}
    seen = [s for s in totals.values() if observed(s, parts)]
    steps = guess_steps(summary, totals[command], seen, g.tf_chains)
    g.control_rate_hz = rate = steps.control_rate_hz
    g.control_rate_why, g.step_source, g.aggregate, g.step_notes = steps.why, steps.step_source, steps.aggregate, \
        steps.notes
    g.longest_episode_steps = _longest_episode(summary, command, g.episode)
    if g.longest_episode_steps and g.step_source == "grid":
        g.longest_episode_steps = grid_steps(g.longest_episode_steps, totals[command], rate)
    g.stale_at_commands = stale_at_commands(summary, command, 0.5 / rate, g.tf_chains)
    horizon = g.longest_episode_steps or DEFAULT_HORIZON
    g.timing, g.fresh_at_commands = observation_timing(summary, command, seen, rate, horizon, g.tf_chains)
    step = step_part_timing(totals[command])
    if step is not None:
        g.timing = {command: step, **g.timing}
    for p in g.parts[1:]:
        g.timing[p.topic] = part_timing(summary, command, totals[p.topic], rate, horizon)
    for role in SIGNAL_ROLES:
        topic = getattr(g, role)
        if topic is not None and topic not in g.timing and not totals[topic].stamped:
            g.timing[topic] = signal_timing(summary, command, topic, rate, grid=g.step_source == "grid")


def tf_chain_guesses(summary: BagSummary) -> list[TfChainGuess]:
    """One chain per moving leaf frame of the tree /tf and /tf_static build, from its tree's root."""
    tree = summary.tf_tree
    out = []
    for frame, e in sorted(tree.parent_edge.items()):
        if e.static or e.topic != TF_TOPIC or not tree.is_leaf(frame):
            continue
        chain = tree.chain(frame)
        root = chain[0].parent if chain else frame
        if root == frame:
            continue  # a cycle: no root to look it up from
        out.append(TfChainGuess(
            root, frame, f"tf:{root}->{frame}",
            [f"{x.name} ({'static' if x.static else 'dynamic'}, {x.topic})" for x in chain],
            [(x.parent, x.child) for x in chain if not x.static]))
    return out


def signal_values(s: TopicSummary, role: str) -> dict[str, Any]:
    """A signal topic's value statistics for `role` (a scalar's data, or the entry named `role`)."""
    values = s.content.get("values", {})
    if "data" in values:
        return values["data"]
    for name, v in values.items():
        if name.lower() == role:
            return v
    return {}


def _episode_starts(record: TopicRecord, role: str = "episode") -> list[int]:
    """Receive times where the episode value changes (its first message included)."""
    v = record.values.get("data")
    if v is None:
        v = next((x for k, x in record.values.items() if k.lower() == role), None)
    return [log for log, _x in v.changes] if v is not None else []


def _episode_count(summary: BagSummary, topic: str) -> int:
    return sum(len(_episode_starts(records[topic])) for records in summary.records if topic in records)


def _longest_episode(summary: BagSummary, command: str, episode: str | None) -> int | None:
    """Commands between consecutive episode starts, bag ends and pauses of the commands longer
    than the converter's default gap (1.5 periods: each ends a segment), the most of any episode."""
    longest = 0
    period = summary.totals[command].period_s
    for records in summary.records:
        if command not in records:
            continue
        logs = np.sort(np.asarray(records[command].logs, dtype=np.int64))
        starts = _episode_starts(records[episode]) if episode is not None and episode in records else []
        edges = np.searchsorted(logs, np.asarray(starts, dtype=np.int64)) if starts else np.zeros(0, int)
        if period and len(logs) > 1:
            pauses = np.flatnonzero(np.diff(logs) > 1.5 * period * 1e9) + 1
            edges = np.concatenate([edges, pauses])
        bounds = np.unique(np.concatenate([[0], edges, [len(logs)]]))
        longest = max(longest, int(np.max(np.diff(bounds))) if len(bounds) > 1 else len(logs))
    return longest or None
