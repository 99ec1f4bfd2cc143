"""Notes: what a spec writer must know about the bags before trusting the draft.

Unstamped topics, stamps on another clock, zero stamps, irregular or slow topics, drops, jitter,
late arrivals, command pauses, topics the default alignment would drop, type disagreements between
bags, integrity problems, and what the tf tree means for a spec. Kept apart from the table (the
numbers) so that each note is a sentence with the consequence and, where there is one, the fix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fdq_ros.convert.inspect.dump import flow
from fdq_ros.convert.inspect.guesses import has_stamps
from fdq_ros.convert.inspect.statistics import GAP_FACTOR, MISSED_FACTOR, TopicSummary
from fdq_ros.spec.task_spec import TF_STATIC_TOPIC, TF_TOPIC

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary


def make_notes(summary: BagSummary) -> list[str]:
    """Every note on `summary` (its guess made), in the order the summary prints them."""
    notes: list[str] = []
    totals = summary.totals
    unstamped = [t for t, s in totals.items() if not has_stamps(s)]
    if unstamped:
        notes.append(f"no header stamp (only the receive time places them): {', '.join(unstamped)}")
    other = {t: s.latency_ms / 1000 for t, s in totals.items() if s.other_clock and s.latency_ms is not None}
    if other:  # one note: with sim time every stamped topic differs from the wall-clock receive times
        offsets = sorted(other.values())
        why = "sim time: /clock is recorded, so this is expected; align on header stamps" if "/clock" in totals \
            else "sim time, or an unsynchronised machine"
        notes.append(f"stamps and receive times come from different clocks ({offsets[0]:.1f}"
                     + (f"-{offsets[-1]:.1f}" if offsets[-1] - offsets[0] >= 0.1 else "")
                     + f" s apart) on {', '.join(other)}: {why}; their latency and lying stamps are not judged")
    ends = {t: s.boundary_holes for t, s in totals.items() if s.boundary_holes}
    if ends:
        notes.append(f"holes of {MISSED_FACTOR:g}-{GAP_FACTOR:g} periods at episode starts, the episodes' ends (the "
                     "last state of an episode has no command; sim time skips a period at a reset), not counted "
                     f"as missing: {', '.join(f'{t} {n}' for t, n in ends.items())}")
    for s in totals.values():
        notes += _topic_notes(summary, s)
    notes += _command_notes(summary) + summary.guess.step_notes + summary.guess.role_notes
    for t in totals:
        types = sorted({b.topics[t].type for b in summary.bags if t in b.topics})
        if len(types) > 1:
            notes.append(f"{t}: the bags disagree on its type ({', '.join(types)}); one spec cannot read both")
    for b in summary.bags:
        for p in b.problems:
            notes.append(f"{b.path}: {p}")
    notes += _tf_notes(summary)
    return notes


def _topic_notes(summary: BagSummary, s: TopicSummary) -> list[str]:
    """The notes on one topic (over all bags)."""
    notes: list[str] = []
    t = s.topic
    rate = summary.guess.control_rate_hz
    if s.zero_stamps:
        timing = summary.guess.timing.get(t)
        done = ("the draft places it by receive time (stamp: log)" if timing is not None and timing.stamp == "log"
                else "align it on receive time (stamp: log)")
        notes.append(f"{t}: {s.zero_stamps} messages have a zero header stamp (the publisher does not "
                     f"fill it): {done}, or fix the publisher")
    if not s.periodic and s.period_s:
        notes.append(f"{t}: irregular ({s.count} messages, median period {s.period_s:.3g} s): events, "
                     "not a stream at a rate")
    if not s.other_clock and s.stamped and s.latency_ms is not None and rate and s.latency_ms > 0.25e3 / rate:
        notes.append(f"{t}: arrives {s.latency_ms:.0f} ms after its stamp (p95 {s.latency_p95_ms:.0f} ms): "
                     "align on header stamps, not receive time")
    # a periodic topic has a rate, a period and a jitter (statistics.summarise)
    if rate and s.periodic and s.rate_hz is not None and s.rate_hz < 0.9 * rate and t != summary.guess.command:
        notes.append(f"{t}: {s.rate_hz:.1f} Hz, slower than the {rate:g} Hz control rate: at a step its "
                     f"latest sample can be up to {1e3 / s.rate_hz:.0f} ms old")
    if s.missed:
        notes.append(f"{t}: about {s.missed} messages missing ({100 * s.missed_fraction:.1f}%): holes of "
                     f"{MISSED_FACTOR:g}-{GAP_FACTOR:g} periods")
    if s.lying_stamps and s.lying_max_s is not None and s.latency_ms is not None:
        notes.append(f"{t}: {s.lying_stamps} lying stamp(s): receive time - stamp up to {s.lying_max_s:.3g} s from "
                     f"its typical latency ({s.latency_ms:.1f} ms), more than {summary.max_stamp_skew_s:g} s "
                     "(--max-stamp-skew; left out of its rate, gaps and latency: their places count as "
                     "missing): those messages are placed at the wrong time -> fix the publisher's stamps, or "
                     "place the topic by receive time (stamp: log)")
    if s.out_of_order:
        notes.append(f"{t}: {s.out_of_order} header stamps go backwards in receive order")
    if (s.periodic and s.stamped and s.jitter_ms is not None and s.period_s is not None
            and s.jitter_ms > 0.02 * s.period_s * 1e3):
        notes.append(f"{t}: the stamps' period jitters by {s.jitter_ms:.1f} ms "
                     f"({100 * s.jitter_ms / (s.period_s * 1e3):.0f}% of {s.period_s * 1e3:.0f} ms)")
    if s.content.get("inconsistent"):
        notes.append(f"{t}: {s.content['inconsistent']} JointState messages differ from the first in "
                     "names or array lengths")
    if s.undecodable:
        notes.append(f"{t}: {s.undecodable} messages did not decode")
    if s.count == s.bags:
        notes.append(f"{t}: one message per bag (latched / static, or once per recording)")
    return notes


def _command_notes(summary: BagSummary) -> list[str]:
    """The command's pauses, and the topics the default alignment rule would drop steps for."""
    g = summary.guess
    if g.command is None or g.control_rate_hz is None:  # a command always has a rate (guesses)
        return []
    notes: list[str] = []
    c = summary.totals[g.command]
    if c.gaps:
        notes.append(f"{g.command}: the commands pause {c.gaps} time(s) for more than {GAP_FACTOR:g} periods "
                     f"(up to {c.largest_gap_s:.3g} s): episode resets or outages; each ends a segment")
    tol_ms = 500.0 / g.control_rate_hz
    for t, share in g.stale_at_commands.items():
        if share > 0.01:
            timing = g.timing.get(TF_TOPIC if t.startswith("tf:") else t)
            entry = timing.entry(True) if timing is not None else {}
            fix = (f"; the draft's alignment.topics entry {flow(entry)} leaves {100 * timing.stale:.1f}%"
                   if entry and timing is not None and timing.stale is not None else "")
            notes.append(f"{t}: at {100 * share:.0f}% of the {g.command} stamps its latest sample stamped at or "
                         f"before is missing or older than {tol_ms:.3g} ms (half a period): the default rule "
                         f"would drop those steps (missing/stale){fix}")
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
    for e in summary.tf:
        st = e.stats
        if st.lying_stamps and st.lying_max_s is not None and st.latency_ms is not None:
            notes.append(f"tf {e.name} ({e.topic}): {st.lying_stamps} lying stamp(s): receive time - stamp up to "
                         f"{st.lying_max_s:.3g} s from its typical latency ({st.latency_ms:.1f} ms), more than "
                         f"{summary.max_stamp_skew_s:g} s (--max-stamp-skew)")
    dynamic = [e for e in tree.parent_edge.values() if not e.static]
    if dynamic and not summary.guess.tf_chains:
        notes.append("tf: no moving leaf frame to look up (every /tf edge has children): name the frames in a "
                     "tf feature by hand")
    return notes
