"""The summary table: what `fdq-inspect` prints, per bag and in total, then the tf tree, the
guesses and the notes.

Kept apart so that the text a person reads is laid out in one place: column widths, number formats
and the tf tree's indentation, from the summaries and guesses made elsewhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from fdq_ros.convert.inspect.dump import flow
from fdq_ros.convert.inspect.guesses import has_stamps
from fdq_ros.convert.inspect.reading import TF_MESSAGE
from fdq_ros.convert.inspect.statistics import GAP_FACTOR, TfEdge, TopicSummary, nice_rate

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary


def _utc(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def fmt_or_dash(x: float | None, fmt: str) -> str:
    """`x` in format `fmt`, or - for None."""
    return "-" if x is None else format(x, fmt)


_COLUMNS = ("topic", "type", "msgs", "rate Hz", "jitter ms", "stamp", "latency ms med/p95",
            "gaps>3x", "largest gap s", "missed", "lying")


def _rows(topics: dict[str, TopicSummary]) -> list[tuple[str, ...]]:
    rows: list[tuple[str, ...]] = []
    for t, s in topics.items():
        if s.latency_ms is None:
            latency = "-"
        elif s.other_clock:
            latency = f"other clock ({s.latency_ms / 1e3:+.0f} s)"
        else:
            latency = f"{s.latency_ms:.1f} / {s.latency_p95_ms:.1f}"
        rate = fmt_or_dash(s.rate_hz, ".2f") if s.periodic or s.rate_hz is None else "irregular"
        rows.append((
            t, s.type, str(s.count), rate, fmt_or_dash(s.jitter_ms if s.periodic else None, ".1f"),
            "header" if s.stamped else "per tf" if s.type == TF_MESSAGE else "none", latency, str(s.gaps),
            fmt_or_dash(s.largest_gap_s, ".3f"), str(s.missed), "-" if s.lying_stamps is None else str(s.lying_stamps),
        ))
    return rows


def _table(topics: dict[str, TopicSummary], indent: str = "  ") -> list[str]:
    rows = [_COLUMNS, *_rows(topics)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_COLUMNS))]
    right = {2, 3, 4, 7, 8, 9, 10}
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
            if st.lying_stamps:
                what += f", {st.lying_stamps} lying stamp(s)"
        out.append(f"  {name.ljust(width)}  {what}")
    return out


def _guess_lines(summary: BagSummary) -> list[str]:
    """What the draft takes for each role, and why: the command parts, the state, the signals."""
    g = summary.guess
    lines = ["guess:"]
    grid = f" on the {g.control_rate_hz:g} Hz grid (step_source: grid, aggregate: {g.aggregate})" \
        if g.step_source == "grid" else ""
    if len(g.parts) == 1:
        rate = nice_rate(g.parts[0].rate_hz) if g.parts[0].rate_hz else g.control_rate_hz
        lines.append(f"  command {g.command} at {rate:g} Hz{grid} ({g.command_why})")
    elif g.parts:
        lines.append(f"  command: {len(g.parts)} parts at {g.control_rate_hz:g} Hz"
                     + (grid or " (the step part's rate)"))
        lines += [f"    {p.name}: {p.topic} ({p.type}): {p.why}" for p in g.parts]
    else:
        lines.append("  command: none found (no command-like topic: a Twist / TwistStamped, a JointState or Float64 "
                     "named like a command, a JointTrajectory) -> name it with --command")
    lines += [f"  state: {t}: {why}" for t, why in g.state.items()]
    for role in ("success", "episode", "reward"):
        topic = getattr(g, role)
        if topic:
            extra = ""
            if role == "success" and g.successes is not None:
                extra = f", set {g.successes} time(s)"
            if role == "episode" and g.episodes is not None:
                extra = f", {g.episodes} episode start(s)"
            stamp = "" if summary.totals[topic].stamped else ", unstamped"
            why = f": {g.success_why}" if role == "success" and g.success_why else ""
            lines.append(f"  {role}: {topic} ({summary.totals[topic].type}{stamp}{extra}){why}")
    if g.episode is None and g.parts:
        lines.append("  episode: no episode topic: " + ("one bag is one episode" if len(summary.bags) > 1 else
                                                        "the bag is one episode, split where the commands pause"))
    return lines


def format_summary(summary: BagSummary) -> str:
    """The text fdq-inspect prints for `summary`."""
    lines = []
    for b in summary.bags:
        lines.append(f"{b.path} ({b.storage}): {b.duration_s:.2f} s, {b.messages} messages, "
                     f"{_utc(b.start_ns)} .. {_utc(b.end_ns)} UTC")
        lines += _table(b.topics)
    if len(summary.bags) > 1:
        lines.append(f"total: {len(summary.bags)} bags, {summary.duration_s:.2f} s, {summary.messages} messages")
        lines += _table(summary.totals)
    lines += _tf_lines(summary.tf)
    lines += _guess_lines(summary)
    g = summary.guess
    if g.longest_episode_steps:
        unit = "commands" if g.step_source == "command" else f"steps of the {g.control_rate_hz:g} Hz grid"
        lines.append(f"  longest episode: {g.longest_episode_steps} {unit}")
    for c in g.tf_chains:
        lines.append(f"  tf pose: {c.child} in {c.parent} (GUESS: a moving leaf of the tf tree, from its root)")
    timed = [(t, x.entry(has_stamps(summary.totals[t]))) for t, x in g.timing.items()]
    for t, entry in timed:
        if entry:
            lines.append(f"  timing {t}: {flow(entry)}")
    if g.fresh_at_commands is not None:
        lines.append(f"  with that timing every observation topic has a sample at {100 * g.fresh_at_commands:.1f}% "
                     f"of the {g.command} stamps")
    if summary.notes:
        lines.append("notes:")
        lines += [f"  - {n}" for n in summary.notes]
    return "\n".join(lines)
