"""Guesses: which topic is the command, which are the success / episode / reward signals, which
topics and tf frames the draft observes, how many episodes there are and how long the longest is.

Kept apart from the statistics (what was measured) and from the draft (how it is written): every
choice the draft makes for the user is made here, with the reason the draft prints next to it.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fdq_ros.convert.inspect.reading import (
    JOINT_STATE,
    POSE_STAMPED,
    SCALAR_TYPES,
    TF_MESSAGE,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
    InspectError,
    TopicRecord,
    looks_like_signals,
)
from fdq_ros.convert.inspect.statistics import TopicSummary, nice_rate
from fdq_ros.convert.inspect.timing import (
    TimingGuess,
    observation_timing,
    signal_timing,
    stale_at_commands,
)
from fdq_ros.spec.task_spec import TF_TOPIC

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary

COMMAND_HINT = re.compile(r"cmd|command|action|setpoint|target|goal", re.IGNORECASE)
COMMAND_TYPES = (JOINT_STATE, TWIST_STAMPED)
SUCCESS_HINT = re.compile(r"success|succeeded|goal_reached|is_success", re.IGNORECASE)
EPISODE_HINT = re.compile(r"episode|trial|demo_index|rollout", re.IGNORECASE)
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

    command: str | None = None
    command_why: str = ""
    control_rate_hz: float | None = None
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


def is_signal_joint_state(s: TopicSummary) -> bool:
    names = s.content.get("names") or []
    return s.type == JOINT_STATE and bool(names) and looks_like_signals(names)


def command_candidates(summary: BagSummary) -> list[TopicSummary]:
    """Stamped topics whose type can carry a command, most plausible first: a command-like name
    (cmd, command, action, ...), then the higher rate."""
    out = [s for s in summary.totals.values()
           if s.type in COMMAND_TYPES and s.stamped and not is_signal_joint_state(s) and s.rate_hz]
    return sorted(out, key=lambda s: (not COMMAND_HINT.search(s.topic), -(s.rate_hz or 0.0), s.topic))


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


def observed(s: TopicSummary, command: str | None) -> bool:
    """A topic the draft observes: stamped, of a type it reads, neither the command nor signals."""
    return s.topic != command and s.stamped and not is_signal_joint_state(s) and bool(observation_blocks(s))


def make_guess(summary: BagSummary, command: str | None) -> Guess:
    """Everything the draft chooses for `summary` (`command`: --command, or None to guess it)."""
    g = Guess()
    totals = summary.totals
    g.command, g.command_why = _command(summary, command)
    if g.command is not None:
        rate = totals[g.command].rate_hz
        g.control_rate_hz = nice_rate(rate) if rate else None
    # signals: stamped JointState entries first (usable), then plain std_msgs scalars (not yet)
    for role, hint in (("success", SUCCESS_HINT), ("episode", EPISODE_HINT), ("reward", REWARD_HINT)):
        setattr(g, role, _signal_topic(summary, role, hint))
    if g.success is not None:
        g.successes = signal_values(totals[g.success], "success").get("rises")
    if g.episode is not None:
        g.episodes = _episode_count(summary, g.episode)
    if g.command is not None and g.control_rate_hz is not None:  # a command always has a rate (_command)
        _alignment(summary, g, g.command, g.control_rate_hz)
    return g


def _command(summary: BagSummary, command: str | None) -> tuple[str | None, str]:
    """The command topic and why: `command` checked, or the likeliest candidate."""
    totals = summary.totals
    if command is not None:
        s = totals.get(command)
        if s is None:
            raise InspectError(f"--command {command}: no such topic in the bag(s); topics: "
                               f"{', '.join(totals)} -> pick one of them")
        if not s.stamped:
            raise InspectError(f"--command {command}: {s.type} has no header stamp, and a task spec "
                               "needs a stamped command -> record it stamped (e.g. sensor_msgs/msg/"
                               "JointState with named axes)")
        if not s.rate_hz:
            raise InspectError(f"--command {command}: no rate can be measured ({s.count} message(s)) "
                               "-> pick the topic that carries the commands at the control rate")
        return command, "given with --command"
    cands = command_candidates(summary)
    if not cands:
        return None, ""
    topic = cands[0].topic
    hinted = bool(COMMAND_HINT.search(topic))
    return topic, (f"GUESS: {'its name looks like a command' if hinted else 'highest rate'} "
                   f"among {', '.join(c.topic for c in cands)}")


def _signal_topic(summary: BagSummary, role: str, hint: re.Pattern[str]) -> str | None:
    """The topic of a signal role: a stamped JointState entry by that name, else a std_msgs scalar
    named like it."""
    for s in summary.totals.values():
        if is_signal_joint_state(s) and role in [n.lower() for n in s.content["names"]]:
            return s.topic
    for s in summary.totals.values():
        if s.type in SCALAR_TYPES and hint.search(s.topic):
            return s.topic
    return None


def _alignment(summary: BagSummary, g: Guess, command: str, rate: float) -> None:
    """The horizon, the tf poses and every topic's timing, against the command's stamps."""
    totals = summary.totals
    g.longest_episode_steps = _longest_episode(summary, command, g.episode)
    g.tf_chains = tf_chain_guesses(summary)
    g.stale_at_commands = stale_at_commands(summary, command, 0.5 / rate, g.tf_chains)
    horizon = g.longest_episode_steps or DEFAULT_HORIZON
    seen = [s for s in totals.values() if observed(s, command)]
    g.timing, g.fresh_at_commands = observation_timing(summary, command, seen, rate, horizon, g.tf_chains)
    for role in SIGNAL_ROLES:
        topic = getattr(g, role)
        if topic is not None and topic not in g.timing and not totals[topic].stamped:
            g.timing[topic] = signal_timing(summary, command, topic, rate)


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
