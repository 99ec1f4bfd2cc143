"""Streaming time alignment: timestamped samples of many topics -> control steps.

Pure Python, no ROS: samples come in (roughly) the bag's log-time order, already reduced to tuples
of floats (an observation is a tuple too: arrays are built per block by the writer, not per step).
Each control step is a command message (or a point of a fixed grid at the control rate); its
observation is the latest sample of each observation topic stamped at or before the step (a
zero-order hold), and no older than that topic's `max_age`. A sample's stamp is its header stamp or
its receive time, plus the topic's known delay, as the converter sets them: a step never uses a
sample stamped after it (no future leakage). A step is resolved as soon as every stream has moved past its stamp (or after
`settle_ns` of log time, so a dead stream cannot stall the conversion), and buffers are pruned
behind it: memory is bounded by the settle window, not by the bag.

Segments (the dataset's episodes) end where the episode index changes, where consecutive steps are
further apart than the gap (default: one period plus the tolerance), and at the end of the bag. For the last
step of a segment the next observation is sampled one period later (or just before the next
episode starts, whichever is first) with the same tolerance rule.

Grid steps (`step_source: grid`) sit at t0 + k * period from the first command t0; where the
commands pause for longer than the gap the grid stops after the last window holding a command and
starts again at the next command (its phase may have moved; the segment ends there). A grid step at
t covers [t, t + period): its action is the command in force at t (`latest`: the newest stamped at
or before t, no older than the command topic's max_age), or the mean or the sum of the commands
stamped in [t, t + period) (`mean`, `sum`: a command stream faster than the control rate). Such a
step is only queued once a command stamped at or after t + period has arrived (or at a pause, or at
the end of input), so its window is complete when it resolves.

A command over several topics (an arm and a gripper, `other_parts`): the step part's messages make the
steps (or set the grid); every other part is paired with each step. A `latest` part's value at t is
its latest message stamped at or before t + tolerance (a gripper published a few ms after the arm
belongs to the same step; the next step's command is a period away), no older than its max_age; a
mean / sum part aggregates its own window [t, t + period). The action is the parts in spec order.
"""

from __future__ import annotations

import math
from array import array
from bisect import bisect_left, bisect_right, insort
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

Values = tuple[float, ...]
PRUNE_EVERY = 16  # steps; pruning later only keeps a few more samples, never loses needed ones


@dataclass
class SampleBuffer:
    """Stamped samples of one stream, sorted by stamp, pruned from the front."""

    name: str
    stamps: list[int] = field(default_factory=list)
    values: list = field(default_factory=list)
    head: int = 0
    latest: int = -(2**63)
    out_of_order: int = 0

    def add(self, stamp: int, log: int, value: object) -> None:
        """Insert a sample (`log`, the receive time, is unused here: it keeps the sink signature)."""
        if stamp >= self.latest:
            self.stamps.append(stamp)
            self.values.append(value)
            self.latest = stamp
            return
        self.out_of_order += 1
        i = bisect_right(self.stamps, stamp, lo=self.head)
        self.stamps.insert(i, stamp)
        self.values.insert(i, value)

    def at_or_before(self, t: int) -> int:
        """Index of the latest sample stamped <= t, or -1."""
        i = bisect_right(self.stamps, t, lo=self.head) - 1
        return i if i >= self.head else -1

    def prune_before(self, t: int) -> None:
        """Forget samples older than t, keeping the newest of them (it tells stale from missing)."""
        i = bisect_right(self.stamps, t, lo=self.head) - 1
        if i > self.head:
            self.head = i
        if self.head > 1024 and self.head * 2 > len(self.stamps):
            del self.stamps[: self.head]
            del self.values[: self.head]
            self.head = 0

    def __len__(self) -> int:
        return len(self.stamps) - self.head


@dataclass
class PartStream:
    """A command part other than the step part, paired with each step (module docstring)."""

    name: str  # its topic (drop reasons: missing:<topic>, stale:<topic>)
    position: int  # its place among the command's parts (spec order)
    max_age_ns: int  # latest: how old its message may be at the step
    aggregate: str | Sequence[str] = "latest"  # or mean / sum (one, or one per axis) over [t, t + period)


@dataclass
class AlignConfig:
    """What the aligner needs from the task spec, in plain numbers.

    Samples arrive per observation topic (all of that topic's fields at once); `obs_order` maps the
    concatenation of topic vectors (in `topics` order) to the spec's feature order.
    """

    topics: list[str]
    scalar_names: list[str]  # one per scalar of the observation (spec order), for NaN reasons
    obs_order: list[int] | None  # None: the topic concatenation already is the spec order
    period_ns: int
    tolerance_ns: int  # how old a held sample may be: the default of every stream
    step_source: str = "command"  # or "grid"
    reward_topic: bool = True  # False: reward comes from success
    settle_ns: int = 2_000_000_000
    max_age_ns: list[int] | None = None  # per observation topic (in `topics` order); None: tolerance_ns
    episode_held: bool = False  # the episode index is published once per episode (held until it changes)
    gap_ns: int | None = None  # steps further apart than this split a segment; None: period + tolerance
    # streams' values -> the observation (spec order, derived blocks): fdq_ros.spec.observation's
    # assembler, the policy node's too; None: concatenate and apply obs_order
    assemble: Callable[[Sequence[Values]], Values] | None = None
    # grid: the command in force at t ("latest"), or "mean" / "sum" over [t, t + period), or one of
    # those two per axis
    command_aggregate: str | Sequence[str] = "latest"
    command_max_age_ns: int | None = None  # grid + latest: how old the command in force may be; None: tolerance_ns
    other_parts: Sequence[PartStream] = ()  # the command's other parts (several topics), paired per step
    step_position: int = 0  # the step part's place among the command's parts


@dataclass(slots=True)
class Step:
    """One resolved control step. `*_problem` names why a part is unusable (None: fine)."""

    t: int
    episode: float | None
    obs: Values | None
    obs_problem: str | None
    action: Values | None
    action_problem: str | None
    reward_in: float | None  # reward stamped in (previous step, this step]
    success: bool  # success signal at this step
    new_segment: bool


@dataclass(slots=True)
class SegmentEnd:
    """The end of a segment: the observation after its last step, and why it ended."""

    cause: str  # "episode", "gap" or "end"
    obs: Values | None
    obs_problem: str | None
    reward_in: float | None
    success: bool


@dataclass(slots=True)
class _Pending:
    t: int
    log: int
    action: Values | None


class StepAligner:
    """Feed one message's samples with `add_*`, then `advance(log_time)`; collect the resolved
    `Step`/`SegmentEnd` events from `events`."""

    def __init__(self, config: AlignConfig) -> None:
        self.cfg = config
        self.features = [SampleBuffer(topic) for topic in config.topics]
        self.command = SampleBuffer("command")
        self.reward = SampleBuffer("reward")
        self.success = SampleBuffer("success")
        self.episode = SampleBuffer("episode")
        self.episode_changes: deque[tuple[int, float]] = deque()
        self.max_age = list(config.max_age_ns) if config.max_age_ns is not None else \
            [config.tolerance_ns] * len(self.features)
        self.command_max_age = config.command_max_age_ns if config.command_max_age_ns is not None \
            else config.tolerance_ns
        self._oldest_needed = max([config.tolerance_ns, self.command_max_age, *self.max_age])
        self._window, self._mean = _aggregation(config.command_aggregate, config.step_source)
        # The other command parts: (buffer, lead, max_age, window, mean); a part's samples are stored
        # `lead` earlier than stamped, so the hold rule and the wait for a stream to move past a step
        # apply unchanged (latest: paired up to tolerance after the step; a window: [t, t + period)).
        self.parts: list[tuple[SampleBuffer, int, int, bool, bool | tuple[bool, ...] | None]] = []
        for part in config.other_parts:
            window, mean = _aggregation(part.aggregate, config.step_source)
            lead = config.period_ns if window else config.tolerance_ns
            self.parts.append((SampleBuffer(part.name), lead, part.max_age_ns + lead, window, mean))
        self._oldest_needed = max([self._oldest_needed, *(age + lead for _b, lead, age, _w, _m in self.parts)])
        self.gap_ns = config.gap_ns if config.gap_ns is not None else config.period_ns + config.tolerance_ns
        # Synchronisation figures per observation topic, over the steps: the age of the held sample
        # (ns) and how often a step held the same sample as the step before (a slower topic).
        self.ages = [array("q") for _ in self.features]
        self.held = [0] * len(self.features)
        self._last_stamp = [-(2**63)] * len(self.features)  # stamp each stream held at the last step
        self._streams = list(zip(range(len(self.features)), self.features, self.max_age, strict=True))
        self._assemble = config.assemble if config.assemble is not None else self._concatenate
        # A held episode index never moves past a step within its episode: waiting for it would only
        # delay every step by the settle window, so it is not a stream the resolution waits on.
        required = [*self.features, self.success] + ([] if config.episode_held else [self.episode])
        if config.reward_topic:
            required.append(self.reward)
        if config.step_source == "grid":
            required.append(self.command)
        required.extend(buf for buf, *_rest in self.parts)
        self._required = required
        self.blocker = required[0]  # the stream that held resolution up last (checked first)
        self.pending: deque[_Pending] = deque()
        self.events: list[Step | SegmentEnd] = []
        self.log_now = -(2**63)
        self.last_t: int | None = None  # stamp of the last resolved step
        self.segment_start: int | None = None  # stamp of the first step of the current segment
        self.last_episode: float | None = None
        self.late_commands = 0
        self.fast_steps = 0  # step_source command: steps less than half a period after the previous one
        self.duplicate_commands = 0
        self.grid_next: int | None = None
        self.steps = 0
        self.gaps = 0

    # -- input ---------------------------------------------------------------------------------
    def add_feature(self, index: int, stamp: int, log: int, value: Values) -> None:
        self.features[index].add(stamp, log, value)

    def add_reward(self, stamp: int, log: int, value: float) -> None:
        self.reward.add(stamp, log, value)

    def add_success(self, stamp: int, log: int, value: float) -> None:
        self.success.add(stamp, log, value)

    def add_episode(self, stamp: int, log: int, value: float) -> None:
        changes = self.episode_changes
        if stamp >= self.episode.latest and (not changes or changes[-1][1] != value):
            changes.append((stamp, value))
        self.episode.add(stamp, log, value)

    def add_part(self, index: int, stamp: int, log: int, value: Values) -> None:
        """A message of other command part `index` (in `other_parts` order)."""
        buf, lead = self.parts[index][0], self.parts[index][1]
        buf.add(stamp - lead, log, value)

    def add_command(self, stamp: int, log: int, value: Values) -> None:
        if self.cfg.step_source == "grid":
            self._grid_command(stamp, log, value)
        else:
            if self.last_t is not None and stamp <= self.last_t:
                self.late_commands += 1  # its step was already resolved: cannot be placed
            elif self.pending and stamp == self.pending[-1].t:
                self.duplicate_commands += 1  # a second command for one observation: keep the first
            elif self.pending and stamp < self.pending[-1].t:
                self.command.out_of_order += 1
                items = list(self.pending)
                insort(items, _Pending(stamp, log, value), key=lambda p: p.t)
                self.pending.clear()  # in place: callers hold a reference to it
                self.pending.extend(items)
            else:
                self.pending.append(_Pending(stamp, log, value))

    def _grid_command(self, stamp: int, log: int, value: Values) -> None:
        """A command of a grid-stepped stream: queue the grid steps it completes."""
        buf = self.command
        newest = buf.latest
        period = self.cfg.period_ns
        if self.grid_next is None:
            self.grid_next = stamp  # the grid's phase: the first command
        elif stamp - newest > self.gap_ns:
            # The commands paused (a reset, an outage): no steps in the pause. The old grid ends with
            # the last window holding a command; the next starts at this command, in its phase.
            self._queue_grid(newest, log)
            self.grid_next = stamp
        elif self._window and self.last_t is not None and stamp < self.last_t + period:
            self.late_commands += 1  # its step's window was already resolved: it is left out
        buf.add(stamp, log, value)
        # A window [t, t + period) is complete once a command stamped at or after its end is in.
        self._queue_grid(stamp - period if self._window else stamp, log)

    def _queue_grid(self, until: int, log: int) -> None:
        """Queue the grid steps stamped at or before `until`."""
        t = self.grid_next
        assert t is not None
        period = self.cfg.period_ns
        pending = self.pending
        while t <= until:
            pending.append(_Pending(t, log, None))
            t += period
        self.grid_next = t

    def finish(self) -> None:
        """End of input: resolve what is pending and close the last segment."""
        if self.grid_next is not None:  # the last windows holding a command
            self._queue_grid(self.command.latest, self.log_now)
        while self.pending:
            self._resolve(self.pending.popleft())
        if self.last_t is not None:
            self._end_segment("end", self.last_t + self.cfg.period_ns, None)
            self.last_t = None

    # -- resolution ----------------------------------------------------------------------------
    def advance(self, log: int) -> None:
        """Call after each message's samples are added: resolves the steps that are settled."""
        if log > self.log_now:
            self.log_now = log
        pending = self.pending
        while pending:
            p = pending[0]
            t = p.t
            if self.log_now - p.log < self.cfg.settle_ns:
                if self.blocker.latest <= t:  # the stream that held us up last time, first
                    return
                for buf in self._required:
                    if buf.latest <= t:
                        self.blocker = buf
                        return
            pending.popleft()
            self._resolve(p)

    def _episode_at(self, t: int) -> tuple[float | None, int | None]:
        """Episode index at t and the stamp where it began."""
        changes = self.episode_changes
        found: tuple[int, float] | None = None
        for stamp, value in changes:
            if stamp <= t:
                found = (stamp, value)
            else:
                break
        if found is None:
            return None, None
        return found[1], found[0]

    def _sample_obs(self, t: int, since: int | None) -> tuple[Values | None, str | None]:
        """The observation at t by the hold rule, or (None, why not). A step's (since None) is also
        counted in the synchronisation figures; a segment's closing one (since = its last step) must
        hold a sample newer than that step."""
        parts = []
        fresh = since is None
        ages, held, last = self.ages, self.held, self._last_stamp
        for k, buf, max_age in self._streams:
            stamps = buf.stamps
            j = bisect_right(stamps, t, buf.head) - 1
            if j < buf.head:
                return None, f"missing:{buf.name}"
            stamp = stamps[j]
            if since is None:
                ages[k].append(t - stamp)
                if last[k] == stamp:
                    held[k] += 1
                last[k] = stamp
            elif stamp > since:
                fresh = True
            if t - stamp > max_age:
                return None, f"stale:{buf.name}"
            parts.append(buf.values[j])
        obs = self._assemble(parts)
        total = sum(obs)  # NaN/inf anywhere make the sum non-finite
        if total - total != 0.0:
            for i, x in enumerate(obs):
                if not math.isfinite(x):  # (if none is, the sum merely overflowed)
                    return None, f"nonfinite:{self.cfg.scalar_names[i]}"
        if not fresh:
            return None, "no_new_observation"
        return obs, None

    def _concatenate(self, parts: list[Values]) -> Values:
        """The default assembly (no assembler given): the streams concatenated, then obs_order."""
        obs = parts[0] if len(parts) == 1 else sum(parts, ())
        order = self.cfg.obs_order
        return obs if order is None else tuple([obs[i] for i in order])

    def _reward_in(self, lo: int, hi: int) -> float | None:
        """Latest reward stamped in (lo, hi]."""
        buf = self.reward
        j = buf.at_or_before(hi)
        if j < 0 or buf.stamps[j] <= lo:
            return None
        return float(buf.values[j])

    def _success_at(self, t: int) -> bool:
        """The success signal held at t, within the current segment: a success set in an earlier
        episode (a flag published once, on success, and never unset) does not carry into the next."""
        buf = self.success
        j = buf.at_or_before(t)
        start = self.segment_start
        return j >= 0 and (start is None or buf.stamps[j] >= start) and bool(buf.values[j] > 0.5)

    def _success_after(self, t: int, until: int | None) -> bool:
        """Whether success was set by a sample stamped in (t, until) (until None: the end of input).

        An episode's success is often reported after its last command (a task manager's verdict, a
        slow state topic): until the next episode starts, it belongs to this episode's last step."""
        buf = self.success
        i = bisect_right(buf.stamps, t, lo=buf.head)
        end = len(buf.stamps) if until is None else bisect_left(buf.stamps, until, lo=i)
        return any(v > 0.5 for v in buf.values[i:end])

    def _end_segment(self, cause: str, t_end: int, until: int | None) -> None:
        """Close the segment whose last step is `last_t`: its next observation at t_end; `until`: where
        the next segment starts (None: the end of input), the end of what its success may be read from."""
        last = self.last_t
        assert last is not None
        obs, problem = self._sample_obs(t_end, since=last)
        reward = self._reward_in(last, t_end) if self.cfg.reward_topic else None
        success = self._success_at(t_end) or self._success_after(last, until)
        self.events.append(SegmentEnd(cause, obs, problem, reward, success))

    def _resolve(self, p: _Pending) -> None:
        t = p.t
        cfg = self.cfg
        episode, began = self._episode_at(t)
        new_segment = False
        if self.last_t is not None:
            if episode != self.last_episode:
                t_end = min(began - 1, self.last_t + cfg.period_ns) if began is not None else t - 1
                self._end_segment("episode", max(t_end, self.last_t), began if began is not None else t)
                new_segment = True
            elif t - self.last_t > self.gap_ns:
                self._end_segment("gap", self.last_t + cfg.period_ns, t)
                self.gaps += 1
                new_segment = True
        else:
            new_segment = True
        if new_segment:
            self.segment_start = t
        obs, obs_problem = self._sample_obs(t, since=None)
        if cfg.step_source == "grid":
            if self._window:
                action, action_problem = self._window_action(t)
            else:
                j = self.command.at_or_before(t)
                if j < 0:
                    action, action_problem = None, "missing:command"
                elif t - self.command.stamps[j] > self.command_max_age:
                    action, action_problem = None, "stale:command"
                else:
                    action, action_problem = self.command.values[j], None
        else:
            action, action_problem = p.action, None
            if self.last_t is not None and 2 * (t - self.last_t) < cfg.period_ns:
                self.fast_steps += 1  # commands faster than the control rate (the converter warns)
        if self.parts and action_problem is None:
            action, action_problem = self._paired(t, action)
        # NaN/inf commands are caught with the bounds check in TransitionLabeler (one pass).
        reward = (
            self._reward_in(self.last_t, t)
            if cfg.reward_topic and self.last_t is not None and not new_segment
            else None
        )
        self.events.append(
            Step(
                t, episode, obs, obs_problem, action, action_problem, reward,
                self._success_at(t), new_segment,
            )
        )
        self.steps += 1
        self.last_t = t
        self.last_episode = episode
        if self.steps % PRUNE_EVERY == 0:
            self._prune(t)

    def _window_action(self, t: int) -> tuple[Values | None, str | None]:
        """The mean or sum of the commands stamped in [t, t + period), summed in stamp order."""
        return _window(self.command, t, t + self.cfg.period_ns, self._mean, "missing:command")

    def _paired(self, t: int, step_action: Values | None) -> tuple[Values | None, str | None]:
        """The whole action at t: the step part's values and every other part's, in spec order."""
        values: list[Values | None] = [None] * (len(self.parts) + 1)
        values[self.cfg.step_position] = step_action
        others = [k for k in range(len(values)) if k != self.cfg.step_position]
        for k, (buf, lead, max_age, window, mean) in zip(others, self.parts, strict=True):
            if window:  # stored a period early: [t, t + period) is [t - period, t) here
                value, problem = _window(buf, t - lead, t, mean, f"missing:{buf.name}")
                if problem is not None:
                    return None, problem
            else:
                j = buf.at_or_before(t)
                if j < 0:
                    return None, f"missing:{buf.name}"
                if t - buf.stamps[j] > max_age:
                    return None, f"stale:{buf.name}"
                value = buf.values[j]
            values[k] = value
        return tuple(x for v in values if v is not None for x in v), None

    def _prune(self, t: int) -> None:
        keep = t - self._oldest_needed - 1
        for buf in self.features:
            buf.prune_before(keep)
        self.reward.prune_before(keep)
        self.success.prune_before(keep)
        self.episode.prune_before(keep)
        self.command.prune_before(keep)
        for buf, *_rest in self.parts:
            buf.prune_before(keep)
        changes = self.episode_changes
        while len(changes) > 1 and changes[1][0] <= t:
            changes.popleft()

    def trim(self) -> None:
        """Bound memory where no step is pending (a stretch of state without commands): forget
        samples further behind the newest stamps than any late command could still reach."""
        if self.pending:
            return  # resolution prunes
        newest = min((buf.latest for buf in self._required), default=-(2**63))
        if newest == -(2**63):
            newest = max(buf.latest for buf in self._required)
        keep = newest - self.cfg.settle_ns - self._oldest_needed
        if self.last_t is not None:
            keep = min(keep, self.last_t - self._oldest_needed - 1)  # the segment end needs these
        for buf in [*self.features, self.reward, self.success, self.episode, self.command,
                    *(b for b, *_rest in self.parts)]:
            buf.prune_before(keep)

    def sync_figures(self) -> dict[str, dict[str, float | int]]:
        """Per observation topic: steps sampled, age of the held sample at them (median, p95, max, in
        ms), and steps that held the previous step's sample."""
        out: dict[str, dict[str, float | int]] = {}
        for buf, ages, held in zip(self.features, self.ages, self.held, strict=True):
            if not ages:
                continue
            a = sorted(ages)
            out[buf.name] = {"steps": len(a), "age_ms_median": a[len(a) // 2] / 1e6,
                             "age_ms_p95": a[min(len(a) - 1, int(0.95 * len(a)))] / 1e6,
                             "age_ms_max": a[-1] / 1e6, "held_steps": held}
        return out

    def out_of_order_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for buf in [*self.features, self.reward, self.success, self.episode, self.command,
                    *(b for b, *_rest in self.parts)]:
            if buf.out_of_order:
                counts[buf.name] = counts.get(buf.name, 0) + buf.out_of_order
        return counts


def _aggregation(agg: str | Sequence[str], step_source: str) -> tuple[bool, bool | tuple[bool, ...] | None]:
    """(whether a step aggregates a window [t, t + period), which axes are divided by the count: None
    (all summed), True (all) or per axis) of a command part's `aggregate`."""
    modes = (agg,) if isinstance(agg, str) else tuple(agg)
    if not set(modes) <= {"latest", "mean", "sum"} or (len(modes) > 1 and "latest" in modes):
        raise ValueError(f"command_aggregate must be latest, mean, sum or mean/sum per axis, got {agg!r}")
    window = modes != ("latest",)
    if window and step_source != "grid":
        raise ValueError("command_aggregate mean/sum needs step_source grid")
    mean = None if set(modes) == {"sum"} else True if set(modes) == {"mean"} else tuple(m == "mean" for m in modes)
    return window, mean


def _window(buf: SampleBuffer, lo_t: int, hi_t: int, mean: bool | tuple[bool, ...] | None,
            missing: str) -> tuple[Values | None, str | None]:
    """The mean or sum of `buf`'s samples stamped in [lo_t, hi_t), summed in stamp order."""
    stamps = buf.stamps
    lo = bisect_left(stamps, lo_t, buf.head)
    hi = bisect_left(stamps, hi_t, lo)
    if lo == hi:
        return None, missing
    if hi - lo == 1:
        return buf.values[lo], None
    total = [sum(column) for column in zip(*buf.values[lo:hi], strict=True)]
    if mean is None:
        return tuple(total), None
    n = hi - lo
    if isinstance(mean, tuple):
        return tuple([x / n if m else x for x, m in zip(total, mean, strict=True)]), None
    return tuple([x / n for x in total]), None
