"""The draft's command: one part per command topic, each with its fields, axis names and bounds.

Kept apart from the rest of the draft because this is where a topic's type becomes the spec's field
paths (a TwistStamped's six `twist.*` axes, a Float64's `data`, a JointState's or JointTrajectory's
named positions) and where the range seen becomes bounds. One part is written in the one-topic
mapping form (its fingerprint as before); several in the list form, the step part first.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fdq_ros.convert.inspect.dump import Comment, Entry, Node, Quoted
from fdq_ros.convert.inspect.reading import (
    FLOAT64,
    FLOAT64_ARRAY,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    TWIST,
    TWIST_STAMPED,
)
from fdq_ros.convert.inspect.roles import PartGuess
from fdq_ros.convert.inspect.statistics import TopicSummary
from fdq_ros.spec.message_defs import VELOCITY_TYPES

if TYPE_CHECKING:
    from fdq_ros.convert.inspect.summary import BagSummary

Bound = float | list[float]  # a command bound: one for every axis, or per axis
_TWIST_AXES = [f"{part}_{axis}" for part in ("linear", "angular") for axis in "xyz"]


@dataclass
class PartFields:
    """What the draft reads of one command topic: field paths, the name array's expected entries
    (types that carry one), axis names (the others), and the range seen per field."""

    fields: list[str]
    names: list[str] | None
    axes: list[str] | None
    lo: list[float] | None
    hi: list[float] | None


def part_fields(s: TopicSummary, part: str) -> PartFields:
    """The fields of a command topic of a supported type (roles.COMMAND_TYPES), by FORMAT's rules."""
    c = s.content
    lo, hi = c.get("min"), c.get("max")
    if s.type in (TWIST, TWIST_STAMPED):
        prefix = "twist." if s.type == TWIST_STAMPED else ""
        fields = [f"{prefix}{p}.{a}" for p in ("linear", "angular") for a in "xyz"]
        return PartFields(fields, None, list(_TWIST_AXES), lo, hi)
    if s.type == FLOAT64:
        return PartFields(["data"], None, [part], lo, hi)
    names = c.get("names") or []
    if s.type == FLOAT64_ARRAY:
        n = int(c.get("length") or 0)
        return PartFields([f"data[{i}]" for i in range(n)], None, [f"{part}[{i}]" for i in range(n)], lo, hi)
    if s.type == JOINT_TRAJECTORY:
        n = int(c.get("length") or 0)
        return PartFields([f"points[0].positions[{i}]" for i in range(n)],
                          names if len(names) == n and n else None, None, lo, hi)
    if s.type != JOINT_STATE:
        raise ValueError(f"{s.type} is not a command type")  # roles never makes a part of one
    key = "position" if c.get("position") else "velocity" if c.get("velocity") else "effort"
    n = int(c.get(key, 0))
    return PartFields([f"{key}[{i}]" for i in range(n)], names if len(names) == n and n else None, None, lo, hi)


def frame_entries(s: TopicSummary, command: bool = False) -> list[Node]:
    """`frame_id` of a stamped topic's block, from the header.frame_id its messages carry: the one frame
    seen (GUESS), a NOTE where they use several; a TwistStamped command sent with an empty one gets a
    commented-out example (moveit_servo rejects a command without a frame)."""
    frames = s.content.get("frames")
    if not frames:
        return []  # unstamped: no frame to check or set
    if len(frames) > 1:
        seen = ", ".join(repr(f) for f in frames[:5]) + (", ..." if len(frames) > 5 else "")
        return [Comment(f"NOTE: {s.topic} uses {len(frames)} frames ({seen}): no frame_id drafted; with frame_id "
                        "only messages in that frame are read" if not command else
                        f"NOTE: {s.topic}'s commands use {len(frames)} frames ({seen}): give the one the policy "
                        "should send in frame_id")]
    if frames[0]:
        why = ("GUESS: the one header.frame_id its commands carry; every command sent is in it" if command else
               "GUESS: the one header.frame_id seen; a message in another frame is unusable (counted)")
        return [Entry("frame_id", Quoted(frames[0]), why)]
    if command and s.type == TWIST_STAMPED:  # a servo command: give the frame it must be sent in
        return [Entry("frame_id", Quoted("base_link"), "its commands carry an empty header.frame_id, which "
                      "moveit_servo rejects: name the frame they are in", commented_out=True)]
    return []


def round_up(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k at or above `x` (> 0)."""
    e = math.floor(math.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10.0**e >= x * (1 - 1e-9):
            return float(f"{m * 10.0**e:.6g}")
    return float(f"{10.0 ** (e + 1):.6g}")  # pragma: no cover - 10 x 10^e always qualifies


def bounds(lo: list[float] | None, hi: list[float] | None, n: int) -> tuple[Bound, Bound, str]:
    """low, high and what was done: [-1, 1] where every value seen lies in it (a normalised command);
    else per axis the largest |value| seen rounded up to 1, 2, 2.5 or 5 x 10^k, symmetric, or from 0
    for an axis never negative; an axis never moved gets [-1, 1]."""
    if lo is None or hi is None or len(lo) != n or not n:
        return -1.0, 1.0, "GUESS: no range seen; set the real bounds"
    seen = f"min {min(lo):.3g}, max {max(hi):.3g}"
    if min(lo) >= -1.0 and max(hi) <= 1.0:
        return -1.0, 1.0, f"GUESS: every value seen lies in [-1, 1] ({seen}): a normalised command"
    low, high = [], []
    for a, b in zip(lo, hi, strict=True):
        m = max(abs(a), abs(b))
        top = round_up(m) if m > 0 else 1.0
        low.append(0.0 if a >= 0.0 and m > 0 else -top)
        high.append(top)
    return low, high, (f"GUESS: per axis the largest |value| seen ({seen}) rounded up to 1, 2, 2.5 or 5 x 10^k, "
                       "symmetric (from 0 where never negative): set the real limits")


def moves_at_rest_zero(msgtype: str, topic: str, fields: Sequence[str], normalised: bool) -> bool:
    """Whether a command's zero means "stand still": a twist, joint velocities, a topic named as a
    velocity, delta or servo command, or a normalised command in [-1, 1] (an OSC controller's deltas)
    that is no gripper's. Else it is a position target (a gripper's 0 is open or closed), whose zero is
    a real pose."""
    if msgtype in VELOCITY_TYPES or any(f.startswith("velocity") for f in fields):
        return True
    if re.search(r"vel|twist|delta|servo|speed", topic, re.IGNORECASE):
        return True
    return normalised and not re.search(r"grip|finger|hand|claw", topic, re.IGNORECASE)


def _block(summary: BagSummary, p: PartGuess, legacy: bool) -> list[Node]:
    """One part's entries: name (list form), topic, type, fields, names / axes, bounds, safe command."""
    s = summary.totals[p.topic]
    f = part_fields(s, p.name)
    low, high, why = bounds(f.lo, f.hi, len(f.fields))
    lows = low if isinstance(low, list) else [low] * len(f.fields)
    highs = high if isinstance(high, list) else [high] * len(f.fields)
    safe = [0.0 if a <= 0.0 <= b else round((a + b) / 2, 4) for a, b in zip(lows, highs, strict=True)]
    moves = moves_at_rest_zero(p.type, p.topic, f.fields, normalised=min(lows) >= -1.0 and max(highs) <= 1.0)
    block: list[Node] = [] if legacy else [Entry("name", p.name, p.why)]
    block += [Entry("topic", p.topic), Entry("type", p.type), Entry("fields", f.fields)]
    if f.names:
        block.append(Entry("names", f.names, "the message's name array, checked at every message"))
    if f.axes:
        block.append(Entry("axes", f.axes, "the axes' names in the dataset (action_names)"))
    block += frame_entries(s, command=True)
    if s.content.get("inconsistent"):
        why += f"; NOTE: {s.content['inconsistent']} messages differ from the first in names or length"
    block += [Entry("low", low, why), Entry("high", high)]
    if moves:
        block.append(Entry("safe_command", safe, "GUESS: a velocity / delta command's stop: what the robot may "
                                                 "always execute"))
    else:  # a position target: 0 is a pose to drive to, not a stop
        block.append(Comment("NOTE: no safe_command: a position target, which the policy node holds (repeats its last "
                             "command) when it cannot trust its input; give the robot's safe pose here if it has one"))
    g = summary.guess
    if g.aggregate and g.parts and p.topic == g.parts[0].topic:
        block.append(Entry("aggregate", g.aggregate, f"GUESS: the step's action is the {g.aggregate} of the commands "
                                                     "in its period (step_source: grid); sum for deltas"))
    return block


def command_entry(summary: BagSummary, parts: Sequence[PartGuess]) -> Entry:
    """`command:` the one-topic mapping for one part, else the list of parts (the step part first)."""
    if len(parts) == 1:
        p = parts[0]
        rate = summary.totals[p.topic].rate_hz
        return Entry("command", comment=f"{p.why}" + (f"; {rate:.2f} Hz" if rate else ""),
                     block=_block(summary, p, legacy=True))
    items: list[Node] = [Entry(None, block=_block(summary, p, legacy=False)) for p in parts]
    return Entry("command", comment=f"{len(parts)} parts, the action is their fields in this order: "
                                    f"{' + '.join(p.name for p in parts)}", block=items)
