"""Timing: the draft's `alignment.topics` entries, measured against the command stamps.

For each observed stream (a topic, or a tf chain's composed /tf stamps) the age of its latest sample
at every command stamp, under the converter's default rule and under the timing the draft proposes
(stamp source, delay from the latency, a hold window covering period, jitter and drop holes); for a
signal without header stamp, where its receive times fall against the command ticks. Kept apart from
the guesses of which topic is what: this is the arithmetic those guesses are checked with.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fdq_ros.convert.inspect.reading import TRANSFORM_STAMPED, TopicRecord
from fdq_ros.convert.inspect.statistics import TopicSummary, nice_rate, summarise
from fdq_ros.spec.task_spec import TF_TOPIC

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.guesses import TfChainGuess
    from fdq_ros.convert.inspect.summary import BagSummary

LATE_MS = 5.0  # a header-stamped observation logged later than this (p95) gets a delay_s in the draft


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


def step_times(cmd: TopicRecord) -> np.ndarray:
    """The times the step part's messages make steps at: header stamps, or receive times for an
    unstamped type (or one whose stamps are zero: an unset stamp means "now")."""
    if cmd.stamped and cmd.stamps and not cmd.zero_stamps:
        return np.asarray(cmd.stamps, dtype=np.int64)
    return np.asarray(cmd.logs, dtype=np.int64)


def ages_at_commands(summary: BagSummary, command: str, topic: str, stamp: str = "header",
                     delay_ns: int = 0, source: Sequence[TopicRecord | None] | None = None) -> dict[int, np.ndarray]:
    """Per bag (index) holding both topics: at each command stamp, the age of `topic`'s latest
    sample placed at or before it (its header stamp or receive time, plus `delay_ns`: the
    converter's rule), -1 where there is none yet. Bags whose `topic` has zero stamps are left
    out for `stamp='header'`. `source`: per bag, the samples to use instead of `topic`'s (a tf chain)."""
    out: dict[int, np.ndarray] = {}
    for b, records in enumerate(summary.records):
        cmd = records.get(command)
        rec = records.get(topic) if source is None else source[b]
        if cmd is None or rec is None or not cmd.logs:
            continue
        if stamp == "header" and (not rec.stamped or rec.zero_stamps or not rec.stamps):
            continue
        cs = step_times(cmd)
        ts = np.sort(np.asarray(rec.stamps if stamp == "header" else rec.logs, dtype=np.int64)) + delay_ns
        idx = np.searchsorted(ts, cs, side="right") - 1
        out[b] = np.where(idx >= 0, cs - ts[np.maximum(idx, 0)], -1)
    return out


def _stale_share(ages: dict[int, np.ndarray], tol: int) -> float | None:
    if not ages:
        return None
    a = np.concatenate(list(ages.values()))
    return float(np.count_nonzero((a < 0) | (a > tol))) / len(a)


def stale_at_commands(summary: BagSummary, command: str, tolerance_s: float,
                      chains: Sequence[TfChainGuess] = ()) -> dict[str, float]:
    """For each other stamped topic (and each tf chain, by its stream name): the share of command
    stamps where its latest sample stamped at or before the command is missing or older than
    `tolerance_s` (the converter's default rule)."""
    tol = int(round(tolerance_s * 1e9))
    topics = sorted({t for records in summary.records for t in records if t != command})
    out: dict[str, float] = {}
    for topic in topics:
        share = _stale_share(ages_at_commands(summary, command, topic), tol)
        if share is not None:
            out[topic] = share
    for chain in chains:
        share = _stale_share(ages_at_commands(summary, command, chain.stream, source=chain_records(summary, chain)),
                             tol)
        if share is not None:
            out[chain.stream] = share
    return out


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


def chain_records(summary: BagSummary, chain: TfChainGuess) -> list[TopicRecord | None]:
    """Per bag, the chain's composed stream as the converter emits it: a sample at each stamp of one
    of its /tf edges (None where the bag lacks one of them)."""
    out: list[TopicRecord | None] = []
    for records in summary.records:
        tf = records.get(TF_TOPIC)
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
        rec = TopicRecord(TRANSFORM_STAMPED)
        rec.stamped = True
        rec.stamps = array("q", stamps[first].tolist())
        rec.logs = array("q", logs[first].tolist())
        rec.zero_stamps = int(np.count_nonzero(stamps[first] == 0))
        out.append(rec)
    return out


class _Fresh:
    """Per bag, which command stamps have a sample of every observed stream within its window."""

    def __init__(self, summary: BagSummary, command: str) -> None:
        self.ok: dict[int, np.ndarray] = {}
        for b, records in enumerate(summary.records):
            cmd = records.get(command)
            if cmd is not None and cmd.logs:
                self.ok[b] = np.ones(len(cmd.logs), dtype=bool)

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


def _stream_timing(summary: BagSummary, command: str, s: TopicSummary, source: Sequence[TopicRecord | None] | None,
                   rate: float, horizon: int) -> tuple[TimingGuess, dict[int, np.ndarray]]:
    """The draft's rule for one observed stream (a topic, or a tf chain with its per-bag `source`):
    stamp source, delay from the p95 latency, a hold window where tolerance_s is too short; and the
    ages at the command stamps under that timing."""
    tol_s = 0.5 / rate
    cmd_jitter = summary.totals[command].jitter_ms or 0.0
    t = TimingGuess(s.topic, stamp="log" if s.zero_stamps else "header")
    if t.stamp == "header" and s.latency_p95_ms is not None and not s.other_clock and s.latency_p95_ms > LATE_MS:
        t.delay_s = math.ceil(s.latency_p95_ms - 1e-6) / 1e3
    ages = ages_at_commands(summary, command, s.topic, t.stamp, round(t.delay_s * 1e9), source)
    every = np.concatenate(list(ages.values())) if ages else np.zeros(0, dtype=np.int64)
    t.old_default = float(np.count_nonzero(every > round(tol_s * 1e9))) / len(every) if len(every) else None
    if s.periodic and s.period_s and t.old_default:
        hold = _hold_s(s, cmd_jitter)
        if hold > tol_s:
            t.max_age_s = min(hold, horizon / rate)
    elif not s.periodic and t.old_default:
        t.notes.append(f"irregular ({s.count} messages): at {100 * t.old_default:.0f}% of the commands its "
                       f"latest sample is older than tolerance_s ({tol_s * 1e3:.3g} ms): set max_age_s by hand")
    if t.stamp == "log":
        t.notes.append(f"{s.zero_stamps} messages have a zero header stamp: placed by receive time (stamp: log)")
    return t, ages


def observation_timing(summary: BagSummary, command: str, observed: Sequence[TopicSummary], rate: float,
                       horizon: int, chains: Sequence[TfChainGuess] = ()
                       ) -> tuple[dict[str, TimingGuess], float | None]:
    """The draft's timing of each observed topic and of /tf (one entry for all the proposed tf
    chains: the widest window, the largest delay), and the share of the command stamps at which
    every one of them has a sample within its window under that timing."""
    tol_s = 0.5 / rate
    out: dict[str, TimingGuess] = {}
    fresh = _Fresh(summary, command)
    for s in observed:
        t, ages = _stream_timing(summary, command, s, None, rate, horizon)
        t.stale = fresh.add(ages, t.max_age_s or tol_s)
        t.why = _timing_why(s, t, rate)
        out[s.topic] = t
    tf = _tf_timing(summary, command, rate, horizon, chains, fresh)
    if tf is not None:
        out[TF_TOPIC] = tf
    return out, fresh.share if out else None


def _tf_timing(summary: BagSummary, command: str, rate: float, horizon: int, chains: Sequence[TfChainGuess],
               fresh: _Fresh) -> TimingGuess | None:
    """The one /tf entry for every proposed tf chain (each chain's own timing set on it as well)."""
    tol_s = 0.5 / rate
    sources = []
    for chain in chains:
        source = chain_records(summary, chain)
        present = [a for a in source if a is not None]
        if not present:
            continue
        s = summarise(chain.stream, present)
        chain.timing, _ages = _stream_timing(summary, command, s, source, rate, horizon)
        sources.append((chain, source, s))
    if not sources:
        return None
    timed = [c.timing for c, _src, _s in sources if c.timing is not None]
    windows = [x.max_age_s for x in timed if x.max_age_s is not None]
    t = TimingGuess(TF_TOPIC, stamp="log" if any(x.stamp == "log" for x in timed) else "header",
                    delay_s=max(x.delay_s for x in timed), max_age_s=max(windows) if windows else None,
                    notes=[n for x in timed for n in x.notes])
    olds = [x.old_default for x in timed if x.old_default is not None]
    t.old_default = max(olds) if olds else None
    stale = []
    for chain, source, cs in sources:
        ages = ages_at_commands(summary, command, chain.stream, t.stamp, round(t.delay_s * 1e9), source)
        got = fresh.add(ages, t.max_age_s or tol_s)
        if chain.timing is not None:
            chain.timing.stale = got
            chain.timing.why = _timing_why(cs, chain.timing, rate)
        stale.append(got or 0.0)
    t.stale = max(stale)
    t.why = "; ".join(f"{c.stream}: {c.timing.why}" for c, _src, _s in sources if c.timing is not None)
    return t


def _timing_why(s: TopicSummary, t: TimingGuess, rate: float) -> str:
    """The comment on an observation topic's timing entry."""
    seen = [f"{nice_rate(s.rate_hz):g} Hz" if s.rate_hz else "irregular"]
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


def _command_offsets(summary: BagSummary, command: str, topic: str, period: int) -> list[np.ndarray]:
    """Per bag, `topic`'s receive times minus the nearest command stamp, folded into one period."""
    offsets = []
    for records in summary.records:
        cmd, rec = records.get(command), records.get(topic)
        if cmd is None or rec is None or not cmd.logs or not rec.logs:
            continue
        cs = np.sort(step_times(cmd))
        ls = np.asarray(rec.logs, dtype=np.int64)
        if len(cs) == 1:
            near = np.full(len(ls), cs[0])
        else:
            i = np.clip(np.searchsorted(cs, ls), 1, len(cs) - 1)
            prev, nxt = cs[i - 1], cs[i]
            near = np.where(ls - prev <= nxt - ls, prev, nxt)
        offsets.append((ls - near + period // 2) % period - period // 2)
    return offsets


def per_tick(s: TopicSummary, rate: float) -> bool:
    """Published at (about) every control tick: a stream at the control rate or faster."""
    return bool(s.periodic and s.rate_hz and s.rate_hz >= 0.9 * rate)


def signal_timing(summary: BagSummary, command: str, topic: str, rate: float, grid: bool = False) -> TimingGuess:
    """A signal placed by receive time: where its messages fall against the command ticks, and the
    delay_s (< 0) that moves a flag logged just after its tick back onto it. Only a signal published
    at every tick reports the tick it follows: an event (a success published once per episode, after
    the episode's last command) moved back would land before that command's step, and the converter
    would drop the command as after the terminal; on the grid the steps are not the command ticks."""
    offsets = _command_offsets(summary, command, topic, round(1e9 / rate))
    t = TimingGuess(topic, stamp="log")
    if not offsets:
        return t
    s = summary.totals[topic]
    if grid or not per_tick(s, rate):
        what = ("the steps are on the grid, not at the command ticks" if grid else
                f"{s.count} message(s) for {summary.totals[command].count} commands: events, not one per "
                "control tick")
        t.why = f"{what}: placed by receive time as is"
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


def step_part_timing(s: TopicSummary) -> TimingGuess | None:
    """The step part's own entry: `stamp: log` where it has a header whose stamps are zero (unset: a
    JointTrajectory's "start now"), as the steps are then made at its receive times; else None."""
    if not s.stamped or not s.zero_stamps:
        return None
    t = TimingGuess(s.topic, stamp="log")
    t.why = (f"GUESS: the step part: {s.zero_stamps} of its {s.count} messages have a zero header stamp (unset): "
             "the steps are placed at its receive times")
    return t


def part_timing(summary: BagSummary, command: str, s: TopicSummary, rate: float, horizon: int) -> TimingGuess:
    """A command part besides the step part: its value at a step is its latest message placed at or
    before the step + tolerance_s, no older than max_age_s. A stamped part is timed like an
    observation topic; an unstamped one is placed by receive time (stamp: log) with a window that
    covers its period, jitter and drop holes and the ages measured at the steps; one published on
    change (irregular) is held up to the longest episode."""
    if s.stamped and not s.zero_stamps:
        t, _ages = _stream_timing(summary, command, s, None, rate, horizon)
        t.why = f"a command part: {_timing_why(s, t, rate)}"
        return t
    tol = round(0.5e9 / rate)
    ages = ages_at_commands(summary, command, s.topic, "log", -tol)  # placed at or before step + tolerance
    every = np.concatenate(list(ages.values())) - tol if ages else np.zeros(0, dtype=np.int64)
    seen = every[every >= -tol]
    longest = horizon / rate
    t = TimingGuess(s.topic, stamp="log")
    if s.periodic and s.period_s:
        measured = float(np.percentile(seen, 99)) / 1e9 if len(seen) else 0.0
        raw = max(_hold_s(s, summary.totals[command].jitter_ms or 0.0), measured)
        t.max_age_s = min(round(math.ceil(raw / 0.01 - 1e-6) * 0.01, 3), longest)
        what = f"{nice_rate(s.rate_hz or 0.0):g} Hz"
    else:
        t.max_age_s = round(longest, 3)
        what = f"published on change ({s.count} messages)"
    window = round(t.max_age_s * 1e9)
    n = sum(len(a) for a in ages.values())
    if n:
        t.stale = float(np.count_nonzero((every < -tol) | (every > window))) / n
    t.why = (f"a command part without header stamp: placed at its receive time; {what}: held up to "
             f"{t.max_age_s * 1e3:.0f} ms" + ("" if s.periodic else " (the longest episode)")
             + (f"; missing/stale at {100 * t.stale:.1f}% of the steps" if t.stale is not None else ""))
    if not s.periodic and t.stale:
        t.notes.append(f"no message yet at {100 * t.stale:.1f}% of the steps (before its first one in an "
                       "episode): those steps are dropped as missing; publish it at each episode start")
    return t
