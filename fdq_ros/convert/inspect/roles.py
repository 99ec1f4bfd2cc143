"""Roles: which topics are the command (one part per actuator), which JointState is the robot's state,
which topic says the task succeeded; each choice with the reason the draft prints.

Kept apart from the other guesses because a real cell's bag fools a rule of rate alone: its driver
re-publishes /joint_states at 100 Hz (the fastest JointState is the state, not a command), the arm is
commanded with a TwistStamped (MoveIt Servo) and the gripper with an unstamped Float64 on a topic of
its own, and success is one Bool published once at the success step. So every rule here reads the
type first, then the name, then the timing, never one fixture's topic names.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from fdq_ros.convert.inspect.reading import (
    BOOL,
    COMMAND_TYPES,
    EMPTY,
    FLOAT64,
    FLOAT64_ARRAY,
    INTEGER_TYPES,
    JOINT_STATE,
    JOINT_TRAJECTORY,
    SCALAR_TYPES,
    TWIST,
    TWIST_STAMPED,
    InspectError,
    looks_like_signals,
)
from fdq_ros.convert.inspect.statistics import TopicSummary, nice_rate


def _words(*words: str) -> re.Pattern[str]:
    """Whole words of a topic name (split at anything but letters: `delta_twist_cmds` has cmd)."""
    return re.compile(r"(?:^|[^a-z])(" + "|".join(words) + r")s?(?=$|[^a-z])", re.IGNORECASE)


# a name that says "command" whatever the actuator; words that suggest one only with a command type
STRONG_COMMAND = _words("cmd", "command", "setpoint", "action", "servo", "delta", "target", "teleop")
WEAK_COMMAND = _words("twist", "gripper", "grip")
# what a measurement is called: vetoes a weak hint (/gripper/position is a reading, not a command)
STATE_NAME = _words("state", "status", "feedback", "measured", "actual", "odom", "sensor", "current",
                    "position", "pose", "width", "observation", "joint_state", "jointstate")
JOINT_STATES_NAME = re.compile(r"joint_?states?(?![a-z])", re.IGNORECASE)
GRIPPER_NAME = _words("gripper", "grip", "finger", "hand", "claw", "jaw", "suction", "vacuum")
SUCCESS_NAME = _words("done", "success", "successful", "succeeded", "succeed", "goal", "goal_reached",
                      "complete", "completed", "finished")
SUCCESS_STRICT = _words("success", "successful", "succeeded", "succeed", "goal_reached")
# an integer topic of a few codes (0 running, 1 succeeded, 2 failed, ...) named like this is a task state
TASK_STATE_NAME = _words("task_state", "task_status", "outcome", "result", "verdict")
EPISODE_NAME = re.compile(r"episode|trial|demo_index|rollout", re.IGNORECASE)
# the arm part's type preference: what a policy sends (a twist to MoveIt Servo, a named JointState)
# before what a servo or controller is sent downstream of it (trajectories, raw arrays)
_TYPE_RANK = {TWIST_STAMPED: 0, TWIST: 1, JOINT_STATE: 2, FLOAT64_ARRAY: 3, JOINT_TRAJECTORY: 4, FLOAT64: 5}
_SHORT = {t: t.rsplit("/", 1)[-1] for t in COMMAND_TYPES}


@dataclass
class PartGuess:
    """One command part the draft proposes: its name in the spec (arm, gripper), topic, and why."""

    name: str
    topic: str
    type: str
    actuator: str  # arm | gripper
    stamped: bool
    rate_hz: float | None
    why: str


@dataclass
class _Candidate:
    s: TopicSummary
    actuator: str
    strength: int  # 2: a command word in the name; 1: the type or a weak word says so
    reason: str

    @property
    def key(self) -> tuple[int, bool, int, float, str]:
        return (-self.strength, not self.s.periodic, _TYPE_RANK.get(self.s.type, 9), -(self.s.rate_hz or 0.0),
                self.s.topic)


def _match(pattern: re.Pattern[str], topic: str) -> str | None:
    m = pattern.search(topic)
    return m.group(1).lower() if m else None


def is_signal_joint_state(s: TopicSummary) -> bool:
    """A JointState used as a vector of named signals (the sim's /fdq/task_state)."""
    names = s.content.get("names") or []
    return s.type == JOINT_STATE and bool(names) and looks_like_signals(names)


def _candidate(s: TopicSummary) -> _Candidate | None:
    """`s` as a command part, if its type can be one and its type and name say it is."""
    if s.type not in COMMAND_TYPES or is_signal_joint_state(s):
        return None
    strong, weak, state = (_match(p, s.topic) for p in (STRONG_COMMAND, WEAK_COMMAND, STATE_NAME))
    actuator = "gripper" if _match(GRIPPER_NAME, s.topic) else "arm"
    if s.type == JOINT_STATE:
        if strong is None or JOINT_STATES_NAME.search(s.topic):
            return None  # a driver's joint state (or a JointState named like nothing): observed
        return _Candidate(s, actuator, 2, f"a JointState named like a command ({strong})")
    if strong is not None:
        return _Candidate(s, actuator, 2, f"{_SHORT[s.type]} named like a command ({strong})")
    if state is not None:
        return None
    if weak is not None:
        return _Candidate(s, actuator, 1, f"{_SHORT[s.type]} named like a command ({weak})")
    if s.type in (TWIST, TWIST_STAMPED, JOINT_TRAJECTORY):
        return _Candidate(s, actuator, 1, f"{_SHORT[s.type]}: a command type (its name says nothing more)")
    return None  # a Float64 / Float64MultiArray named like nothing: any number, not a command


def command_candidates(totals: dict[str, TopicSummary]) -> list[TopicSummary]:
    """Topics that could be a command part, most plausible first (the type, then the name, then the
    rate decide; a driver's JointState never is one)."""
    cands = [c for c in (_candidate(s) for s in totals.values()) if c is not None]
    return [c.s for c in sorted(cands, key=lambda c: c.key)]


def _rate_text(s: TopicSummary) -> str:
    if s.periodic and s.rate_hz:
        return f"{nice_rate(s.rate_hz):g} Hz"
    return f"irregular, {s.count} messages (published on change)"


def guess_parts(totals: dict[str, TopicSummary]) -> tuple[list[PartGuess], list[str]]:
    """The command parts: the likeliest arm candidate with a rate (the step part: the control rate),
    then the likeliest gripper candidate on another topic; and a note per candidate left out."""
    cands = sorted((c for c in (_candidate(s) for s in totals.values()) if c is not None), key=lambda c: c.key)
    arms = [c for c in cands if c.actuator == "arm" and c.s.rate_hz and c.s.count > 1]
    grippers = [c for c in cands if c.actuator == "gripper"]
    chosen: list[tuple[_Candidate, str]] = []
    if arms:
        chosen.append((arms[0], "the arm part, the step part (its rate is the control rate)"))
    if grippers and (chosen or grippers[0].s.rate_hz):
        role = "a second part (a distinct actuator)" if chosen else "the step part (its rate is the control rate)"
        chosen.append((grippers[0], f"the gripper part, {role}"))
    if len(chosen) == 1:
        chosen[0] = (chosen[0][0], "the command (one topic; its rate is the control rate)")
    parts = []
    for c, role in chosen:
        stamp = "" if c.s.stamped else "; no header stamp: placed at its receive time"
        parts.append(PartGuess(c.actuator, c.s.topic, c.s.type, c.actuator, c.s.stamped, c.s.rate_hz,
                               f"GUESS: {role}: {c.reason}, {_rate_text(c.s)}{stamp}"))
    taken = {p.topic for p in parts}
    notes = [f"{c.s.topic} ({c.s.type}, {_rate_text(c.s)}) also looks like {'an' if c.actuator == 'arm' else 'a'} "
             f"{c.actuator} command ({c.reason}) "
             f"but is not used: one {c.actuator} part -> name the parts with --command (repeatable, in order)"
             for c in cands if c.s.topic not in taken]
    return parts, notes


def given_parts(totals: dict[str, TopicSummary], topics: Sequence[str]) -> list[PartGuess]:
    """The parts named with --command, in the order given (the first is the step part); raises
    InspectError for a topic that is not in the bags or cannot be a command."""
    parts: list[PartGuess] = []
    for i, topic in enumerate(topics):
        s = totals.get(topic)
        if s is None:
            raise InspectError(f"--command {topic}: no such topic in the bag(s); topics: "
                               f"{', '.join(totals)} -> pick one of them")
        if s.type not in COMMAND_TYPES:
            raise InspectError(f"--command {topic}: {s.type} is not a command type a task spec reads -> pick a "
                               f"topic of type {', '.join(_SHORT[t] for t in COMMAND_TYPES)}")
        if topic in [p.topic for p in parts]:
            raise InspectError(f"--command {topic}: given twice -> name each command topic once")
        if i == 0 and not s.rate_hz:
            raise InspectError(f"--command {topic}: no rate can be measured ({s.count} message(s)) -> give first "
                               "the topic that carries the commands at the control rate (the step part)")
        actuator = "gripper" if _match(GRIPPER_NAME, topic) else "arm"
        name = actuator
        while name in {p.name for p in parts}:
            name = f"{actuator}{sum(p.actuator == actuator for p in parts) + 1}"
        role = "the step part (its rate is the control rate)" if i == 0 else f"part {i + 1}"
        stamp = "" if s.stamped else "; no header stamp: placed at its receive time"
        parts.append(PartGuess(name, topic, s.type, actuator, s.stamped, s.rate_hz,
                               f"given with --command: {role}, {_rate_text(s)}{stamp}"))
    return parts


def state_roles(totals: dict[str, TopicSummary], parts: Sequence[PartGuess]) -> dict[str, str]:
    """Per JointState that is not a command part nor named signals: why it is taken as state."""
    taken = {p.topic for p in parts}
    states = [s for s in totals.values() if s.type == JOINT_STATE and s.topic not in taken
              and not is_signal_joint_state(s)]
    fastest = max(states, key=lambda s: s.rate_hz or 0.0, default=None)
    out = {}
    for s in states:
        names = s.content.get("names") or []
        what = f"{len(names)} named joints" if names else "no joint names"
        if JOINT_STATES_NAME.search(s.topic):
            why = f"named like a driver's joint state (joint_states), {what}"
        elif _candidate(s) is not None:
            why = f"named like a command, but not used as one ({what})"
        else:
            why = f"no command-like name, {what}"
        if fastest is s and len(states) > 1:
            why += ", the fastest JointState"
        rate = _rate_text(s)
        out[s.topic] = f"GUESS: the robot's state, not a command: {why}, {rate}"
    return out


def set_count(s: TopicSummary) -> int:
    """How many times a success flag is set: its rising edges for a stream (published at every step,
    set for a while), each set message for events (once per episode, never reset in between: four
    True messages are four successes, one rising edge), each message of an Empty."""
    values = s.content.get("values") or {}
    v = values.get("data") or next((x for k, x in values.items() if k.lower() == "success"), None)
    if s.type == EMPTY or not v:
        return s.count
    return int(v.get("rises") or 0) if s.periodic else int(v.get("nonzero") or 0)


def _success_fit(s: TopicSummary, episodes: int) -> tuple[bool, str]:
    """Whether `s` is published like a success flag: about once per episode (at the success step), or
    at every step with a rare set value; and what was seen."""
    v = (s.content.get("values") or {}).get("data") or {}
    rises = s.count if s.type == EMPTY else int(v.get("rises") or 0)
    seen = f"{s.count} message(s) for {episodes} episode(s), set {set_count(s)} time(s)"
    if not s.periodic and s.count <= 1.5 * episodes + 1:
        return True, f"{seen}: about once per episode (at the success step)"
    nonzero = s.count if s.type == EMPTY else int(v.get("nonzero") or 0)
    if s.periodic and nonzero <= 0.2 * s.count and rises <= episodes + 1:
        return True, f"{seen}: published at every step, rarely set"
    return False, f"{seen}: not the timing of a success flag (once per episode, or a rare set value)"


def _task_state_code(s: TopicSummary) -> float | None:
    """For an integer topic of 3-5 codes named like a task state: the GUESS of its success code (the
    smallest above 0, as in 0 running / 1 succeeded / 2 failed); None for anything else."""
    distinct = ((s.content.get("values") or {}).get("data") or {}).get("distinct")
    if s.type not in INTEGER_TYPES or distinct is None or not 2 < len(distinct) <= 5:
        return None
    if _match(TASK_STATE_NAME, s.topic) is None and _match(SUCCESS_NAME, s.topic) is None:
        return None
    above = [x for x in distinct if x > 0]
    return min(above) if above else None


def guess_success(totals: dict[str, TopicSummary], episodes: int) -> tuple[str | None, str, str, float | None]:
    """The success topic among the unstamped std_msgs flags (Bool, Empty, integers; floats last; an
    enumerated task state after them): (topic, why, a note where its timing or type does not fit, the
    task state's success code or None), or (None, '', '', None)."""
    found: list[tuple[tuple[bool, int, str], TopicSummary, str, bool, str, float | None]] = []
    for s in totals.values():
        if s.type not in SCALAR_TYPES and s.type != EMPTY:
            continue
        code = _task_state_code(s)
        if code is not None:
            values = ((s.content.get("values") or {}).get("data") or {}).get("distinct") or []
            found.append(((False, 4, s.topic), s, "task state", True,
                          f"{s.count} message(s), values {', '.join(f'{x:g}' for x in values)}", code))
            continue
        word = _match(SUCCESS_NAME, s.topic)
        if word is None or (EPISODE_NAME.search(s.topic) and not _match(SUCCESS_STRICT, s.topic)):
            continue  # an episode_done marks an episode's end, not its success
        distinct = ((s.content.get("values") or {}).get("data") or {}).get("distinct")
        if s.type != BOOL and s.type != EMPTY and (distinct is None or len(distinct) > 2):
            continue  # more than two values: a counter or an index, not a flag
        fits, seen = _success_fit(s, episodes)
        rank = 0 if s.type == BOOL else 1 if s.type in INTEGER_TYPES else 2 if s.type == EMPTY else 3
        found.append(((not fits, rank, s.topic), s, word, fits, seen, None))
    if not found:
        return None, "", "", None
    _key, s, word, fits, seen, code = min(found, key=lambda f: f[0])
    why = f"GUESS: {s.type} named like a success signal ({word}); {seen}"
    if code is not None:
        note = (f"{s.topic}: an enumerated task state: success is value {code:g} (GUESS: the smallest code above 0, "
                "as in 0 running / 1 succeeded / 2 failed) -> set success.value to the code that means success")
    elif not fits:
        note = f"{s.topic}: {seen}: check it is the success signal"
    elif s.type not in INTEGER_TYPES | {BOOL, EMPTY}:
        note = f"{s.topic}: a {s.type} as the success flag: any value above 0.5 counts as success"
    else:
        note = ""
    return s.topic, why, note, code
