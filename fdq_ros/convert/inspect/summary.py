"""The summary of a set of bags, and `inspect_bags`, which makes it.

Kept apart as the one place that runs the steps in order: read each bag (reading), summarise per bag
and over all bags (statistics), guess (guesses), note (notes); the summary then prints itself
(table), dumps itself as JSON, or writes the draft task spec (draft).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdq_ros.convert.inspect.draft import draft_spec
from fdq_ros.convert.inspect.guesses import Guess, episode_starts, make_guess
from fdq_ros.convert.inspect.notes import make_notes
from fdq_ros.convert.inspect.reading import InspectError, TopicRecord, read_bag, with_hint
from fdq_ros.convert.inspect.statistics import (
    MAX_STAMP_SKEW_S,
    BagStats,
    TfEdge,
    TfTree,
    TopicSummary,
    bag_stats,
    summarise,
    tf_edges,
)
from fdq_ros.convert.inspect.table import format_summary
from fdq_ros.convert.sources import BagInputError, resolve_bags


@dataclass
class BagSummary:
    """What `inspect_bags` found: per bag, totals over all bags, notes and guesses."""

    bags: list[BagStats]
    totals: dict[str, TopicSummary]
    guess: Guess
    notes: list[str]
    tf: list[TfEdge] = field(default_factory=list)  # the tf edges over all bags
    records: list[dict[str, TopicRecord]] = field(repr=False, default_factory=list)  # per bag, per topic
    max_stamp_skew_s: float = MAX_STAMP_SKEW_S  # a stamp further than this from its typical latency lies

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
            "settings": {"max_stamp_skew_s": self.max_stamp_skew_s},
            "lying_stamps": {t: s.lying_stamps for t, s in self.totals.items() if s.lying_stamps is not None},
            "other_clock": [t for t, s in self.totals.items() if s.other_clock],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def format(self) -> str:
        return format_summary(self)

    def draft_spec(self, name: str | None = None) -> str:
        return draft_spec(self, name=name)


def inspect_bags(paths: Sequence[str | Path], *, command: str | Sequence[str] | None = None,
                 salvage: bool = False, max_stamp_skew_s: float = MAX_STAMP_SKEW_S) -> BagSummary:
    """Read every message of the bags behind `paths` (resolve_bags) once; raises InspectError.
    `command`: the command topic(s) in part order (the first is the step part), or None to guess."""
    if not 0.0 < max_stamp_skew_s <= 3600.0:
        raise InspectError(f"--max-stamp-skew {max_stamp_skew_s:g}: must be in (0, 3600] s -> a few control "
                           "periods, e.g. 0.25")
    try:
        inputs = resolve_bags(paths)
    except BagInputError as err:
        raise InspectError(with_hint(str(err))) from None
    read = [(bag, *read_bag(bag, salvage)) for bag in inputs]
    records_all = [records for _bag, records, _problems in read]
    by_topic: dict[str, list[TopicRecord]] = {}
    for records in records_all:
        for topic, record in records.items():
            by_topic.setdefault(topic, []).append(record)
    skew = max_stamp_skew_s
    totals = {t: summarise(t, a, max_skew_s=skew) for t, a in sorted(by_topic.items())}
    starts = episode_starts(totals, records_all)
    if starts is not None:  # holes across an episode start are its end, not drops: summarise again
        per_topic: dict[str, list[list[int]]] = {}
        for records, bag_starts in zip(records_all, starts, strict=True):
            for topic in records:
                per_topic.setdefault(topic, []).append(bag_starts)
        totals = {t: summarise(t, a, max_skew_s=skew, boundaries=per_topic[t]) for t, a in sorted(by_topic.items())}
    bags = [bag_stats(bag, records, problems, max_skew_s=skew, starts=starts[b] if starts is not None else ())
            for b, (bag, records, problems) in enumerate(read)]
    summary = BagSummary(bags, totals, Guess(), [], tf=tf_edges(by_topic, skew), records=records_all,
                         max_stamp_skew_s=skew)
    topics = [command] if isinstance(command, str) else list(command or [])
    summary.guess = make_guess(summary, topics or None)
    summary.notes = make_notes(summary)
    return summary
