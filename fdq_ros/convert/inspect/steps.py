"""Steps: where the draft's transitions come from, the step part's messages or a grid at a rate.

One transition per command is right while the observations keep up with the commands. A teleop
device streaming at 90 Hz into a robot whose fastest state topic is 30 Hz makes two of every three
such transitions see the same observation twice (next_obs == obs): nothing was observed between
them. So where the step part is more than GRID_FACTOR times faster than every observation stream
the draft reads, the draft steps on the grid at that observation's rate (`step_source: grid`) and
makes each step's action the aggregate of the commands in its period (docs/task_spec.md,
"Commands faster than the control rate"). Kept apart from the guesses of which topic is what: this
only reads rates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from fdq_ros.convert.inspect.reading import TWIST, TWIST_STAMPED
from fdq_ros.convert.inspect.statistics import TopicSummary, nice_rate, summarise
from fdq_ros.convert.inspect.timing import chain_records

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.guesses import TfChainGuess
    from fdq_ros.convert.inspect.summary import BagSummary

GRID_FACTOR = 1.5  # a step part faster than this many times the fastest observation: step on a grid


@dataclass
class StepGuess:
    """The draft's control rate and step source, and why."""

    control_rate_hz: float
    step_source: str = "command"  # command | grid
    aggregate: str | None = None  # the step part's command.aggregate on the grid (None: the default, latest)
    why: str = ""  # the control rate's comment
    notes: list[str] = field(default_factory=list)


def observation_rates(summary: BagSummary, seen: Sequence[TopicSummary],
                      chains: Sequence[TfChainGuess]) -> list[tuple[str, float]]:
    """(name, rate) of every periodic stream the draft observes: its topics and its tf chains'
    composed /tf streams (where the pose is placed)."""
    out = [(s.topic, float(s.rate_hz)) for s in seen if s.periodic and s.rate_hz]
    for c in chains:
        present = [r for r in chain_records(summary, c) if r is not None]
        if present:
            cs = summarise(c.stream, present)
            if cs.periodic and cs.rate_hz:
                out.append((c.stream, float(cs.rate_hz)))
    return out


def _aggregate(step: TopicSummary) -> tuple[str, str]:
    """The aggregate of an absolute command (the draft cannot tell a delta stream from the values),
    and what to check."""
    what = "velocities" if step.type in (TWIST, TWIST_STAMPED) else "absolute values (targets, positions)"
    return "mean", (f"GUESS: mean, for {what}; if each message is a displacement (a delta) to add up, "
                    "use sum")


def guess_steps(summary: BagSummary, step: TopicSummary, seen: Sequence[TopicSummary],
                chains: Sequence[TfChainGuess]) -> StepGuess:
    """The step part's own rate with one step per command, or, where it is more than GRID_FACTOR
    times the fastest observation stream's, that stream's rate on the grid with the commands of
    each period averaged."""
    rate = nice_rate(float(step.rate_hz or 0.0))
    measured = f"{step.rate_hz:.3f} Hz measured" if step.rate_hz else "no rate measured"
    own = StepGuess(rate, why=f"GUESS: the rate of the command topic {step.topic} ({measured})")
    rates = observation_rates(summary, seen, chains)
    if not step.periodic or not step.rate_hz or not rates:
        return own
    name, fastest = max(rates, key=lambda r: r[1])
    if step.rate_hz <= GRID_FACTOR * fastest:
        return own
    grid = nice_rate(fastest)
    agg, agg_why = _aggregate(step)
    share = 1.0 - fastest / step.rate_hz
    return StepGuess(grid, "grid", agg, why=(
        f"GUESS: the rate of the fastest observation topic {name} ({fastest:.3f} Hz measured), not of the "
        f"command topic {step.topic} ({step.rate_hz:.3f} Hz): see the NOTE above"), notes=[
        f"{step.topic} ({nice_rate(step.rate_hz):g} Hz) is {step.rate_hz / fastest:.1f}x faster than the "
        f"fastest observation topic the draft reads ({name}, {grid:g} Hz): one step per command would give "
        f"~{100 * share:.0f}% of the transitions no new observation (next_obs == obs), so the draft steps on "
        f"the {grid:g} Hz grid (step_source: grid) with each step's action the aggregate of the commands in "
        f"its period (command.aggregate: {agg}; {agg_why})"])


def grid_steps(commands: int, step: TopicSummary, rate: float) -> int:
    """How many grid steps at `rate` the span of `commands` of the step part covers."""
    return max(1, math.ceil(commands * rate / float(step.rate_hz))) if step.rate_hz else commands
