"""Resolved steps -> labelled transitions (reward, terminal, timeout), one episode at a time.

Kept apart from alignment because labelling is task semantics, not timing: `terminals` marks a true
task end (success, when the spec says success ends the episode), `timeouts` marks a trajectory cut
for any other reason (horizon, next episode without success, gap, end of bag), so that offline RL
bootstraps through timeouts but not through terminals (the D4RL convention).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from fdq_ros.convert.align import SegmentEnd, Step, Values


@dataclass(slots=True)
class Transition:
    obs: Values
    action: Values
    reward: float
    next_obs: Values
    terminal: bool
    timeout: bool
    episode: int  # dataset episode index (0, 1, ... across all bags)
    stamp: int  # ns, the step's stamp


@dataclass
class LabelStats:
    """What happened to the steps: kept, dropped (by reason), episodes and successes."""

    kept: int = 0
    dropped: Counter = field(default_factory=Counter)
    episodes: int = 0  # episodes with at least one kept transition
    empty_episodes: int = 0  # episodes whose steps were all dropped (or had none)
    successes: int = 0
    terminals: int = 0
    timeouts: int = 0
    clipped_actions: int = 0
    ended_by: Counter = field(default_factory=Counter)


class TransitionLabeler:
    """Feed `Step`/`SegmentEnd` events in order; collect finished transitions from `out`."""

    def __init__(
        self,
        *,
        horizon: int,
        success_ends_episode: bool,
        reward_from_success: bool,
        low: np.ndarray,
        high: np.ndarray,
        first_episode: int = 0,
    ) -> None:
        self.horizon = horizon
        self.success_ends_episode = success_ends_episode
        self.reward_from_success = reward_from_success
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        uniform = bool((self.low == self.low.flat[0]).all() and (self.high == self.high.flat[0]).all())
        self._uniform = (float(self.low.flat[0]), float(self.high.flat[0])) if uniform else None
        self.stats = LabelStats()
        self.out: list[Transition] = []
        self.next_episode = first_episode
        self._prev: Step | None = None
        self._steps = 0  # step candidates seen in this episode
        self._done: str | None = None  # why the episode is over before its segment ends
        self._ended: str | None = None  # "success" or "horizon" once that happened
        self._held: Transition | None = None  # last kept transition, until we know if it ends
        self._succeeded = False
        self._in_segment = False
        self.out_episode_open = False  # an episode gets its id when its first transition is kept

    def feed(self, event: Step | SegmentEnd) -> None:
        if isinstance(event, SegmentEnd):
            self._segment_end(event)
        else:
            self._step(event)

    def _step(self, step: Step) -> None:
        if step.new_segment and self._in_segment:
            raise AssertionError("a segment must end before the next one starts")  # pragma: no cover
        self._in_segment = True
        if self._prev is not None:
            self._make(self._prev, step.obs, step.obs_problem, step.reward_in, step.success, False)
        if self._done is not None:  # success or horizon reached: the rest of the segment is not data
            self.stats.dropped[self._done] += 1
            self._prev = None
            return
        self._prev = step
        self._steps += 1

    def _segment_end(self, end: SegmentEnd) -> None:
        if self._prev is not None and self._done is None:
            self._make(self._prev, end.obs, end.obs_problem, end.reward_in, end.success, True)
        self.stats.ended_by[self._ended or end.cause] += 1
        self._close_episode()
        self._prev = None
        self._steps = 0
        self._done = None
        self._ended = None
        self._succeeded = False
        self._in_segment = False

    def _make(
        self,
        step: Step,
        next_obs: Values | None,
        next_problem: str | None,
        reward_in: float | None,
        success: bool,
        last: bool,
    ) -> None:
        index = self._steps - 1  # this step's index in the episode
        terminal = success and self.success_ends_episode
        at_horizon = index + 1 >= self.horizon
        if terminal:
            self._done, self._ended = "after_terminal", "success"
        elif at_horizon:
            self._done, self._ended = "past_horizon", "horizon"
        if self.reward_from_success:
            reward: float | None = 1.0 if success else 0.0
        else:
            reward = reward_in
        end_without_next = terminal and next_problem is not None and next_obs is None and step.obs is not None
        if end_without_next:
            # A logger often stops at the success step: the task ended there, so the transition is
            # kept. Its next observation is never bootstrapped from (terminal), and is stored as a
            # copy of its observation.
            next_obs, next_problem = step.obs, None
        action = step.action
        problem = (
            step.obs_problem
            or step.action_problem
            or (f"next_{next_problem}" if next_problem else None)
            or ("missing:reward" if reward is None else None if math.isfinite(reward) else "nonfinite:reward")
        )
        clip = False
        if problem is None:
            assert action is not None
            clip = not self._within_bounds(action)
            if clip and not math.isfinite(sum(action)):
                problem = "nonfinite:command"
        if problem is not None:
            self.stats.dropped[problem] += 1
            return
        assert step.obs is not None and action is not None and next_obs is not None and reward is not None
        if success:  # counted only when its transition is written: successes and terminals agree
            self._succeeded = True
        if clip:
            self.stats.clipped_actions += 1
            action = tuple(np.clip(np.asarray(action, dtype=np.float64), self.low, self.high).tolist())
        self._release(False)
        if self._held is None and not self.out_episode_open:
            self._open_episode()
        self._held = Transition(
            step.obs, action, float(reward), next_obs, terminal,
            (not terminal) and (last or at_horizon), self.next_episode - 1, step.t,
        )

    def _within_bounds(self, action: Values) -> bool:
        """False for out-of-bounds or non-finite values.

        `action` is the step's action at the control rate: with `command.aggregate` mean or sum the
        aggregate, never its sub-commands. The bounds are those of what the policy outputs per step,
        so a sum of in-bounds deltas beyond them is clipped (and counted) like any other command: the
        policy could not have output more. Many clipped steps mean the bounds are too tight for the
        control rate (n deltas within +-b sum to up to +-n*b)."""
        if not math.isfinite(sum(action)):
            return False
        if self._uniform is not None:
            lo, hi = self._uniform
            return lo <= min(action) and max(action) <= hi
        return all(lo <= x <= hi for x, lo, hi in zip(action, self.low.tolist(), self.high.tolist(), strict=True))

    def _open_episode(self) -> None:
        self.next_episode += 1
        self.out_episode_open = True
        self.stats.episodes += 1

    def _release(self, ending: bool) -> None:
        held = self._held
        if held is None:
            return
        if ending and not held.terminal:
            held.timeout = True
        self.out.append(held)
        self.stats.kept += 1
        self.stats.terminals += held.terminal
        self.stats.timeouts += held.timeout
        self._held = None

    def _close_episode(self) -> None:
        self._release(True)
        if self.out_episode_open:
            self.stats.successes += self._succeeded
        else:
            self.stats.empty_episodes += 1
        self.out_episode_open = False
