"""What a conversion did, for the terminal and for the dataset's attributes.

A dataset is only as trustworthy as the account of what was dropped to build it, so the report is
stored inside the HDF5 file too (`conversion_report` attribute), not just printed.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

from fdq_ros.convert.label import LabelStats


@dataclass
class BagReport:
    path: str
    storage: str
    sha256: str
    messages: int = 0
    topics: dict[str, dict[str, Any]] = field(default_factory=dict)
    steps: int = 0
    gaps: int = 0
    late_commands: int = 0
    duplicate_commands: int = 0
    out_of_order: dict[str, int] = field(default_factory=dict)
    sync: dict[str, dict[str, Any]] = field(default_factory=dict)  # per observation topic (StepAligner.sync_figures)
    invalid: dict[str, int] = field(default_factory=dict)
    first_errors: list[str] = field(default_factory=list)
    salvage: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)
    # files of the bag that carry no checksums (MCAP written without CRCs, sqlite3): their damage is undetectable
    unchecked: list[str] = field(default_factory=list)
    # per header-stamped topic: messages dropped for a lying stamp (convert/stamps.py)
    lying_stamps: dict[str, int] = field(default_factory=dict)


@dataclass
class ConversionReport:
    output: str
    task: str
    bags: list[BagReport] = field(default_factory=list)
    kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    episodes: int = 0
    empty_episodes: int = 0
    successes: int = 0
    terminals: int = 0
    timeouts: int = 0
    clipped_actions: int = 0
    ended_by: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    # per header-stamped topic, over all bags: lying stamps, the largest skew, the typical latency, and
    # whether it was judged (not where stamps and receive times come from different clocks)
    stamps: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return sum(b.steps for b in self.bags)

    @property
    def messages(self) -> int:
        return sum(b.messages for b in self.bags)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def absorb_labels(self, stats: LabelStats) -> None:
        self.kept = stats.kept
        dropped: Counter = Counter(stats.dropped)
        for bag in self.bags:
            if bag.late_commands:
                dropped["late:command"] += bag.late_commands
            if bag.duplicate_commands:
                dropped["duplicate:command"] += bag.duplicate_commands
        self.dropped = dict(sorted(dropped.items()))
        self.episodes = stats.episodes
        self.empty_episodes = stats.empty_episodes
        self.successes = stats.successes
        self.terminals = stats.terminals
        self.timeouts = stats.timeouts
        self.clipped_actions = stats.clipped_actions
        self.ended_by = dict(sorted(stats.ended_by.items()))

    def dropped_summary(self) -> str:
        return ", ".join(f"{k}: {v}" for k, v in self.dropped.items())

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["steps"] = self.steps
        data["messages"] = self.messages
        data["dropped_total"] = self.dropped_total
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def format(self) -> str:
        lines = [f"converted {len(self.bags)} bag(s) -> {self.output} (task {self.task})"]
        for bag in self.bags:
            lines.append(f"  {bag.path} [{bag.storage}] sha256 {bag.sha256[:12]}: {bag.messages} messages, "
                         f"{bag.steps} steps, {bag.gaps} gaps")
            if bag.unchecked:
                lines.append(f"    no CRCs in {', '.join(bag.unchecked)}: damage inside "
                             f"{'them' if len(bag.unchecked) > 1 else 'it'} cannot be detected (record with "
                             "fdq's recorder, or rewrite an MCAP with scripts/bag_add_crcs.py)")
            for topic, c in bag.topics.items():
                expected = "?" if c["expected"] is None else c["expected"]
                lines.append(f"    {topic:<28} {c['type']:<30} read {c['read']} / {expected}")
            if bag.out_of_order:
                lines.append(f"    stamps out of order: {bag.out_of_order}")
            if bag.lying_stamps:
                lines.append(f"    lying stamps (messages dropped): {bag.lying_stamps}")
            for topic, s in bag.sync.items():
                lines.append(f"    hold {topic:<24} age at the steps {s['age_ms_median']:.1f} / {s['age_ms_p95']:.1f} / "
                             f"{s['age_ms_max']:.1f} ms (median / p95 / max), the previous sample held at "
                             f"{s['held_steps']} of {s['steps']} steps")
            if bag.invalid:
                lines.append(f"    invalid messages: {bag.invalid}; first errors: {bag.first_errors[:3]}")
            if bag.salvage:
                s = bag.salvage
                lines.append(f"    SALVAGED: {s['bytes_read']} of {s['bytes_total']} bytes, "
                             f"{s['chunks_read']} chunks read, {s['chunks_skipped']} skipped "
                             f"({s['stopped_because']})")
            for warning in bag.warnings:
                lines.append(f"    WARNING: {warning}")
        lines.append(f"  steps {self.steps}: kept {self.kept} transitions, dropped {self.dropped_total}"
                     + (f" ({self.dropped_summary()})" if self.dropped else ""))
        lines.append(f"  episodes {self.episodes} (+{self.empty_episodes} with no kept steps), "
                     f"successes {self.successes}, terminals {self.terminals}, timeouts {self.timeouts}, "
                     f"ended by {self.ended_by}")
        lying = {t: f["lying"] for t, f in self.stamps.items() if f["lying"]}
        if lying:
            lines.append(f"  lying stamps (further than alignment.max_stamp_skew_s from the topic's typical latency; "
                         f"those messages dropped): {lying}")
        unjudged = [t for t, f in self.stamps.items() if not f["judged"]]
        if unjudged:
            lines.append(f"  stamps not checked against receive times (another clock, e.g. sim time): {len(unjudged)} "
                         "topic(s)")
        if self.clipped_actions:
            lines.append(f"  actions clipped to the spec's bounds: {self.clipped_actions}")
        if self.seconds:
            lines.append(f"  {self.messages} messages in {self.seconds:.2f} s "
                         f"({self.messages / self.seconds:,.0f} msg/s)")
        return "\n".join(lines)
