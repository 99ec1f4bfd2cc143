"""fdq-inspect: the first look at a new bag, and a draft task spec to start from.

    fdq-inspect BAG... [--spec-out draft.yaml] [--command TOPIC]... [--max-stamp-skew S] [--json summary.json]

Before a bag can be converted someone has to write its task spec, and for that they need to know
what is in it: which topics, at what rate, stamped or not, how late they arrive, where they have
holes. This package reads every message of every topic once (rosbags only, no rclpy: it imports with
rclpy blocked like the rest of fdq_ros.convert) and reports, per topic: type, message count, rate
(median period, and the jitter of the periods around it), whether it has a header stamp, the
stamp-to-receive-time offset (the latency: median and p95), lying stamps (messages whose offset is
further than --max-stamp-skew, default 0.25 s, from the topic's typical latency; not judged where
stamps and receive times are on different clocks, said once), gaps (the largest, the count of those
longer than 3x the median period, and the messages missing in shorter holes; a hole across an
episode start is the episode's end, not a drop), start and end; per bag its duration and message
count; for several bags the same per bag plus totals. TFMessage topics (/tf, /tf_static) also give
their edges (parent -> child frame, count, and for the dynamic ones rate, jitter, latency and gaps
of the per-transform header stamps), printed as the tree.

`--spec-out` writes a draft task spec (docs/task_spec.md) that `load_task_spec` accepts. Roles are
read by type, name and timing (roles), never by rate alone: the command is one part per actuator
(an arm topic of a command type and name, the step part whose rate is the control rate; a gripper
command on its own topic, stamped or not, as a second part), or the `--command` topics in the order
given; a driver's JointState (named like joint_states, or with no command-like name) is state; the
success signal is a std_msgs Bool / integer flag named like done, success, goal or complete,
published about once per episode or at every step with a rare set value. Observation features for
JointState (position, velocity), PoseStamped (position, orientation) and Vector3Stamped topics,
and per observation topic, where the default tolerance would drop steps, an `alignment.topics`
entry from what was measured: `max_age_s` covering its period, jitter (its own and the
command's) and drop holes, `delay_s` its p95 stamp-to-receive latency when that is over LATE_MS;
an unstamped command part, or one whose header stamps are all zero (the step part included), gets
`stamp: log` (and, besides the step part, a `max_age_s` covering its period); a step part more than
1.5x faster than every observation stream makes the draft step on the fastest observation's grid
(`step_source: grid`, `aggregate: mean`). Reward / success / episode signals: stamped JointState
entries by name, or std_msgs scalars without header (placed by receive time, with a negative
`delay_s` when a flag published at every tick is logged just after the tick it reports, none for an
event such as a once-per-episode success; an episode index published once per episode `held`); without an episode topic
`episode: {source: bag}`. A frame that moves on /tf and is a leaf of the tf tree gets tf features
(position, quaternion) in its tree's root, with an `alignment.topics./tf` entry by the same rule as
the observation topics (measured on the chain's /tf stamps); where an end-effector-like and an
object-like position block are both drafted, a commented-out `difference` of the two is offered.
YAML comments mark every guess and why (each command part, the state, the success topic) and what
it could not decide; without a success-like topic the success signal is a placeholder topic the
converter refuses. It is a draft: read it, fix it, then convert.

Library: `inspect_bags(paths) -> BagSummary` (`.format()`, `.to_dict()`, `.draft_spec()`).

One module per step, each importing (at run time) only the ones before it: reading (bags -> one
record per topic), statistics (records -> per-topic summaries, the tf tree), roles (which topic is
a command part, the state, the success flag), timing, steps (the control rate and step source) and
guesses (what the draft chooses), dump (a
draft as data -> YAML text), commands (the draft's command parts), notes, table (the printed
summary), draft (the draft task spec as data), summary (`BagSummary`, `inspect_bags`) and cli
(`InspectConfig`, `main`).
"""

from fdq_ros.convert.inspect.cli import InspectConfig, build_parser, main
from fdq_ros.convert.inspect.draft import PLACEHOLDER_TOPIC, draft_nodes, draft_spec
from fdq_ros.convert.inspect.guesses import DEFAULT_HORIZON, Guess, TfChainGuess, command_candidates
from fdq_ros.convert.inspect.reading import InspectError
from fdq_ros.convert.inspect.roles import PartGuess
from fdq_ros.convert.inspect.statistics import (
    GAP_FACTOR,
    MAX_STAMP_SKEW_S,
    MISSED_FACTOR,
    OTHER_CLOCK_S,
    BagStats,
    TfEdge,
    TfTree,
    TopicSummary,
)
from fdq_ros.convert.inspect.summary import BagSummary, inspect_bags
from fdq_ros.convert.inspect.table import format_summary
from fdq_ros.convert.inspect.timing import LATE_MS, TimingGuess

__all__ = [
    "DEFAULT_HORIZON", "GAP_FACTOR", "LATE_MS", "MAX_STAMP_SKEW_S", "MISSED_FACTOR", "OTHER_CLOCK_S",
    "PLACEHOLDER_TOPIC", "BagStats", "BagSummary", "Guess", "InspectConfig", "InspectError", "PartGuess",
    "TfChainGuess", "TfEdge", "TfTree",
    "TimingGuess", "TopicSummary", "build_parser", "command_candidates", "draft_nodes", "draft_spec",
    "format_summary", "inspect_bags", "main",
]
