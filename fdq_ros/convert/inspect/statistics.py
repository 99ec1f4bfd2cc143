"""Statistics: the per-topic records of one or more bags turned into numbers a spec writer reads.

Rate, jitter, latency, gaps and drop holes of each topic (per bag, and over all bags: periods never
span two bags), the tf edges and the tree they build, and a bag's own size and span. Kept apart from
the reading so that the same summaries come from one bag's records or from every bag's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdq_ros.convert.inspect.reading import JOINT_STATE, TF_MESSAGE, TopicRecord, ValueStats
from fdq_ros.convert.sources import BagInput
from fdq_ros.spec.task_spec import TF_STATIC_TOPIC, TF_TOPIC

GAP_FACTOR = 3.0  # a gap: more than this many median periods between two messages
MISSED_FACTOR = 1.5  # shorter holes above this many periods: messages missing (dropped)
# periodic: at least this many messages, this share of the periods within 0.5..1.5 median periods,
# and their std below this fraction of the median; otherwise a topic is irregular (events)
PERIODIC_MIN_COUNT = 10
PERIODIC_SHARE = 0.8
PERIODIC_JITTER = 0.15
OTHER_CLOCK_S = 1.0  # |receive time - stamp| beyond this: the stamps come from another clock
# a stamp whose receive-time offset is further than this from its topic's typical (median) latency is
# a lying stamp (a publisher that stamps with a stale or wrong time); fdq-inspect --max-stamp-skew
MAX_STAMP_SKEW_S = 0.25


def nice_rate(rate: float) -> float:
    """A measured rate as a person writes it: the whole number within 2%, else one decimal."""
    r = round(rate)
    return float(r) if r and abs(rate - r) < 0.02 * rate else round(rate, 1)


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
    latency_ms: float | None  # median of receive time - header stamp (zero stamps left out: unset, not late)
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
    # messages whose receive time - stamp is further than max_skew_s from the typical latency (the
    # median, per bag); None: not judged (no header stamps, or stamps on another clock)
    lying_stamps: int | None = None
    lying_max_s: float | None = None  # the furthest such offset from the typical latency, s
    boundary_holes: int = 0  # holes across an episode start: the episode's end, not drops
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


def summarise(topic: str, records: list[TopicRecord], *, max_skew_s: float = MAX_STAMP_SKEW_S,
              boundaries: Sequence[Sequence[int]] | None = None) -> TopicSummary:
    """Statistics over one topic's records (one per bag: periods never span two bags). `boundaries`:
    per record, the receive times where an episode starts: a hole across one is the episode's end
    (the last state has no command, a logger pauses), not a drop. Lying stamps (further than
    `max_skew_s` from the typical latency) are counted, and left out of the periods and latencies."""
    msgtype = records[0].msgtype
    stamped = any(a.stamped for a in records)
    zero = sum(a.zero_stamps for a in records)
    use_stamps = stamped and zero == 0
    periods, ordered_logs, latencies, out_of_order = [], [], [], 0
    first_stamp = last_stamp = None
    lying: int | None = None
    lying_max = 0.0
    for a in records:
        logs = np.frombuffer(a.logs, dtype=np.int64)
        keep = np.ones(len(logs), dtype=bool)
        if stamped and a.stamps:
            stamps = np.frombuffer(a.stamps, dtype=np.int64)
            liars, furthest = _liars(logs, stamps, max_skew_s)
            if liars is not None:
                keep, lying = ~liars, (lying or 0) + int(np.count_nonzero(liars))
                lying_max = max(lying_max, furthest)
            latencies.append((logs - stamps)[keep & (stamps != 0)])  # an unset (zero) stamp has no latency
            out_of_order += int(np.count_nonzero(np.diff(stamps) < 0))
            lo, hi = int(stamps.min()), int(stamps.max())
            first_stamp = lo if first_stamp is None else min(first_stamp, lo)
            last_stamp = hi if last_stamp is None else max(last_stamp, hi)
        times = np.frombuffer(a.stamps, dtype=np.int64)[keep] if use_stamps else logs
        order = np.argsort(times, kind="stable")
        periods.append(np.diff(times[order]))
        ordered_logs.append((logs[keep] if use_stamps else logs)[order])
    p = np.concatenate(periods) if periods else np.zeros(0, dtype=np.int64)
    margin = 0.5 * float(np.median(p)) if len(p) else 0.0
    edge = np.concatenate([_across(logs, boundaries[b] if boundaries is not None else (), margin)
                           for b, logs in enumerate(ordered_logs)]) if ordered_logs else np.zeros(0, dtype=bool)
    rates = _rates(p, edge, sum(len(a.logs) for a in records))
    lat = np.concatenate(latencies) if latencies else None
    lat = lat if lat is not None and len(lat) else None
    return TopicSummary(
        topic=topic, type=msgtype, count=sum(len(a.logs) for a in records), stamped=stamped,
        period_from="header" if use_stamps else "log", periodic=rates["periodic"], rate_hz=rates["rate"],
        period_s=rates["period"], jitter_ms=rates["jitter"],
        latency_ms=None if lat is None else _ms(np.median(lat)),
        latency_p95_ms=None if lat is None else _ms(np.percentile(lat, 95)),
        latency_min_ms=None if lat is None else _ms(lat.min()),
        largest_gap_s=rates["largest"], gaps=rates["gaps"], missed=rates["missed"], out_of_order=out_of_order,
        zero_stamps=zero, start_ns=min(int(np.min(a.logs)) for a in records),
        end_ns=max(int(np.max(a.logs)) for a in records),
        first_stamp_ns=first_stamp, last_stamp_ns=last_stamp,
        undecodable=sum(a.undecodable for a in records), bags=len(records), hole_periods=rates["holes"],
        lying_stamps=lying, lying_max_s=lying_max if lying else None, boundary_holes=rates["boundary"],
        content=_content(records),
    )


def _across(logs: np.ndarray, starts: Sequence[int], margin: float) -> np.ndarray:
    """Per period (consecutive messages in stamp order): whether an episode starts between their
    receive times, widened by `margin` ns each side (the episode signal and a topic's first message of
    the new episode are logged about together, in either order)."""
    if not len(starts) or len(logs) < 2:
        return np.zeros(max(len(logs) - 1, 0), dtype=bool)
    s = np.sort(np.asarray(starts, dtype=np.int64))
    lo = np.minimum(logs[:-1], logs[1:]) - int(margin)
    hi = np.maximum(logs[:-1], logs[1:]) + int(margin)
    return np.searchsorted(s, hi, side="right") > np.searchsorted(s, lo, side="right")


def _rates(p: np.ndarray, edge: np.ndarray, count: int) -> dict[str, Any]:
    """Rate, jitter, gaps and drop holes from the periods `p` (`edge`: those across an episode start)."""
    median = float(np.median(p)) if len(p) else None
    out: dict[str, Any] = {"rate": None, "period": None if median is None else median / 1e9, "jitter": None,
                           "largest": None, "gaps": 0, "missed": 0, "holes": 1, "boundary": 0, "periodic": False}
    if not median:
        return out
    normal = p[(p > 0.5 * median) & (p < 1.5 * median)]
    jitter = float(np.std(normal)) / 1e6 if len(normal) > 1 else 0.0
    out.update(rate=1e9 / median, jitter=jitter, largest=float(p.max()) / 1e9)
    out["periodic"] = periodic = (count >= PERIODIC_MIN_COUNT and len(normal) >= PERIODIC_SHARE * len(p)
                                  and jitter * 1e6 < PERIODIC_JITTER * median)
    if periodic:
        out["gaps"] = int(np.count_nonzero(p > GAP_FACTOR * median))
        hole = (p > MISSED_FACTOR * median) & (p <= GAP_FACTOR * median)
        holes = p[hole & ~edge]
        out["boundary"] = int(np.count_nonzero(hole & edge))
        out["missed"] = int(np.sum(np.rint(holes / median) - 1)) if len(holes) else 0
        out["holes"] = int(np.max(np.rint(holes / median))) if len(holes) else 1
    return out


def _liars(logs: np.ndarray, stamps: np.ndarray, max_skew_s: float) -> tuple[np.ndarray | None, float]:
    """One bag's lying stamps: the messages whose receive time - stamp is further than `max_skew_s`
    from the bag's median (zero stamps are counted apart, not here), and the furthest such offset, s;
    (None, 0) where the stamps are on another clock than the receive times (not judged)."""
    if len(stamps) != len(logs) or not len(stamps):
        return None, 0.0
    lat = logs - stamps
    set_ = stamps != 0
    if not set_.any():
        return None, 0.0
    typical = float(np.median(lat[set_]))
    if abs(typical) > OTHER_CLOCK_S * 1e9:
        return None, 0.0
    off = np.abs(lat - typical)
    liars = set_ & (off > max_skew_s * 1e9)
    return liars, float(off[liars].max()) / 1e9 if liars.any() else 0.0


def _content(records: list[TopicRecord]) -> dict[str, Any]:
    a = records[0]
    out: dict[str, Any] = {}
    if a.frame_id:
        out["frame_id"] = a.frame_id
    frames = set().union(*(x.frames for x in records))
    if frames and a.msgtype != TF_MESSAGE:  # tf's frames are per transform (its edges)
        out["frames"] = sorted(frames)
    if a.msgtype == JOINT_STATE and a.lengths is not None:
        out["position"], out["velocity"], out["effort"] = a.lengths
    if a.names is not None:
        out["names"] = a.names
    if a.names is not None or a.lo is not None:
        out["inconsistent"] = sum(x.inconsistent for x in records)
    shape = a.lo.shape if a.lo is not None else None
    los = [x.lo for x in records if x.lo is not None and x.lo.shape == shape]
    his = [x.hi for x in records if x.hi is not None and x.hi.shape == shape]
    if los:
        out["min"] = np.min(los, axis=0).tolist()
        out["max"] = np.max(his, axis=0).tolist()
        out["length"] = len(los[0])
    keys = [k for k in a.values]
    if keys:
        merged = {}
        for k in keys:
            stats = [x.values[k] for x in records if k in x.values]
            total = ValueStats()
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


def tf_edges(by_topic: dict[str, list[TopicRecord]], max_skew_s: float = MAX_STAMP_SKEW_S) -> list[TfEdge]:
    """The edges of every TFMessage topic, summarised over the records given (one per bag)."""
    out = []
    for topic, records in sorted(by_topic.items()):
        if records[0].msgtype != TF_MESSAGE:
            continue
        for edge in sorted({e for a in records for e in a.edges}):
            parts = [a.edges[edge] for a in records if edge in a.edges]
            stats = summarise(f"{edge[0]} -> {edge[1]}", parts, max_skew_s=max_skew_s)
            out.append(TfEdge(topic, *edge, _is_static_tf(topic), stats))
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


def bag_stats(bag: BagInput, records: dict[str, TopicRecord], problems: list[str], *,
              max_skew_s: float = MAX_STAMP_SKEW_S, starts: Sequence[int] = ()) -> BagStats:
    """One bag's summary from its records (read_bag); `starts`: receive times where episodes start."""
    topics = {t: summarise(t, [a], max_skew_s=max_skew_s, boundaries=[starts]) for t, a in records.items()}
    return BagStats(
        path=str(bag.path), storage=bag.storage,
        start_ns=min(s.start_ns for s in topics.values()), end_ns=max(s.end_ns for s in topics.values()),
        messages=sum(s.count for s in topics.values()), topics=topics, problems=problems,
        tf=tf_edges({t: [a] for t, a in records.items()}, max_skew_s),
    )
