"""fdq-inspect: the first look at a new bag, and a draft task spec to start from.

    fdq-inspect BAG... [--spec-out draft.yaml] [--command TOPIC] [--json summary.json]

Before a bag can be converted someone has to write its task spec, and for that they need to know
what is in it: which topics, at what rate, stamped or not, how late they arrive, where they have
holes. This module reads every message of every topic once (rosbags only, no rclpy: it imports with
rclpy blocked like the rest of fdq_ros.convert) and reports, per topic: type, message count, rate
(median period, and the jitter of the periods around it), whether it has a header stamp, the
stamp-to-receive-time offset (the latency: median and p95), gaps (the largest, the count of those
longer than 3x the median period, and the messages missing in shorter holes), start and end; per
bag its duration and message count; for several bags the same per bag plus totals. TFMessage
topics (/tf, /tf_static) also give their edges (parent -> child frame, count, and for the dynamic
ones rate, jitter, latency and gaps of the per-transform header stamps), printed as the tree.

`--spec-out` writes a draft task spec (docs/task_spec.md) that `load_task_spec` accepts: the
control rate from the command-like topic (or `--command TOPIC`), observation features for
JointState (position, velocity), PoseStamped (position, orientation) and Vector3Stamped topics,
and per observation topic, where the default tolerance would drop steps, an `alignment.topics`
entry from what was measured: `max_age_s` covering its period, jitter (its own and the
command's) and drop holes, `delay_s` its p95 stamp-to-receive latency when that is over LATE_MS.
Reward / success / episode signals: stamped JointState entries by name, or std_msgs scalars
without header (placed by receive time, with a negative `delay_s` when a flag is logged just
after the tick it reports; an episode index published once per episode `held`); without an
episode topic `episode: {source: bag}`. A frame that moves on /tf and is a leaf of the tf tree gets
tf features (position, quaternion) in its tree's root, with an `alignment.topics./tf` entry by the
same rule as the observation topics (measured on the chain's /tf stamps); where an end-effector-like
and an object-like position block are both drafted, a commented-out `difference` of the two is
offered. YAML comments mark every guess and what it could not decide; without a success-like
topic the success signal is a placeholder topic the converter refuses. It is a draft: read it,
fix it, then convert.

Library: `inspect_bags(paths) -> BagSummary` (`.format()`, `.to_dict()`, `.draft_spec()`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.errors import FdqError
from fdq_core.shutdown import interrupt_on_signals, interrupted
from fdq_ros.convert.reader import BagReader, BagReadError
from fdq_ros.convert.sources import BagInput, BagInputError, resolve_bags
from fdq_ros.spec.task_spec import TF_STATIC_TOPIC, TF_TOPIC, TF_TYPE

GAP_FACTOR = 3.0  # a gap: more than this many median periods between two messages
MISSED_FACTOR = 1.5  # shorter holes above this many periods: messages missing (dropped)
# periodic: at least this many messages, this share of the periods within 0.5..1.5 median periods,
# and their std below this fraction of the median; otherwise a topic is irregular (events)
PERIODIC_MIN_COUNT = 10
PERIODIC_SHARE = 0.8
PERIODIC_JITTER = 0.15
OTHER_CLOCK_S = 1.0  # |receive time - stamp| beyond this: the stamps come from another clock
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TF_MESSAGE = TF_TYPE
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"  # one tf edge's transforms (per-transform headers)
SCALAR_TYPES = {f"std_msgs/msg/{n}" for n in (
    "Bool", "Byte", "Char", "Float32", "Float64", "Int8", "Int16", "Int32", "Int64",
    "UInt8", "UInt16", "UInt32", "UInt64")}
SIGNAL_NAMES = ("reward", "success", "episode", "step", "terminated", "truncated", "done")
COMMAND_HINT = re.compile(r"cmd|command|action|setpoint|target|goal", re.IGNORECASE)
COMMAND_TYPES = (JOINT_STATE, TWIST_STAMPED)
SUCCESS_HINT = re.compile(r"success|succeeded|goal_reached|is_success", re.IGNORECASE)
EPISODE_HINT = re.compile(r"episode|trial|demo_index|rollout", re.IGNORECASE)
REWARD_HINT = re.compile(r"reward", re.IGNORECASE)
PLACEHOLDER_TOPIC = "/REPLACE_ME/task_state"  # the draft's success topic when the bag has none
SIGNAL_ROLES = ("success", "episode", "reward")
LATE_MS = 5.0  # a header-stamped observation logged later than this (p95) gets a delay_s in the draft
DEFAULT_HORIZON = 400  # the draft's horizon when no episode can be seen
TF_POSITION = ["translation.x", "translation.y", "translation.z"]  # a tf feature's fields
TF_QUATERNION = ["rotation.x", "rotation.y", "rotation.z", "rotation.w"]
# words in a position block's name that make it the end effector's / an object's (the difference example)
EEF_TOKENS = {"eef", "ee", "hand", "gripper", "tool", "tcp", "flange", "wrist", "effector", "endeffector", "fingertip"}
OBJECT_TOKENS = {"cube", "object", "obj", "can", "block", "box", "bottle", "cup", "mug", "item", "marker", "tag",
                 "target", "part", "peg", "ball"}


class InspectError(FdqError):
    """Bad input or an impossible request; the message names the path and what to do."""


# --------------------------------------------------------------------------------------------
# Reading: one accumulator per (bag, topic)
# --------------------------------------------------------------------------------------------


class _Acc:
    """Everything kept about one topic of one bag while its messages stream past."""

    def __init__(self, msgtype: str) -> None:
        self.msgtype = msgtype
        self.logs = array("q")  # receive times, ns (8 bytes a message, not a Python int's 36)
        self.stamps = array("q")  # header stamps (stamped topics only)
        self.stamped: bool | None = None  # decided by the first message
        self.zero_stamps = 0
        self.undecodable = 0
        # content (what the draft spec needs)
        self.names: list[str] | None = None  # JointState: first message's names
        self.lengths: tuple[int, int, int] | None = None  # JointState: position/velocity/effort
        self.inconsistent = 0  # JointState messages whose names/lengths differ from the first
        self.lo: np.ndarray | None = None  # JointState: per-index min/max of the main array
        self.hi: np.ndarray | None = None
        self.frame_id: str | None = None
        self.values: dict[str, _Values] = {}  # scalar signals: key -> value stats
        self._main = 0  # JointState: which array the range is taken of (position, velocity, effort)
        self._signals: list[_Values] | None = None  # JointState of named signals: one per entry
        # TFMessage: one accumulator per (parent, child) edge, fed each transform (its header stamps)
        self.edges: dict[tuple[str, str], _Acc] = {}

    def add(self, log: int, msg: Any) -> None:
        self.logs.append(log)
        header = getattr(msg, "header", None)
        if self.stamped is None:
            self.stamped = header is not None and hasattr(header, "stamp")
            if self.stamped:
                self.frame_id = str(getattr(header, "frame_id", "")) or None
        if self.stamped:
            st = header.stamp
            stamp = st.sec * 1_000_000_000 + st.nanosec
            self.stamps.append(stamp)
            if stamp == 0:
                self.zero_stamps += 1
        if self.msgtype == JOINT_STATE:
            self._joint_state(log, msg)
        elif self.msgtype == TF_MESSAGE:
            for tr in msg.transforms:
                edge = (str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/"))
                acc = self.edges.get(edge)
                if acc is None:
                    acc = self.edges[edge] = _Acc(TRANSFORM_STAMPED)
                acc.add(log, tr)
        elif self.msgtype in SCALAR_TYPES:
            self.values.setdefault("data", _Values()).add(log, float(msg.data))

    def _joint_state(self, log: int, msg: Any) -> None:
        position, velocity, effort = msg.position, msg.velocity, msg.effort
        lengths = (len(position), len(velocity), len(effort))
        if self.lengths is None:
            self.names, self.lengths = [str(n) for n in msg.name], lengths
            self._main = 0 if lengths[0] else 1 if lengths[1] else 2
            if _looks_like_signals(self.names) and lengths[0] == len(self.names):
                self._signals = [self.values.setdefault(n, _Values()) for n in self.names]
        elif lengths != self.lengths or len(msg.name) != len(self.names):
            self.inconsistent += 1
            return
        arr = (position, velocity, effort)[self._main]
        if self.lo is None:
            self.lo = np.array(arr, dtype=np.float64)
            self.hi = self.lo.copy()
        else:
            np.minimum(self.lo, arr, out=self.lo)
            np.maximum(self.hi, arr, out=self.hi)
        if self._signals is not None:
            for stats, x in zip(self._signals, np.asarray(arr, dtype=np.float64).tolist(), strict=True):
                stats.add(log, x)


class _Values:
    """A scalar signal's values: range, non-zero count, rising edges, and where it changes."""

    def __init__(self) -> None:
        self.count = 0
        self.lo = math.inf
        self.hi = -math.inf
        self.nonzero = 0
        self.rises = 0  # zero -> non-zero (a success flag's episodes)
        self.last: float | None = None
        self.changes: list[tuple[int, float]] = []  # (log time, new value), the first included
        self.distinct: set[float] = set()

    def add(self, log: int, x: float) -> None:
        self.count += 1
        self.lo, self.hi = min(self.lo, x), max(self.hi, x)
        if x:
            self.nonzero += 1
            if not self.last:
                self.rises += 1
        if x != self.last:
            self.changes.append((log, x))
        if len(self.distinct) <= 20:
            self.distinct.add(x)
        self.last = x

    def to_dict(self) -> dict[str, Any]:
        return {
            "min": self.lo, "max": self.hi, "nonzero": self.nonzero, "rises": self.rises,
            "changes": len(self.changes),
            "distinct": sorted(self.distinct) if len(self.distinct) <= 20 else None,
        }


def _looks_like_signals(names: Sequence[str]) -> bool:
    """A JointState used as a named scalar vector (like the sim's /fdq/task_state)."""
    return any(n.lower() in SIGNAL_NAMES for n in names)


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def _ms(ns: float | None) -> float | None:
    return None if ns is None else float(ns) / 1e6


@dataclass
class TopicSummary:
    """One topic of one bag (or of all bags, in the totals). Times in seconds unless named _ms."""

    topic: str
    type: str
    count: int
    stamped: bool  # has a header stamp
    period_from: str  # 'header' (stamps) or 'log' (receive times)
    periodic: bool  # a stream at a rate (else irregular: events, once-per-episode messages)
    rate_hz: float | None
    period_s: float | None  # median period
    jitter_ms: float | None  # std of the periods within 0.5..1.5 median periods
    latency_ms: float | None  # median of receive time - header stamp
    latency_p95_ms: float | None
    latency_min_ms: float | None
    largest_gap_s: float | None
    gaps: int  # periods > GAP_FACTOR x median (pauses, outages, episode resets)
    missed: int  # messages missing in shorter holes (MISSED_FACTOR..GAP_FACTOR periods)
    out_of_order: int  # header stamps going backwards in receive order
    zero_stamps: int
    start_ns: int  # first / last receive time
    end_ns: int
    first_stamp_ns: int | None
    last_stamp_ns: int | None
    undecodable: int = 0
    bags: int = 1  # how many bags hold the topic
    hole_periods: int = 1  # the longest drop hole, in median periods (1: none; 2: one message missing)
    content: dict[str, Any] = field(default_factory=dict)

    @property
    def other_clock(self) -> bool:
        """The stamps and the receive times come from different clocks (sim time, no sync)."""
        return self.latency_ms is not None and abs(self.latency_ms) > OTHER_CLOCK_S * 1e3

    @property
    def missed_fraction(self) -> float:
        return self.missed / (self.count + self.missed) if self.count + self.missed else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["missed_fraction"] = self.missed_fraction
        return d


def _summarise(topic: str, accs: list[_Acc]) -> TopicSummary:
    """Statistics over one topic's accumulators (one per bag: periods never span two bags)."""
    msgtype = accs[0].msgtype
    stamped = any(a.stamped for a in accs)
    zero = sum(a.zero_stamps for a in accs)
    use_stamps = stamped and zero == 0
    periods, latencies, out_of_order = [], [], 0
    first_stamp = last_stamp = None
    for a in accs:
        logs = np.frombuffer(a.logs, dtype=np.int64)
        times = np.frombuffer(a.stamps, dtype=np.int64) if use_stamps else logs
        if len(times) > 1:
            periods.append(np.diff(np.sort(times)))
        if stamped and a.stamps:
            stamps = np.frombuffer(a.stamps, dtype=np.int64)
            latencies.append(logs - stamps)
            out_of_order += int(np.count_nonzero(np.diff(stamps) < 0))
            lo, hi = int(stamps.min()), int(stamps.max())
            first_stamp = lo if first_stamp is None else min(first_stamp, lo)
            last_stamp = hi if last_stamp is None else max(last_stamp, hi)
    p = np.concatenate(periods) if periods else np.zeros(0, dtype=np.int64)
    median = float(np.median(p)) if len(p) else None
    rate = jitter = largest = None
    gaps = missed = 0
    periodic = False
    if median:
        rate = 1e9 / median
        normal = p[(p > 0.5 * median) & (p < 1.5 * median)]
        jitter = float(np.std(normal)) / 1e6 if len(normal) > 1 else 0.0
        largest = float(p.max()) / 1e9
        count = sum(len(a.logs) for a in accs)
        periodic = (count >= PERIODIC_MIN_COUNT and len(normal) >= PERIODIC_SHARE * len(p)
                    and jitter * 1e6 < PERIODIC_JITTER * median)
    hole_periods = 1
    if periodic:
        gaps = int(np.count_nonzero(p > GAP_FACTOR * median))
        holes = p[(p > MISSED_FACTOR * median) & (p <= GAP_FACTOR * median)]
        missed = int(np.sum(np.rint(holes / median) - 1)) if len(holes) else 0
        hole_periods = int(np.max(np.rint(holes / median))) if len(holes) else 1
    lat = np.concatenate(latencies) if latencies else None
    return TopicSummary(
        topic=topic, type=msgtype, count=sum(len(a.logs) for a in accs), stamped=stamped,
        period_from="header" if use_stamps else "log", periodic=periodic, rate_hz=rate,
        period_s=None if median is None else median / 1e9, jitter_ms=jitter,
        latency_ms=None if lat is None else _ms(np.median(lat)),
        latency_p95_ms=None if lat is None else _ms(np.percentile(lat, 95)),
        latency_min_ms=None if lat is None else _ms(lat.min()),
        largest_gap_s=largest, gaps=gaps, missed=missed, out_of_order=out_of_order,
        zero_stamps=zero, start_ns=min(int(np.min(a.logs)) for a in accs),
        end_ns=max(int(np.max(a.logs)) for a in accs),
        first_stamp_ns=first_stamp, last_stamp_ns=last_stamp,
        undecodable=sum(a.undecodable for a in accs), bags=len(accs), hole_periods=hole_periods,
        content=_content(accs),
    )


def _content(accs: list[_Acc]) -> dict[str, Any]:
    a = accs[0]
    out: dict[str, Any] = {}
    if a.frame_id:
        out["frame_id"] = a.frame_id
    if a.msgtype == JOINT_STATE and a.lengths is not None:
        out["names"] = a.names
        out["position"], out["velocity"], out["effort"] = a.lengths
        out["inconsistent"] = sum(x.inconsistent for x in accs)
        los = [x.lo for x in accs if x.lo is not None and x.lo.shape == a.lo.shape]
        his = [x.hi for x in accs if x.hi is not None and x.hi.shape == a.lo.shape]
        if los:
            out["min"] = np.min(los, axis=0).tolist()
            out["max"] = np.max(his, axis=0).tolist()
    keys = [k for k in a.values]
    if keys:
        merged = {}
        for k in keys:
            stats = [x.values[k] for x in accs if k in x.values]
            total = _Values()
            for s in stats:
                total.count += s.count
                total.lo, total.hi = min(total.lo, s.lo), max(total.hi, s.hi)
                total.nonzero += s.nonzero
                total.rises += s.rises
                total.changes += s.changes
                total.distinct |= s.distinct
            merged[k] = total.to_dict()
        out["values"] = merged
    return out


@dataclass
class TfEdge:
    """One parent -> child edge of tf as one TFMessage topic carries it. `stats` treats the edge's
    transforms as a stamped stream (each transform's header stamp): count, rate, jitter, latency,
    gaps, as for a stamped topic."""

    topic: str
    parent: str
    child: str
    static: bool  # carried by a tf_static topic (published once, latched)
    stats: TopicSummary

    @property
    def count(self) -> int:
        return self.stats.count

    @property
    def name(self) -> str:
        return f"{self.parent} -> {self.child}"

    def to_dict(self) -> dict[str, Any]:
        return {"topic": self.topic, "parent": self.parent, "child": self.child, "static": self.static,
                "count": self.count, "stats": self.stats.to_dict()}


def _is_static_tf(topic: str) -> bool:
    return topic.rstrip("/").endswith("tf_static")


def _tf_edges(by_topic: dict[str, list[_Acc]]) -> list[TfEdge]:
    """The edges of every TFMessage topic, summarised over the accumulators given (one per bag)."""
    out = []
    for topic, accs in sorted(by_topic.items()):
        if accs[0].msgtype != TF_MESSAGE:
            continue
        for edge in sorted({e for a in accs for e in a.edges}):
            parts = [a.edges[edge] for a in accs if edge in a.edges]
            out.append(TfEdge(topic, *edge, _is_static_tf(topic), _summarise(f"{edge[0]} -> {edge[1]}", parts)))
    return out


@dataclass
class TfTree:
    """The frames /tf and /tf_static connect (the ones a task spec's tf features read): each child's
    edge (the first seen where tf disagrees), leaves, the chain from a root down to a frame."""

    parent_edge: dict[str, TfEdge]  # child frame -> its edge
    conflicts: dict[str, list[str]]  # child frame -> the parents seen, where more than one

    @classmethod
    def of(cls, edges: Sequence[TfEdge], topics: Sequence[str] = (TF_TOPIC, TF_STATIC_TOPIC)) -> TfTree:
        parent_edge: dict[str, TfEdge] = {}
        parents: dict[str, set[str]] = {}
        for e in edges:
            if e.topic not in topics:
                continue
            parent_edge.setdefault(e.child, e)
            parents.setdefault(e.child, set()).add(e.parent)
        return cls(parent_edge, {c: sorted(p) for c, p in parents.items() if len(p) > 1})

    def chain(self, frame: str) -> list[TfEdge]:
        """The edges from the root of `frame`'s tree down to it (stops at a cycle)."""
        out: list[TfEdge] = []
        while frame in self.parent_edge and len(out) <= len(self.parent_edge):
            e = self.parent_edge[frame]
            out.append(e)
            frame = e.parent
        return out[::-1]

    def is_leaf(self, frame: str) -> bool:
        return all(e.parent != frame for e in self.parent_edge.values())


@dataclass
class BagStats:
    """One bag: where, how long, how many messages, its topics and its tf edges."""

    path: str
    storage: str
    start_ns: int
    end_ns: int
    messages: int
    topics: dict[str, TopicSummary]
    problems: list[str] = field(default_factory=list)
    tf: list[TfEdge] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "storage": self.storage, "start_ns": self.start_ns, "end_ns": self.end_ns,
            "duration_s": self.duration_s, "messages": self.messages, "problems": self.problems,
            "topics": {t: s.to_dict() for t, s in self.topics.items()},
            "tf": [e.to_dict() for e in self.tf],
        }


@dataclass
class TimingGuess:
    """The draft's `alignment.topics` entry for one topic (what it measured, what it chose, why).

    Observation topics: `stamp` (header, or log when the stamps are zero), `delay_s` (the p95
    stamp-to-receive latency, rounded up to the ms, when above LATE_MS), `max_age_s` (a hold window
    covering the topic's period, jitter and drop holes; None: the default tolerance_s does), and the
    share of the command stamps at which its latest sample is older than tolerance_s (`old_default`)
    or missing / older than the chosen window (`stale`). Signals placed by receive time: `delay_s`
    < 0 when they are logged after the control tick they report (`offset_ms`: median, min, max of
    their receive times minus the nearest command stamp, folded into one period)."""

    topic: str
    stamp: str = "header"
    delay_s: float = 0.0
    max_age_s: float | None = None
    old_default: float | None = None
    stale: float | None = None
    offset_ms: tuple[float, float, float] | None = None
    why: str = ""
    notes: list[str] = field(default_factory=list)  # what the draft cannot decide for it

    def entry(self, has_header: bool) -> dict[str, Any]:
        """The keys the spec needs (empty: the defaults do)."""
        out: dict[str, Any] = {}
        if has_header and self.stamp != "header":
            out["stamp"] = self.stamp
        if self.max_age_s is not None:
            out["max_age_s"] = self.max_age_s
        if self.delay_s:
            out["delay_s"] = self.delay_s
        return out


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


@dataclass
class BagSummary:
    """What `inspect_bags` found: per bag, totals over all bags, notes and guesses."""

    bags: list[BagStats]
    totals: dict[str, TopicSummary]
    guess: Guess
    notes: list[str]
    tf: list[TfEdge] = field(default_factory=list)  # the tf edges over all bags
    _accs: list[dict[str, _Acc]] = field(repr=False, default_factory=list)

    @property
    def tf_tree(self) -> TfTree:
        return TfTree.of(self.tf)

    @property
    def messages(self) -> int:
        return sum(b.messages for b in self.bags)

    @property
    def duration_s(self) -> float:
        """Summed over the bags (a pause between two bags does not count)."""
        return sum(b.duration_s for b in self.bags)

    def to_dict(self) -> dict[str, Any]:
        return {
            "bags": [b.to_dict() for b in self.bags],
            "total": {"bags": len(self.bags), "messages": self.messages, "duration_s": self.duration_s,
                      "topics": {t: s.to_dict() for t, s in self.totals.items()},
                      "tf": [e.to_dict() for e in self.tf]},
            "guess": self.guess.to_dict(),
            "notes": self.notes,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def format(self) -> str:
        return format_summary(self)

    def draft_spec(self, name: str | None = None) -> str:
        return draft_spec(self, name=name)


def inspect_bags(paths: Sequence[str | Path], *, command: str | None = None,
                 salvage: bool = False) -> BagSummary:
    """Read every message of the bags behind `paths` (resolve_bags) once; raises InspectError."""
    try:
        inputs = resolve_bags(paths)
    except BagInputError as err:
        raise InspectError(_with_hint(str(err))) from None
    bags, accs_all = [], []
    for bag in inputs:
        stats, accs = _inspect_one(bag, salvage)
        bags.append(stats)
        accs_all.append(accs)
    by_topic: dict[str, list[_Acc]] = {}
    for accs in accs_all:
        for topic, acc in accs.items():
            by_topic.setdefault(topic, []).append(acc)
    totals = {t: _summarise(t, a) for t, a in sorted(by_topic.items())}
    summary = BagSummary(bags, totals, Guess(), [], tf=_tf_edges(by_topic), _accs=accs_all)
    summary.guess = _guess(summary, command)
    summary.notes = _notes(summary)
    return summary


def _with_hint(message: str) -> str:
    if "expected" in message or "->" in message:
        return message
    return f"{message} -> give a rosbag2 directory, a .mcap or .db3 file, or a folder holding bags"


def _inspect_one(bag: BagInput, salvage: bool) -> tuple[BagStats, dict[str, _Acc]]:
    try:
        with BagReader(bag, salvage=salvage) as reader:
            if not reader.topics or all(c.expected == 0 for c in reader.counts.values()):
                raise InspectError(f"{bag.label}: the bag is empty (no messages) -> record some data, "
                                   "or leave this bag out")
            accs = {t: _Acc(ty) for t, ty in sorted(reader.topics.items())}
            for topic, log, msg in reader.messages(list(reader.topics)):
                accs[topic].add(log, msg)
            problems = reader.integrity_problems(list(reader.topics))
            for topic, counts in reader.counts.items():
                accs[topic].undecodable = counts.undecodable
    except BagReadError as err:
        raise InspectError(str(err)) from None
    accs = {t: a for t, a in accs.items() if a.logs}
    if not accs:
        raise InspectError(f"{bag.label}: no message could be read -> the bag is empty or damaged; "
                           "try --salvage, or leave this bag out")
    topics = {t: _summarise(t, [a]) for t, a in accs.items()}
    stats = BagStats(
        path=str(bag.path), storage=bag.storage,
        start_ns=min(s.start_ns for s in topics.values()), end_ns=max(s.end_ns for s in topics.values()),
        messages=sum(s.count for s in topics.values()), topics=topics, problems=problems,
        tf=_tf_edges({t: [a] for t, a in accs.items()}),
    )
    return stats, accs


# --------------------------------------------------------------------------------------------
# Guesses (what the draft spec uses)
# --------------------------------------------------------------------------------------------


def _has_stamps(s: TopicSummary) -> bool:
    """A header stamp to align on (a TFMessage has one per transform)."""
    return s.stamped or s.type == TF_MESSAGE


def _is_signal_joint_state(s: TopicSummary) -> bool:
    names = s.content.get("names") or []
    return s.type == JOINT_STATE and bool(names) and _looks_like_signals(names)


def command_candidates(summary: BagSummary) -> list[TopicSummary]:
    """Stamped topics whose type can carry a command, most plausible first: a command-like name
    (cmd, command, action, ...), then the higher rate."""
    out = [s for s in summary.totals.values()
           if s.type in COMMAND_TYPES and s.stamped and not _is_signal_joint_state(s) and s.rate_hz]
    return sorted(out, key=lambda s: (not COMMAND_HINT.search(s.topic), -(s.rate_hz or 0.0), s.topic))


def _nice_rate(rate: float) -> float:
    r = round(rate)
    return float(r) if r and abs(rate - r) < 0.02 * rate else round(rate, 1)


def _guess(summary: BagSummary, command: str | None) -> Guess:
    g = Guess()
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
        g.command, g.command_why = command, "given with --command"
    else:
        cands = command_candidates(summary)
        if cands:
            g.command = cands[0].topic
            hinted = bool(COMMAND_HINT.search(g.command))
            g.command_why = (f"GUESS: {'its name looks like a command' if hinted else 'highest rate'} "
                             f"among {', '.join(c.topic for c in cands)}")
    if g.command is not None:
        rate = totals[g.command].rate_hz
        g.control_rate_hz = _nice_rate(rate) if rate else None
    # signals: stamped JointState entries first (usable), then plain std_msgs scalars (not yet)
    for role, hint in (("success", SUCCESS_HINT), ("episode", EPISODE_HINT), ("reward", REWARD_HINT)):
        found = None
        for s in totals.values():
            if _is_signal_joint_state(s) and role in [n.lower() for n in s.content["names"]]:
                found = s.topic
                break
        if found is None:
            for s in totals.values():
                if s.type in SCALAR_TYPES and hint.search(s.topic):
                    found = s.topic
                    break
        setattr(g, role, found)
    if g.success is not None:
        g.successes = _signal_values(totals[g.success], "success").get("rises")
    if g.episode is not None:
        g.episodes = _episode_count(summary, g.episode)
    if g.command is not None:
        g.longest_episode_steps = _longest_episode(summary, g.command, g.episode)
        g.tf_chains = _tf_chain_guesses(summary)
        g.stale_at_commands = _stale_at_commands(summary, g.command, 0.5 / g.control_rate_hz, g.tf_chains)
        horizon = g.longest_episode_steps or DEFAULT_HORIZON
        g.timing, g.fresh_at_commands = _observation_timing(summary, g.command, g.control_rate_hz, horizon,
                                                            g.tf_chains)
        for role in SIGNAL_ROLES:
            topic = getattr(g, role)
            if topic is not None and topic not in g.timing and not totals[topic].stamped:
                g.timing[topic] = _signal_timing(summary, g.command, topic, g.control_rate_hz)
    return g


def _ages_at_commands(summary: BagSummary, command: str, topic: str, stamp: str = "header",
                      delay_ns: int = 0, source: Sequence[_Acc | None] | None = None) -> dict[int, np.ndarray]:
    """Per bag (index) holding both topics: at each command stamp, the age of `topic`'s latest
    sample placed at or before it (its header stamp or receive time, plus `delay_ns`: the
    converter's rule), -1 where there is none yet. Bags whose `topic` has zero stamps are left
    out for `stamp='header'`. `source`: per bag, the samples to use instead of `topic`'s (a tf chain)."""
    out: dict[int, np.ndarray] = {}
    for b, accs in enumerate(summary._accs):
        cmd = accs.get(command)
        acc = accs.get(topic) if source is None else source[b]
        if cmd is None or acc is None or not cmd.stamped or not cmd.stamps:
            continue
        if stamp == "header" and (not acc.stamped or acc.zero_stamps or not acc.stamps):
            continue
        cs = np.asarray(cmd.stamps, dtype=np.int64)
        ts = np.sort(np.asarray(acc.stamps if stamp == "header" else acc.logs, dtype=np.int64)) + delay_ns
        idx = np.searchsorted(ts, cs, side="right") - 1
        out[b] = np.where(idx >= 0, cs - ts[np.maximum(idx, 0)], -1)
    return out


def _stale_share(ages: dict[int, np.ndarray], tol: int) -> float | None:
    if not ages:
        return None
    a = np.concatenate(list(ages.values()))
    return float(np.count_nonzero((a < 0) | (a > tol))) / len(a)


def _stale_at_commands(summary: BagSummary, command: str, tolerance_s: float,
                       chains: Sequence[TfChainGuess] = ()) -> dict[str, float]:
    """For each other stamped topic (and each tf chain, by its stream name): the share of command
    stamps where its latest sample stamped at or before the command is missing or older than
    `tolerance_s` (the converter's default rule)."""
    tol = int(round(tolerance_s * 1e9))
    topics = sorted({t for accs in summary._accs for t in accs if t != command})
    out: dict[str, float] = {}
    for topic in topics:
        share = _stale_share(_ages_at_commands(summary, command, topic), tol)
        if share is not None:
            out[topic] = share
    for chain in chains:
        share = _stale_share(_ages_at_commands(summary, command, chain.stream, source=_chain_accs(summary, chain)),
                             tol)
        if share is not None:
            out[chain.stream] = share
    return out


def _observed(s: TopicSummary, command: str | None) -> bool:
    """A topic the draft observes: stamped, of a type it reads, neither the command nor signals."""
    return s.topic != command and s.stamped and not _is_signal_joint_state(s) and bool(_observation_blocks(s))


def _hold_s(s: TopicSummary, command_jitter_ms: float = 0.0) -> float:
    """How old a periodic topic's latest sample can get at a step: its longest drop hole (one
    period without drops) plus a margin, three times the jitter of its period and the command's
    together (half a period when it drops messages: the holes' neighbours jitter too, and a second
    drop can come close), rounded up to 10 ms (to the ms below 50 ms)."""
    period = float(s.period_s or 0.0)
    jitter = math.hypot(s.jitter_ms or 0.0, command_jitter_ms) / 1e3
    holes = s.hole_periods if s.missed else 1
    raw = holes * period + max(3.0 * jitter, 0.5 * period if s.missed else 0.0)
    step = 0.01 if raw >= 0.05 else 0.001
    return round(max(1, math.ceil(raw / step - 0.1)) * step, 3)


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


def _tf_chain_guesses(summary: BagSummary) -> list[TfChainGuess]:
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


def _chain_accs(summary: BagSummary, chain: TfChainGuess) -> list[_Acc | None]:
    """Per bag, the chain's composed stream as the converter emits it: a sample at each stamp of one
    of its /tf edges (None where the bag lacks one of them)."""
    out: list[_Acc | None] = []
    for accs in summary._accs:
        tf = accs.get(TF_TOPIC)
        edges = tf.edges if tf is not None else {}
        parts = [edges[e] for e in chain.dynamic if e in edges]
        if not parts or len(parts) < len(chain.dynamic):
            out.append(None)
            continue
        stamps = np.concatenate([np.frombuffer(p.stamps, dtype=np.int64) for p in parts])
        logs = np.concatenate([np.frombuffer(p.logs, dtype=np.int64) for p in parts])
        order = np.lexsort((logs, stamps))
        stamps, logs = stamps[order], logs[order]
        first = np.concatenate([[True], np.diff(stamps) != 0]) if len(stamps) else np.zeros(0, bool)
        acc = _Acc(TRANSFORM_STAMPED)
        acc.stamped = True
        acc.stamps = array("q", stamps[first].tolist())
        acc.logs = array("q", logs[first].tolist())
        acc.zero_stamps = int(np.count_nonzero(stamps[first] == 0))
        out.append(acc)
    return out


class _Fresh:
    """Per bag, which command stamps have a sample of every observed stream within its window."""

    def __init__(self, summary: BagSummary, command: str) -> None:
        self.ok: dict[int, np.ndarray] = {}
        for b, accs in enumerate(summary._accs):
            cmd = accs.get(command)
            if cmd is not None and cmd.stamped and cmd.stamps:
                self.ok[b] = np.ones(len(cmd.stamps), dtype=bool)

    def add(self, ages: dict[int, np.ndarray], window_s: float) -> float | None:
        """AND in one stream under its window; returns its share of missing/stale command stamps."""
        window = round(window_s * 1e9)
        bad = 0
        for b, ok in self.ok.items():
            mine = (ages[b] >= 0) & (ages[b] <= window) if b in ages else np.zeros(len(ok), dtype=bool)
            ok &= mine
            bad += int(np.count_nonzero(~mine))
        n = sum(len(f) for f in self.ok.values())
        return bad / n if n else None

    @property
    def share(self) -> float | None:
        n = sum(len(f) for f in self.ok.values())
        return sum(int(np.count_nonzero(f)) for f in self.ok.values()) / n if n else None


def _stream_timing(summary: BagSummary, command: str, s: TopicSummary, source: Sequence[_Acc | None] | None,
                   rate: float, horizon: int) -> tuple[TimingGuess, dict[int, np.ndarray]]:
    """The draft's rule for one observed stream (a topic, or a tf chain with its per-bag `source`):
    stamp source, delay from the p95 latency, a hold window where tolerance_s is too short; and the
    ages at the command stamps under that timing."""
    tol_s = 0.5 / rate
    cmd_jitter = summary.totals[command].jitter_ms or 0.0
    t = TimingGuess(s.topic, stamp="log" if s.zero_stamps else "header")
    if t.stamp == "header" and s.latency_p95_ms is not None and not s.other_clock and s.latency_p95_ms > LATE_MS:
        t.delay_s = math.ceil(s.latency_p95_ms - 1e-6) / 1e3
    ages = _ages_at_commands(summary, command, s.topic, t.stamp, round(t.delay_s * 1e9), source)
    every = np.concatenate(list(ages.values())) if ages else np.zeros(0, dtype=np.int64)
    t.old_default = float(np.count_nonzero(every > round(tol_s * 1e9))) / len(every) if len(every) else None
    if s.periodic and s.period_s and t.old_default:
        hold = _hold_s(s, cmd_jitter)
        if hold > tol_s:
            t.max_age_s = min(hold, horizon / rate)
    elif not s.periodic and t.old_default:
        t.notes.append(f"irregular ({s.count} messages): at {100 * t.old_default:.0f}% of the commands its "
                       f"latest sample is older than tolerance_s ({tol_s * 1e3:g} ms): set max_age_s by hand")
    if t.stamp == "log":
        t.notes.append(f"{s.zero_stamps} messages have a zero header stamp: placed by receive time (stamp: log)")
    return t, ages


def _observation_timing(summary: BagSummary, command: str, rate: float, horizon: int,
                        chains: Sequence[TfChainGuess] = ()) -> tuple[dict[str, TimingGuess], float | None]:
    """The draft's timing of each observed topic and of /tf (one entry for all the proposed tf
    chains: the widest window, the largest delay), and the share of the command stamps at which
    every one of them has a sample within its window under that timing."""
    tol_s = 0.5 / rate
    out: dict[str, TimingGuess] = {}
    fresh = _Fresh(summary, command)
    for s in summary.totals.values():
        if not _observed(s, command):
            continue
        t, ages = _stream_timing(summary, command, s, None, rate, horizon)
        t.stale = fresh.add(ages, t.max_age_s or tol_s)
        t.why = _timing_why(s, t, rate)
        out[s.topic] = t
    sources = []
    for chain in chains:
        source = _chain_accs(summary, chain)
        present = [a for a in source if a is not None]
        if not present:
            continue
        s = _summarise(chain.stream, present)
        chain.timing, _ages = _stream_timing(summary, command, s, source, rate, horizon)
        sources.append((chain, source, s))
    if sources:
        timed = [c.timing for c, _src, _s in sources if c.timing is not None]
        windows = [x.max_age_s for x in timed if x.max_age_s is not None]
        t = TimingGuess(TF_TOPIC, stamp="log" if any(x.stamp == "log" for x in timed) else "header",
                        delay_s=max(x.delay_s for x in timed), max_age_s=max(windows) if windows else None,
                        notes=[n for x in timed for n in x.notes])
        olds = [x.old_default for x in timed if x.old_default is not None]
        t.old_default = max(olds) if olds else None
        stale = []
        for chain, source, cs in sources:
            ages = _ages_at_commands(summary, command, chain.stream, t.stamp, round(t.delay_s * 1e9), source)
            got = fresh.add(ages, t.max_age_s or tol_s)
            if chain.timing is not None:
                chain.timing.stale = got
                chain.timing.why = _timing_why(cs, chain.timing, rate)
            stale.append(got or 0.0)
        t.stale = max(stale)
        t.why = "; ".join(f"{c.stream}: {c.timing.why}" for c, _src, _s in sources if c.timing is not None)
        out[TF_TOPIC] = t
    return out, fresh.share if out else None


def _timing_why(s: TopicSummary, t: TimingGuess, rate: float) -> str:
    """The comment on an observation topic's timing entry."""
    seen = [f"{_nice_rate(s.rate_hz):g} Hz" if s.rate_hz else "irregular"]
    if s.periodic and s.jitter_ms and s.period_s and s.jitter_ms > 0.02 * s.period_s * 1e3:
        seen.append(f"{s.jitter_ms:.1f} ms jitter")
    if s.missed:
        seen.append(f"~{s.missed} missing (holes of up to {s.hole_periods} periods)")
    if t.delay_s:
        seen.append(f"{s.latency_ms:.0f} ms late (p95 {s.latency_p95_ms:.1f})")
    done = []
    if t.max_age_s is not None:
        done.append(f"hold up to {t.max_age_s * 1e3:.0f} ms ({t.max_age_s * rate:.1f} control periods)")
    if t.delay_s:
        done.append(f"count from stamp + {t.delay_s * 1e3:.0f} ms")
    if t.stamp == "log":
        done.append("place by receive time")
    text = ", ".join(seen) + (": " + ", ".join(done) if done else "")
    if t.old_default is not None and t.stale is not None and (t.max_age_s is not None or t.old_default):
        text += (f"; older than tolerance_s at {100 * t.old_default:.0f}% of the commands"
                 + (f", missing/stale with this at {100 * t.stale:.1f}%" if t.max_age_s is not None else ""))
    return text


def _signal_timing(summary: BagSummary, command: str, topic: str, rate: float) -> TimingGuess:
    """A signal placed by receive time: where its messages fall against the command ticks, and the
    delay_s (< 0) that moves a flag logged just after its tick back onto it."""
    period = round(1e9 / rate)
    offsets = []
    for accs in summary._accs:
        cmd, acc = accs.get(command), accs.get(topic)
        if cmd is None or acc is None or not cmd.stamps or not acc.logs:
            continue
        cs = np.sort(np.asarray(cmd.stamps, dtype=np.int64))
        ls = np.asarray(acc.logs, dtype=np.int64)
        if len(cs) == 1:
            near = np.full(len(ls), cs[0])
        else:
            i = np.clip(np.searchsorted(cs, ls), 1, len(cs) - 1)
            prev, nxt = cs[i - 1], cs[i]
            near = np.where(ls - prev <= nxt - ls, prev, nxt)
        offsets.append((ls - near + period // 2) % period - period // 2)  # folded into one period
    t = TimingGuess(topic, stamp="log")
    if not offsets:
        return t
    o = np.concatenate(offsets) / 1e6
    med, lo, hi = float(np.median(o)), float(o.min()), float(o.max())
    t.offset_ms = (med, lo, hi)
    if summary.totals[command].other_clock:
        t.notes.append(f"the command stamps are on another clock than {topic}'s receive times: it cannot be "
                       "placed against them; record it stamped")
        return t
    if med <= 0:
        t.why = f"logged {-med:.1f} ms before the command ticks (median): placed by receive time as is"
        return t
    step_ms = 1e3 / rate
    delay = math.ceil(hi / 10 - 1e-9) * 10
    if delay >= step_ms + lo:
        delay = math.ceil(hi - 1e-9)
    if delay >= step_ms + lo:
        t.notes.append(f"its receive times spread over the control period ({lo:.1f} .. {hi:.1f} ms from the "
                       "command ticks): set its delay_s by hand")
        return t
    t.delay_s = -delay / 1e3
    t.why = (f"GUESS: no header stamp, logged {med:.1f} ms (up to {hi:.1f}) after the command tick it reports: "
             f"placed {delay} ms earlier, at that tick")
    return t


def _signal_values(s: TopicSummary, role: str) -> dict[str, Any]:
    values = s.content.get("values", {})
    if "data" in values:
        return values["data"]
    for name, v in values.items():
        if name.lower() == role:
            return v
    return {}


def _episode_starts(acc: _Acc, role: str = "episode") -> list[int]:
    """Receive times where the episode value changes (its first message included)."""
    v = acc.values.get("data")
    if v is None:
        v = next((x for k, x in acc.values.items() if k.lower() == role), None)
    return [log for log, _x in v.changes] if v is not None else []


def _episode_count(summary: BagSummary, topic: str) -> int:
    return sum(len(_episode_starts(accs[topic])) for accs in summary._accs if topic in accs)


def _longest_episode(summary: BagSummary, command: str, episode: str | None) -> int | None:
    """Commands between consecutive episode starts, bag ends and pauses of the commands longer
    than the converter's default gap (1.5 periods: each ends a segment), the most of any episode."""
    longest = 0
    period = summary.totals[command].period_s
    for accs in summary._accs:
        if command not in accs:
            continue
        logs = np.sort(np.asarray(accs[command].logs, dtype=np.int64))
        starts = _episode_starts(accs[episode]) if episode is not None and episode in accs else []
        edges = np.searchsorted(logs, np.asarray(starts, dtype=np.int64)) if starts else np.zeros(0, int)
        if period and len(logs) > 1:
            pauses = np.flatnonzero(np.diff(logs) > 1.5 * period * 1e9) + 1
            edges = np.concatenate([edges, pauses])
        bounds = np.unique(np.concatenate([[0], edges, [len(logs)]]))
        longest = max(longest, int(np.max(np.diff(bounds))) if len(bounds) > 1 else len(logs))
    return longest or None


# --------------------------------------------------------------------------------------------
# Notes: what a spec writer must know
# --------------------------------------------------------------------------------------------


def _notes(summary: BagSummary) -> list[str]:
    notes: list[str] = []
    totals = summary.totals
    rate = summary.guess.control_rate_hz
    unstamped = [t for t, s in totals.items() if not _has_stamps(s)]
    if unstamped:
        notes.append(f"no header stamp (only the receive time places them): {', '.join(unstamped)}")
    other = {t: s.latency_ms / 1000 for t, s in totals.items() if s.other_clock and s.latency_ms is not None}
    if other:  # one note: with sim time every stamped topic differs from the wall-clock receive times
        offsets = sorted(other.values())
        why = "sim time: /clock is recorded, so this is expected; align on header stamps" if "/clock" in totals \
            else "sim time, or an unsynchronised machine"
        notes.append(f"stamps and receive times come from different clocks ({offsets[0]:.1f}"
                     + (f"-{offsets[-1]:.1f}" if offsets[-1] - offsets[0] >= 0.1 else "")
                     + f" s apart) on {', '.join(other)}: {why}")
    for t, s in totals.items():
        if s.zero_stamps:
            notes.append(f"{t}: {s.zero_stamps} messages have a zero header stamp (the publisher does not "
                         "fill it): align it on receive time, or fix the publisher")
        if not s.periodic and s.period_s:
            notes.append(f"{t}: irregular ({s.count} messages, median period {s.period_s:.3g} s): events, "
                         "not a stream at a rate")
        if not s.other_clock and s.stamped and s.latency_ms is not None and rate and s.latency_ms > 0.25e3 / rate:
            notes.append(f"{t}: arrives {s.latency_ms:.0f} ms after its stamp (p95 {s.latency_p95_ms:.0f} ms): "
                         "align on header stamps, not receive time")
        if rate and s.periodic and s.rate_hz < 0.9 * rate and t != summary.guess.command:
            notes.append(f"{t}: {s.rate_hz:.1f} Hz, slower than the {rate:g} Hz control rate: at a step its "
                         f"latest sample can be up to {1e3 / s.rate_hz:.0f} ms old")
        if s.missed:
            notes.append(f"{t}: about {s.missed} messages missing ({100 * s.missed_fraction:.1f}%): holes of "
                         f"{MISSED_FACTOR:g}-{GAP_FACTOR:g} periods")
        if s.out_of_order:
            notes.append(f"{t}: {s.out_of_order} header stamps go backwards in receive order")
        if s.periodic and s.stamped and s.jitter_ms > 0.02 * s.period_s * 1e3:
            notes.append(f"{t}: the stamps' period jitters by {s.jitter_ms:.1f} ms "
                         f"({100 * s.jitter_ms / (s.period_s * 1e3):.0f}% of {s.period_s * 1e3:.0f} ms)")
        if s.content.get("inconsistent"):
            notes.append(f"{t}: {s.content['inconsistent']} JointState messages differ from the first in "
                         "names or array lengths")
        if s.undecodable:
            notes.append(f"{t}: {s.undecodable} messages did not decode")
        if s.count == s.bags:
            notes.append(f"{t}: one message per bag (latched / static, or once per recording)")
    g = summary.guess
    if g.command is not None:
        c = totals[g.command]
        if c.gaps:
            notes.append(f"{g.command}: the commands pause {c.gaps} time(s) for more than {GAP_FACTOR:g} periods "
                         f"(up to {c.largest_gap_s:.3g} s): episode resets or outages; each ends a segment")
        tol_ms = 500.0 / g.control_rate_hz
        for t, share in g.stale_at_commands.items():
            if share > 0.01:
                timing = g.timing.get(TF_TOPIC if t.startswith("tf:") else t)
                entry = timing.entry(True) if timing is not None else {}
                fix = (f"; the draft's alignment.topics entry {_flow(entry)} leaves {100 * timing.stale:.1f}%"
                       if entry and timing is not None and timing.stale is not None else "")
                notes.append(f"{t}: at {100 * share:.0f}% of the {g.command} stamps its latest sample stamped at or "
                             f"before is missing or older than {tol_ms:g} ms (half a period): the default rule "
                             f"would drop those steps (missing/stale){fix}")
    for t in totals:
        types = sorted({b.topics[t].type for b in summary.bags if t in b.topics})
        if len(types) > 1:
            notes.append(f"{t}: the bags disagree on its type ({', '.join(types)}); one spec cannot read both")
    for b in summary.bags:
        for p in b.problems:
            notes.append(f"{b.path}: {p}")
    notes += _tf_notes(summary)
    return notes


def _tf_notes(summary: BagSummary) -> list[str]:
    """What the tf tree means for a spec: frames with several parents, tf on other topics."""
    notes = []
    tree = summary.tf_tree
    for child, parents in tree.conflicts.items():
        notes.append(f"tf: frame {child} has {len(parents)} parents ({', '.join(parents)}): tf keeps one at a "
                     f"time; the draft uses {tree.parent_edge[child].parent}")
    other = sorted({e.topic for e in summary.tf if e.topic not in (TF_TOPIC, TF_STATIC_TOPIC)})
    if other:
        notes.append(f"tf on {', '.join(other)}: a task spec's tf features read {TF_TOPIC} and {TF_STATIC_TOPIC} "
                     "only (remap them when recording)")
    dynamic = [e for e in tree.parent_edge.values() if not e.static]
    if dynamic and not summary.guess.tf_chains:
        notes.append("tf: no moving leaf frame to look up (every /tf edge has children): name the frames in a "
                     "tf feature by hand")
    return notes


# --------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------


def _utc(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


_COLUMNS = ("topic", "type", "msgs", "rate Hz", "jitter ms", "stamp", "latency ms med/p95",
            "gaps>3x", "largest gap s", "missed")


def _rows(topics: dict[str, TopicSummary]) -> list[tuple[str, ...]]:
    rows = []
    for t, s in topics.items():
        if s.latency_ms is None:
            latency = "-"
        elif s.other_clock:
            latency = f"other clock ({s.latency_ms / 1e3:+.0f} s)"
        else:
            latency = f"{s.latency_ms:.1f} / {s.latency_p95_ms:.1f}"
        rate = _f(s.rate_hz, ".2f") if s.periodic or s.rate_hz is None else "irregular"
        rows.append((
            t, s.type, str(s.count), rate, _f(s.jitter_ms if s.periodic else None, ".1f"),
            "header" if s.stamped else "per tf" if s.type == TF_MESSAGE else "none", latency, str(s.gaps),
            _f(s.largest_gap_s, ".3f"), str(s.missed),
        ))
    return rows


def _table(topics: dict[str, TopicSummary], indent: str = "  ") -> list[str]:
    rows = [_COLUMNS, *_rows(topics)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_COLUMNS))]
    right = {2, 3, 4, 7, 8, 9}
    out = []
    for r in rows:
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))]
        out.append(indent + "  ".join(cells).rstrip())
    return out


def _tf_lines(edges: Sequence[TfEdge]) -> list[str]:
    """The tf tree, one edge a line, indented by depth: static edges, dynamic ones with their rate."""
    if not edges:
        return []
    by_parent: dict[str, list[TfEdge]] = {}
    for e in edges:
        by_parent.setdefault(e.parent, []).append(e)
    children = {e.child for e in edges}
    roots = sorted(set(by_parent) - children) or sorted(by_parent)[:1]  # a cycle: start anywhere
    rows: list[tuple[str, TfEdge]] = []
    seen: set[int] = set()

    def walk(frame: str, depth: int) -> None:
        for e in sorted(by_parent.get(frame, []), key=lambda x: (x.child, x.topic)):
            if id(e) in seen:
                continue
            seen.add(id(e))
            rows.append(("  " * depth + e.name, e))
            walk(e.child, depth + 1)

    for r in roots:
        walk(r, 0)
    rows += [(e.name, e) for e in edges if id(e) not in seen]  # inside a cycle
    topics = sorted({e.topic for e in edges})
    n_static = sum(e.static for e in edges)
    out = [f"tf: {len(edges)} edge(s) on {', '.join(topics)} ({n_static} static, {len(edges) - n_static} dynamic), "
           f"root(s) {', '.join(roots)}"]
    width = max(len(name) for name, _e in rows)
    for name, e in rows:
        st = e.stats
        if e.static:
            what = f"static   {e.topic}  {e.count} transform(s)"
        else:
            rate = f"{st.rate_hz:.2f} Hz" if st.periodic and st.rate_hz else "irregular"
            what = f"dynamic  {e.topic}  {rate}, {e.count} transforms"
            if st.periodic and st.jitter_ms is not None:
                what += f", jitter {st.jitter_ms:.1f} ms"
            if st.latency_ms is not None:
                what += (f", latency other clock ({st.latency_ms / 1e3:+.0f} s)" if st.other_clock else
                         f", latency {st.latency_ms:.1f} / {st.latency_p95_ms:.1f} ms")
            if st.gaps:
                what += f", {st.gaps} gap(s) > {GAP_FACTOR:g}x (largest {st.largest_gap_s:.3g} s)"
            if st.missed:
                what += f", {st.missed} missed"
        out.append(f"  {name.ljust(width)}  {what}")
    return out


def format_summary(summary: BagSummary) -> str:
    lines = []
    for b in summary.bags:
        lines.append(f"{b.path} ({b.storage}): {b.duration_s:.2f} s, {b.messages} messages, "
                     f"{_utc(b.start_ns)} .. {_utc(b.end_ns)} UTC")
        lines += _table(b.topics)
    if len(summary.bags) > 1:
        lines.append(f"total: {len(summary.bags)} bags, {summary.duration_s:.2f} s, {summary.messages} messages")
        lines += _table(summary.totals)
    lines += _tf_lines(summary.tf)
    g = summary.guess
    lines.append("guess:")
    if g.command:
        lines.append(f"  command {g.command} at {g.control_rate_hz:g} Hz ({g.command_why})")
    else:
        lines.append("  command: none found (no stamped JointState/TwistStamped topic) -> name it with --command")
    for role in ("success", "episode", "reward"):
        topic = getattr(g, role)
        if topic:
            extra = ""
            if role == "success" and g.successes is not None:
                extra = f", set {g.successes} time(s)"
            if role == "episode" and g.episodes is not None:
                extra = f", {g.episodes} episode start(s)"
            stamp = "" if summary.totals[topic].stamped else ", unstamped"
            lines.append(f"  {role}: {topic} ({summary.totals[topic].type}{stamp}{extra})")
    if g.longest_episode_steps:
        lines.append(f"  longest episode: {g.longest_episode_steps} commands")
    for c in g.tf_chains:
        lines.append(f"  tf pose: {c.child} in {c.parent} (GUESS: a moving leaf of the tf tree, from its root)")
    timed = [(t, x.entry(_has_stamps(summary.totals[t]))) for t, x in g.timing.items()]
    for t, entry in timed:
        if entry:
            lines.append(f"  timing {t}: {_flow(entry)}")
    if g.fresh_at_commands is not None:
        lines.append(f"  with that timing every observation topic has a sample at {100 * g.fresh_at_commands:.1f}% "
                     f"of the {g.command} stamps")
    if summary.notes:
        lines.append("notes:")
        lines += [f"  - {n}" for n in summary.notes]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# The draft task spec
# --------------------------------------------------------------------------------------------


def _q(x: Any) -> str:
    """A YAML scalar or flow list (JSON is valid YAML for these)."""
    return json.dumps(x)


def _feature_base(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", topic.strip("/")) or "topic"


def _topic_comment(s: TopicSummary, timing: TimingGuess | None) -> list[str]:
    out = [f"# {s.topic}: {_f(s.rate_hz, '.1f')} Hz, {s.count} messages"
           + (f", latency {s.latency_ms:.1f} ms (p95 {s.latency_p95_ms:.1f})"
              if s.latency_ms is not None and not s.other_clock else "")
           + (", stamps on another clock than the receive times" if s.other_clock else "")
           + (f", ~{s.missed} missing ({100 * s.missed_fraction:.1f}%)" if s.missed else "")
           + (": timing in alignment.topics" if timing is not None and timing.entry(True) else "")]
    out += [f"# NOTE: {n}" for n in (timing.notes if timing is not None else [])]
    return out


def _observation_blocks(s: TopicSummary) -> list[tuple[str, list[str], list[str] | None, str]]:
    """(feature name, fields, names or None, comment) for a topic the draft can read."""
    base = _feature_base(s.topic)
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


def _command_fields(s: TopicSummary) -> tuple[list[str], list[str] | None, list[float] | None, list[float] | None]:
    if s.type == JOINT_STATE:
        c = s.content
        key = "position" if c.get("position") else "velocity" if c.get("velocity") else "effort"
        n = c.get(key, 0)
        names = c.get("names") or []
        return ([f"{key}[{i}]" for i in range(n)], names if len(names) == n and n else None,
                c.get("min"), c.get("max"))
    fields = [f"twist.{part}.{axis}" for part in ("linear", "angular") for axis in "xyz"]
    return fields, None, None, None


def _bounds(lo: list[float] | None, hi: list[float] | None, n: int) -> tuple[Any, Any, str]:
    if lo is None or hi is None or len(lo) != n:
        return -1.0, 1.0, "GUESS: no range seen; set the real bounds"
    if min(lo) >= -1.0 and max(hi) <= 1.0:
        return -1.0, 1.0, f"GUESS: every value seen lies in [-1, 1] (min {min(lo):.3g}, max {max(hi):.3g})"
    low, high = [], []
    for a, b in zip(lo, hi, strict=True):
        margin = max(0.05 * (b - a), 1e-3)
        low.append(round(a - margin, 4))
        high.append(round(b + margin, 4))
    return low, high, "GUESS: the range seen plus 5%; set the real bounds"


def _signal_field(s: TopicSummary, role: str) -> tuple[str, str | None] | None:
    """(field, name) of `role` in a stamped signal JointState."""
    names = s.content.get("names") or []
    for i, n in enumerate(names):
        if n.lower() == role:
            return f"position[{i}]", n
    return None


def _num(x: float) -> str:
    """A float YAML reads back as a float (PyYAML takes `1e-05` for a string): fixed point."""
    text = f"{x:.6f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def _flow(d: dict[str, Any]) -> str:
    return "{" + ", ".join(f"{k}: {_num(v)}" if isinstance(v, float) else f"{k}: {v}" for k, v in d.items()) + "}"


def draft_spec(summary: BagSummary, name: str | None = None) -> str:
    """A draft task spec (YAML text with comments) that parse_task_spec accepts; raises InspectError
    when no command topic can be chosen."""
    g = summary.guess
    totals = summary.totals
    if g.command is None or g.control_rate_hz is None:
        raise InspectError("cannot draft a task spec: no stamped command-like topic (JointState or TwistStamped) "
                           "in the bag(s) -> name the command topic with --command TOPIC")
    cmd = totals[g.command]
    rate = g.control_rate_hz
    tolerance = round(0.5 / rate, 6)
    name = name or _feature_base(Path(summary.bags[0].path).stem) or "draft"
    horizon = g.longest_episode_steps or DEFAULT_HORIZON
    observed = [s for s in totals.values() if _observed(s, g.command)]
    if not observed and not g.tf_chains:
        raise InspectError("cannot draft a task spec: no stamped JointState, PoseStamped or Vector3Stamped "
                           "topic and no moving tf frame to observe besides the command -> record the robot's "
                           "state stamped")
    used: set[str] = {g.command, *(s.topic for s in observed)}
    tf_timing = g.timing.get(TF_TOPIC) if g.tf_chains else None
    if g.tf_chains:
        used |= {TF_TOPIC, TF_STATIC_TOPIC}  # read by the tf features, recorded for them
    signal_lines, signal_timing = _signals_yaml(summary, used)
    L: list[str] = []
    L.append(f"# DRAFT task spec written by fdq-inspect from {', '.join(b.path for b in summary.bags)}.")
    L.append("# GUESS marks what was guessed from the bag, NOTE what it could not decide. Check every entry,")
    L.append("# then: fdq-convert BAG... --spec THIS_FILE --out data.hdf5")
    if g.fresh_at_commands is not None:
        L.append(f"# Preview: with this timing every observation topic has a sample within its window at "
                 f"{100 * g.fresh_at_commands:.1f}% of the {g.command} stamps.")
    L.append("schema_version: 1")
    L.append(f"name: {_q(name)}")
    L.append(f"description: {_q('Drafted by fdq-inspect; describe the task here.')}")
    L.append("env: {suite: none, name: " + _q(name) + "}   # read by the simulator only")
    L.append(f"control_rate_hz: {float(rate)!r}   # GUESS: the rate of the command topic {g.command} "
             f"({cmd.rate_hz:.3f} Hz measured)")
    why = ("GUESS: the longest episode seen, in commands" if g.longest_episode_steps else
           "GUESS: default, no episode seen")
    L.append(f"horizon: {horizon}   # {why}")
    L.append("success_ends_episode: true")
    L.append("alignment:")
    L.append("  stamp: header   # align on header.stamp (the publishers' clock), not on receive time")
    L.append(f"  tolerance_s: {tolerance:g}   # half a control period: the default max_age_s of every topic")
    L.append("  step_source: command   # one transition per command message; `grid` for one per period")
    entries = [(s.topic, g.timing[s.topic].entry(True), g.timing[s.topic].why) for s in observed
               if s.topic in g.timing and g.timing[s.topic].entry(True)]
    if tf_timing is not None and tf_timing.entry(True):
        entries.append((TF_TOPIC, tf_timing.entry(True), f"the tf poses' chains, {tf_timing.why}"))
    entries += signal_timing
    if entries:
        L.append("  topics:   # max_age_s: how old a topic's latest sample may be at a step; delay_s: it counts "
                 "from stamp + delay")
        for topic, entry, comment in entries:
            L.append(f"    # {topic}: {comment}")
            L.append(f"    {topic}: {_flow(entry)}")
    L.append("")
    L.append("observation:")
    seen_names: set[str] = set()
    positions: list[tuple[str, str | None]] = []  # (feature, frame) of the position blocks read from topics
    for s in observed:
        L += ["  " + c for c in _topic_comment(s, g.timing.get(s.topic))]
        for fname, fields, names, comment in _observation_blocks(s):
            while fname in seen_names:
                fname += "_"
            seen_names.add(fname)
            L.append(f"  - name: {fname}" + (f"   # {comment}" if comment else ""))
            L.append(f"    topic: {s.topic}")
            L.append(f"    type: {s.type}")
            L.append(f"    fields: {_q(fields)}")
            if names:
                L.append(f"    names: {_q(names)}")
            if fields[0] == "pose.position.x":
                positions.append((fname, s.content.get("frame_id")))
    tf_positions: list[tuple[str, str | None]] = []
    for c in g.tf_chains:
        L.append(f"  # tf: {c.child} in {c.parent}, composed from {'; '.join(c.edges)}"
                 + (": timing in alignment.topics./tf" if tf_timing is not None and tf_timing.entry(True) else ""))
        L += [f"  # NOTE: {n}" for n in (c.timing.notes if c.timing is not None else [])]
        for suffix, fields, what in (("pos", TF_POSITION, "position"), ("quat", TF_QUATERNION, "quaternion x, y, z, w")):
            fname = f"{_feature_base(c.child)}_{suffix}"
            while fname in seen_names:
                fname += "_"
            seen_names.add(fname)
            L.append(f"  - name: {fname}   # GUESS: {c.child} moves (/tf) and is a leaf of the tf tree: its {what} "
                     f"in {c.parent}, the tree's root")
            L.append(f"    tf: {{parent: {_q(c.parent)}, child: {_q(c.child)}}}")
            L.append(f"    fields: {_q(fields)}")
            if suffix == "pos":
                tf_positions.append((fname, c.parent))
    L += _difference_example(tf_positions + positions)
    L.append("")
    fields, cnames, lo, hi = _command_fields(cmd)
    low, high, bounds_why = _bounds(lo, hi, len(fields))
    safe = [0.0 if lo_ <= 0.0 <= hi_ else round((lo_ + hi_) / 2, 4)
            for lo_, hi_ in zip(low if isinstance(low, list) else [low] * len(fields),
                                high if isinstance(high, list) else [high] * len(fields), strict=True)]
    L.append(f"command:   # {g.command_why}; {cmd.rate_hz:.2f} Hz")
    L.append(f"  topic: {g.command}")
    L.append(f"  type: {cmd.type}")
    L.append(f"  fields: {_q(fields)}")
    if cnames:
        L.append(f"  names: {_q(cnames)}")
    L.append(f"  low: {_q(low)}   # {bounds_why}")
    L.append(f"  high: {_q(high)}")
    L.append(f"  safe_command: {_q(safe)}   # GUESS: what the robot may always execute")
    L.append("")
    L += signal_lines
    extras = [(t, s) for t, s in totals.items() if t not in used and s.type != "?" and _known_type(s.type)]
    unknown = [(t, s) for t, s in totals.items() if t not in used and not _known_type(s.type)]
    if extras:
        L.append("extra_topics:   # recorded, not used as features")
        for t, s in extras:
            L.append(f"  - {{topic: {t}, type: {s.type}}}")
    for t, s in unknown:
        L.append(f"# not listed: {t} ({s.type}) is not a standard ROS 2 Jazzy type")
    return "\n".join(L) + "\n"


def _name_tokens(name: str) -> set[str]:
    return {t for t in re.split(r"[^a-z]+", name.lower()) if t}


def _difference_example(positions: Sequence[tuple[str, str | None]]) -> list[str]:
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

    out = [f"  # GUESS (commented out: you decide): the object's position relative to the end effector, "
           f"{obj[0]} - {eef[0]}, computed by the converter and the policy node alike"]
    if eef[1] and obj[1] and eef[1] != obj[1]:
        out.append(f"  # NOTE: {eef[0]} is in frame {eef[1]}, {obj[0]} in {obj[1]}: their difference means "
                   "something only in one frame")
    out.append(f"  # - name: {stem(eef[0])}_to_{stem(obj[0])}")
    out.append(f"  #   difference: {_q([obj[0], eef[0]])}")
    return out


def _known_type(msgtype: str) -> bool:
    from fdq_ros.spec.task_spec import known_message_types

    return msgtype in set(known_message_types())


def _at_rate(s: TopicSummary, rate: float) -> bool:
    """Published at every control step (or faster)."""
    return bool(s.periodic and s.rate_hz and s.rate_hz >= 0.9 * rate)


def _signals_yaml(summary: BagSummary, used: set[str]) -> tuple[list[str], list[tuple[str, dict[str, Any], str]]]:
    """The reward / success / episode (and `signals`) entries, and the alignment.topics entries of
    the signals placed by receive time ((topic, entry, comment))."""
    g = summary.guess
    totals = summary.totals
    rate = float(g.control_rate_hz or 1.0)
    L: list[str] = []
    timing: list[tuple[str, dict[str, Any], str]] = []
    stamped: dict[str, tuple[str, str, str | None]] = {}  # role -> (topic, field, name)
    scalar: dict[str, TopicSummary] = {}  # role -> a std_msgs scalar without header
    for role in SIGNAL_ROLES:
        topic = getattr(g, role)
        if topic is None:
            continue
        s = totals[topic]
        if s.type == JOINT_STATE:
            found = _signal_field(s, role)
            if found is not None:
                stamped[role] = (topic, *found)
                used.add(topic)
        elif s.type in SCALAR_TYPES:
            scalar[role] = s
    if "reward" in scalar and not _at_rate(scalar["reward"], rate):
        s = scalar.pop("reward")
        L.append(f"# NOTE: {s.topic} ({s.type}) looks like a reward by its name but has {s.count} messages, not one "
                 "per control step: the converter needs one in every step, so the draft uses the sparse success "
                 "reward")
    for role, s in scalar.items():
        used.add(s.topic)
        t = g.timing.get(s.topic)
        if t is None:
            continue
        for n in t.notes:
            L.append(f"# NOTE: {role} {s.topic}: {n}")
        if t.delay_s:
            timing.append((s.topic, {"delay_s": t.delay_s}, t.why))
    # further named entries of the stamped signal topics -> `signals`
    more: list[tuple[str, str, str, str]] = []
    for topic in sorted({t for t, _f, _n in stamped.values()}):
        s = totals[topic]
        taken = {n for t, _f, n in stamped.values() if t == topic}
        for i, n in enumerate(s.content.get("names") or []):
            if n not in taken and re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", n):
                more.append((n, topic, f"position[{i}]", n))
    cmd_count = totals[g.command].count if g.command else 0
    if "reward" in stamped:
        topic, fld, nm = stamped["reward"]
        L.append("reward:   # GUESS: by its name")
        L.append(f"  source: topic\n  topic: {topic}\n  type: {JOINT_STATE}\n  field: {_q(fld)}\n  name: {_q(nm)}")
    elif "reward" in scalar:
        s = scalar["reward"]
        L.append("reward:   # GUESS: by its name; no header stamp: placed by receive time")
        L.append(f"  source: topic\n  topic: {s.topic}\n  type: {s.type}\n  field: data")
    else:
        L.append("reward:   # sparse: 1.0 when the success signal is set at the next step")
        L.append("  source: success")
    if "success" in stamped:
        topic, fld, nm = stamped["success"]
        L.append("success:   # GUESS: by its name")
        L.append(f"  topic: {topic}\n  type: {JOINT_STATE}\n  field: {_q(fld)}\n  name: {_q(nm)}")
    elif "success" in scalar:
        s = scalar["success"]
        v = _signal_values(s, "success")
        L.append(f"success:   # GUESS: by its name; no header stamp: placed by receive time; set {v.get('rises', 0)} "
                 f"time(s) in {s.count} messages")
        if not _at_rate(s, rate):
            L.append(f"  # NOTE: {s.count} messages only: the converter holds its latest value until the next one, so it "
                     "must also publish the unset value (e.g. at each episode start)")
        L.append(f"  topic: {s.topic}\n  type: {s.type}\n  field: data")
    else:
        L.append("success:   # PLACEHOLDER: no success-like topic in the bag (a std_msgs scalar named like success or "
                 "goal_reached, or a stamped JointState entry named success)")
        L.append("  # -> name the topic that says the task succeeded; the converter refuses this placeholder topic")
        L.append(f"  topic: {PLACEHOLDER_TOPIC}\n  type: {JOINT_STATE}\n  field: \"position[0]\"\n  name: success")
    if "episode" in stamped:
        topic, fld, nm = stamped["episode"]
        L.append("episode:   # GUESS: by its name")
        L.append(f"  topic: {topic}\n  type: {JOINT_STATE}\n  field: {_q(fld)}\n  name: {_q(nm)}")
    elif "episode" in scalar:
        s = scalar["episode"]
        held = not _at_rate(s, rate)
        L.append("episode:   # GUESS: by its name; no header stamp: placed by receive time"
                 + (f"; {s.count} messages for {cmd_count} commands: published once per episode, held until it "
                    "changes (GUESS)" if held else ""))
        L.append(f"  topic: {s.topic}\n  type: {s.type}\n  field: data" + ("\n  held: true" if held else ""))
    else:
        n = len(summary.bags)
        pauses = totals[g.command].gaps if g.command else 0
        if n > 1:
            L.append(f"episode:   # GUESS: no episode topic in the {n} bags: one bag is one episode")
        else:
            L.append("episode:   # GUESS: no episode topic: the bag is one episode, split where the commands pause "
                     f"longer than alignment.gap_s (one period + tolerance_s); {pauses} pause(s) > "
                     f"{GAP_FACTOR:g} periods seen")
        L.append("  source: bag")
    if more:
        L.append("signals:   # the other named entries of the signal topic")
        for key, topic, fld, nm in more:
            L.append(f"  {key}: {{topic: {topic}, type: {JOINT_STATE}, field: {_q(fld)}, name: {_q(nm)}}}")
    L.append("")
    return L, timing


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fdq-inspect",
        description="What is in a bag: per topic type, count, rate, stamps, latency, gaps; optionally a "
                    "draft task spec to start from.",
    )
    parser.add_argument("bags", nargs="+", help="rosbag2 directories, .mcap/.db3 files, or folders of bags")
    parser.add_argument("--spec-out", help="write a draft task spec (YAML) to this path")
    parser.add_argument("--command", help="the command topic for the draft (default: guessed)")
    parser.add_argument("--name", help="task name for the draft (default: the first bag's name)")
    parser.add_argument("--json", help="also write the summary as JSON to this path")
    parser.add_argument("--salvage", action="store_true", help="read the readable part of damaged MCAP bags")
    return parser


def _write(path: str, text: str) -> None:
    from fdq_core.atomic import atomic_path

    try:
        with atomic_path(path) as tmp:
            tmp.write_text(text)
    except OSError as err:
        raise InspectError(f"{path}: cannot write ({err.strerror or err}) -> check the folder exists "
                           "and is writable") from None


def main(argv: Sequence[str] | None = None) -> int:
    """fdq-inspect. SIGINT and SIGTERM follow the shutdown rule (fdq_core.shutdown): the files are
    written atomically, so an interrupted run leaves those it finished and no part of any other."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    written: list[str] = []
    try:
        with interrupt_on_signals():
            summary = inspect_bags(args.bags, command=args.command, salvage=args.salvage)
            print(summary.format())
            if args.json:
                _write(args.json, summary.to_json() + "\n")
                written.append(args.json)
            if args.spec_out:
                _write(args.spec_out, summary.draft_spec(args.name or Path(args.bags[0]).resolve().stem))
                written.append(args.spec_out)
                print(f"draft task spec: {args.spec_out} (check every GUESS and NOTE before converting)")
    except InspectError as err:
        print(f"fdq-inspect: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        return interrupted("fdq-inspect", exc, f"{' and '.join(written)} written" if written else "nothing written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
