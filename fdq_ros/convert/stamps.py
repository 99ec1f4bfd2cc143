"""Stamps that lie: a header stamp far from where its receive time puts it (a clock step, a driver's
bad clock, a stamp copied from an old message).

The converter places a stamped message at its header stamp. A stamp that is wrong by a second would
put the message a second away from when it was measured: for a rarely published topic, a frame that
arrived late would be used for steps before it arrived. So, per topic, the receive time minus the
stamp (the topic's latency) is tracked, and a message whose latency is further than
`alignment.max_stamp_skew_s` from the topic's typical latency (the median of its recent accepted
messages) is a lying stamp: counted and dropped. One rule for every role: an observation placed
at its receive time instead would still be a frame of unknown age, and a command re-placed would
pair its action with another step's observation; a dropped frame leaves the hold rule to the ones
around it (or marks the step stale), so no step ever uses a frame it arrived after.

Judged only where stamps and receive times share a clock: a typical latency over `SAME_CLOCK_S`
means the stamps come from another clock (simulation time against the logger's wall clock, fdq's own
sim bags), where only the stamps order messages; such a topic is not judged. The first `WARMUP`
messages of a topic are taken as they are (the typical latency is learnt from them); a checker lives
for a whole conversion, so with one bag per episode only the first bag's first messages are.
"""

from __future__ import annotations

from collections import deque

SAME_CLOCK_S = 1.0  # a typical |latency| above this: stamps and receive times are different clocks
WARMUP = 3  # messages taken as they are before a topic's typical latency is known
WINDOW = 64  # accepted latencies the typical one is the median of
REFRESH = 16  # accepted messages between two updates of the median


class StampCheck:
    """`place(stamp, log) -> stamp` for one topic's messages: the header stamp, or None for a lying
    stamp (counted in `lying`: the converter drops the message)."""

    def __init__(self, topic: str, max_skew_s: float) -> None:
        self.topic = topic
        self.max_skew_ns = round(max_skew_s * 1e9)
        self.recent: deque[int] = deque(maxlen=WINDOW)
        self.typical: int | None = None
        self.since_refresh = 0
        self.lying = 0  # messages dropped for a lying stamp
        self.largest_ns = 0  # the largest skew among them
        self.other_clock = False  # stamps and receive times from different clocks: not judged

    def place(self, stamp: int, log: int) -> int | None:
        if self.other_clock:  # nothing to judge against (the converter's hot path: return at once)
            return stamp
        latency = log - stamp
        typical = self.typical
        if typical is None:
            return self._learn(stamp, latency)
        skew = latency - typical
        if skew > self.max_skew_ns or skew < -self.max_skew_ns:
            self.lying += 1
            self.largest_ns = max(self.largest_ns, abs(skew))
            return None
        self.recent.append(latency)
        self.since_refresh += 1
        if self.since_refresh >= REFRESH:
            self._refresh()
        return stamp

    def _learn(self, stamp: int, latency: int) -> int:
        self.recent.append(latency)
        if len(self.recent) >= WARMUP:
            self._refresh()
            self.other_clock = abs(self.typical or 0) > SAME_CLOCK_S * 1e9
        return stamp

    def _refresh(self) -> None:
        ordered = sorted(self.recent)
        self.typical = ordered[len(ordered) // 2]
        self.since_refresh = 0

    def figures(self) -> dict[str, float | int | bool]:
        """What the report shows for this topic."""
        return {"lying": self.lying, "largest_skew_s": round(self.largest_ns / 1e9, 6),
                "typical_latency_s": round((self.typical or 0) / 1e9, 6), "judged": not self.other_clock}
