"""Labelled transitions -> the dataset file's columns: the pipeline's last stage (reader -> aligner ->
labeler -> this block writer), on top of the format's writer (`fdq_core.data.hdf5.DatasetWriter`).

Its own module because it is the one place that sees the values as they are stored (float32), so
it holds the last finiteness check and the corrections it makes to the labeller's statistics.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fdq_core.data.hdf5 import DatasetWriter
from fdq_ros.convert.label import LabelStats, Transition


class TransitionWriter:
    """Labelled transitions into the dataset writer (fdq_core.data.hdf5), stacked into its columns
    a block at a time: one numpy conversion per block, not per event.

    Finiteness is checked here, on the values as stored (float32), not only upstream on float64:
    a value beyond float32's range (3.4e38) passes the aligner's NaN/inf check but would be stored
    as inf. Such a transition is dropped and counted like the labeller's `nonfinite:` drops, and the
    labeller's statistics are corrected. The last kept transition is held back until the next block
    (or the end), so an episode whose final transition is dropped can still be closed on the one
    before it (marked timeout), as the labeller would have done."""

    EXTRA = {"episode_ids": np.int64, "stamps_ns": np.int64}

    def __init__(self, writer: DatasetWriter, stats: LabelStats, feature_names: Sequence[str]) -> None:
        self.writer = writer
        self.stats = stats
        self.feature_names = list(feature_names)
        self._queue: list[Transition] = []

    @property
    def total(self) -> int:
        """Transitions so far (written or still queued)."""
        return self.writer.count + len(self._queue)

    def extend(self, transitions: list[Transition]) -> None:
        self._queue.extend(transitions)
        if len(self._queue) >= self.writer.block:
            self.flush(final=False)

    def flush(self, final: bool = True) -> None:
        queue = self._queue
        if not queue:
            return
        # float64 first: numpy's float64 path for nested Python floats is the fast one; then the
        # stored dtype (overflow to inf is what is checked next, so numpy need not warn about it).
        with np.errstate(over="ignore"):
            floats = {
                "observations": np.asarray([t.obs for t in queue], np.float64).astype(np.float32),
                "actions": np.asarray([t.action for t in queue], np.float64).astype(np.float32),
                "rewards": np.asarray([t.reward for t in queue], np.float64).astype(np.float32),
                "next_observations": np.asarray([t.next_obs for t in queue], np.float64).astype(np.float32),
            }
        finite = np.isfinite(floats["rewards"])
        for key in ("observations", "actions"):
            finite &= np.isfinite(floats[key]).all(axis=1)
        next_finite = np.isfinite(floats["next_observations"]).all(axis=1)
        if not next_finite.all():
            # As the labeller does for a terminal whose next observation is unusable: the task ended
            # there, the next observation is never bootstrapped from, store a copy of the observation.
            ended = finite & ~next_finite & np.asarray([t.terminal for t in queue], np.bool_)
            floats["next_observations"][ended] = floats["observations"][ended]
            finite &= next_finite | ended
        keep = np.arange(len(queue))
        if not finite.all():
            self._drop(queue, floats, finite)
            keep = np.flatnonzero(finite)
        held: list[Transition] = []
        if not final and len(keep):
            held = [queue[keep[-1]]]
            keep = keep[:-1]
        rows = [queue[i] for i in keep]
        self.writer.append({
            **{key: value[keep] for key, value in floats.items()},
            "terminals": np.asarray([t.terminal for t in rows], np.bool_),
            "timeouts": np.asarray([t.timeout for t in rows], np.bool_),
            "episode_ids": np.asarray([t.episode for t in rows], np.int64),
            "stamps_ns": np.asarray([t.stamp for t in rows], np.int64),
        })
        self._queue = held

    def _drop(self, queue: list[Transition], floats: dict[str, np.ndarray], finite: np.ndarray) -> None:
        """Count the transitions that are not finite as stored, and close their episodes."""
        stats = self.stats
        for i in np.flatnonzero(~finite):
            t = queue[i]
            stats.dropped[self._reason(floats, i)] += 1
            stats.kept -= 1
            stats.terminals -= t.terminal
            stats.timeouts -= t.timeout
            stats.successes -= t.terminal  # successes are counted at their (terminal) transition
            if not (t.terminal or t.timeout):
                continue
            before = [j for j in range(i) if finite[j] and queue[j].episode == t.episode]
            if not before:  # nothing of this episode was kept
                stats.episodes -= 1
                stats.empty_episodes += 1
            elif not (last := queue[before[-1]]).terminal and not last.timeout:
                last.timeout = True
                stats.timeouts += 1

    def _reason(self, floats: dict[str, np.ndarray], i: int) -> str:
        """The labeller's drop reason for the first non-finite value of row i (same precedence)."""
        obs = np.flatnonzero(~np.isfinite(floats["observations"][i]))
        if len(obs):
            return f"nonfinite:{self.feature_names[obs[0]]}"
        if not np.isfinite(floats["actions"][i]).all():
            return "nonfinite:command"
        nxt = np.flatnonzero(~np.isfinite(floats["next_observations"][i]))
        if len(nxt):
            return f"next_nonfinite:{self.feature_names[nxt[0]]}"
        return "nonfinite:reward"
