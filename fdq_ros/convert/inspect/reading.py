"""Reading: every message of a bag, streamed once into one small record per topic.

Kept apart so that the only code that touches the bag reader is here: what the statistics, the
guesses and the draft need of a topic is gathered while its messages stream past (receive times and
header stamps as packed arrays, JointState names and ranges, scalar signals' values, tf edges), and
no message is held after it has been counted.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from typing import Any

import numpy as np

from fdq_core.errors import FdqError
from fdq_ros.convert.reader import BagReader, BagReadError, mcap_magic_problem
from fdq_ros.convert.sources import BagInput
from fdq_ros.spec.task_spec import TF_TYPE

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TWIST = "geometry_msgs/msg/Twist"
FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
BOOL = "std_msgs/msg/Bool"
EMPTY = "std_msgs/msg/Empty"
TF_MESSAGE = TF_TYPE
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"  # one tf edge's transforms (per-transform headers)
SCALAR_TYPES = {f"std_msgs/msg/{n}" for n in (
    "Bool", "Byte", "Char", "Float32", "Float64", "Int8", "Int16", "Int32", "Int64",
    "UInt8", "UInt16", "UInt32", "UInt64")}
INTEGER_TYPES = {f"std_msgs/msg/{n}" for n in (
    "Byte", "Char", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64")}
# the types a command part can be (FORMAT of the task spec's command), and how many values each
# message of them carries is read by `_command_vector`
COMMAND_TYPES = (TWIST_STAMPED, TWIST, FLOAT64, FLOAT64_ARRAY, JOINT_STATE, JOINT_TRAJECTORY)
SIGNAL_NAMES = ("reward", "success", "episode", "step", "terminated", "truncated", "done")


class InspectError(FdqError):
    """Bad input or an impossible request; the message names the path and what to do."""


class TopicRecord:
    """Everything kept about one topic of one bag while its messages stream past."""

    def __init__(self, msgtype: str) -> None:
        self.msgtype = msgtype
        self.logs = array("q")  # receive times, ns (8 bytes a message, not a Python int's 36)
        self.stamps = array("q")  # header stamps (stamped topics only)
        self.stamped: bool | None = None  # decided by the first message
        self.zero_stamps = 0
        self.undecodable = 0
        # content (what the draft spec needs)
        self.names: list[str] | None = None  # JointState name / JointTrajectory joint_names (first message)
        self.lengths: tuple[int, int, int] | None = None  # JointState: position/velocity/effort
        self.inconsistent = 0  # messages whose names/lengths differ from the first
        # per-index min/max of the values a command of this type carries (JointState: its main array;
        # Twist: linear then angular; Float64MultiArray: data; JointTrajectory: points[0].positions)
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.frame_id: str | None = None  # the first message's header.frame_id (None: empty)
        self.frames: set[str] = set()  # every header.frame_id seen ("" too): the draft's `frame_id`
        self._frame: Any = None  # the last frame_id seen: a set insert only where it changes
        self.values: dict[str, ValueStats] = {}  # scalar signals: key -> value stats
        self._main = 0  # JointState: which array the range is taken of (position, velocity, effort)
        self._signals: list[ValueStats] | None = None  # JointState of named signals: one per entry
        # TFMessage: one record per (parent, child) edge, fed each transform (its header stamps)
        self.edges: dict[tuple[str, str], TopicRecord] = {}

    def add(self, log: int, msg: Any) -> None:
        self.logs.append(log)
        header = getattr(msg, "header", None)
        if self.stamped is None:
            self.stamped = header is not None and hasattr(header, "stamp")
            if self.stamped:
                self.frame_id = str(getattr(header, "frame_id", "")) or None
        if self.stamped and header is not None:
            frame = header.frame_id
            if frame != self._frame:
                self.frames.add(str(frame))
                self._frame = frame
            st = header.stamp
            stamp = st.sec * 1_000_000_000 + st.nanosec
            self.stamps.append(stamp)
            if stamp == 0:
                self.zero_stamps += 1
        if self.msgtype == JOINT_STATE:
            self._joint_state(log, msg)
        elif self.msgtype == TF_MESSAGE:
            for tr in msg.transforms:
                edge = (str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/"))
                record = self.edges.get(edge)
                if record is None:
                    record = self.edges[edge] = TopicRecord(TRANSFORM_STAMPED)
                record.add(log, tr)
        elif self.msgtype in SCALAR_TYPES:
            self.values.setdefault("data", ValueStats()).add(log, float(msg.data))
        if self.msgtype in COMMAND_TYPES and self.msgtype != JOINT_STATE:
            self._command(msg)

    def _command(self, msg: Any) -> None:
        """The range of a command-capable message's values (its names, for a JointTrajectory)."""
        if self.msgtype == JOINT_TRAJECTORY:
            names = [str(n) for n in msg.joint_names]
            if self.names is None:
                self.names = names
            if len(msg.points) != 1 or names != self.names:
                self.inconsistent += 1  # the draft reads points[0]: one point per message
        values = _command_vector(self.msgtype, msg)
        if values is None:
            return
        if self.lo is not None and len(values) != len(self.lo):
            self.inconsistent += 1
            return
        self._range(values)

    def _range(self, values: Sequence[float] | np.ndarray) -> None:
        if self.lo is None or self.hi is None:
            self.lo = np.array(values, dtype=np.float64)
            self.hi = self.lo.copy()
        else:
            np.minimum(self.lo, values, out=self.lo)
            np.maximum(self.hi, values, out=self.hi)

    def _joint_state(self, log: int, msg: Any) -> None:
        position, velocity, effort = msg.position, msg.velocity, msg.effort
        lengths = (len(position), len(velocity), len(effort))
        if self.lengths is None or self.names is None:
            self.names, self.lengths = [str(n) for n in msg.name], lengths
            self._main = 0 if lengths[0] else 1 if lengths[1] else 2
            if looks_like_signals(self.names) and lengths[0] == len(self.names):
                self._signals = [self.values.setdefault(n, ValueStats()) for n in self.names]
        elif lengths != self.lengths or len(msg.name) != len(self.names):
            self.inconsistent += 1
            return
        arr = (position, velocity, effort)[self._main]
        self._range(arr)
        if self._signals is not None:
            for stats, x in zip(self._signals, np.asarray(arr, dtype=np.float64).tolist(), strict=True):
                stats.add(log, x)


def _command_vector(msgtype: str, msg: Any) -> list[float] | None:
    """The values a command of `msgtype` carries, in the draft's field order (None: none to read)."""
    if msgtype in (TWIST, TWIST_STAMPED):
        t = msg.twist if msgtype == TWIST_STAMPED else msg
        return [float(v) for v in (t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z)]
    if msgtype == FLOAT64:
        return [float(msg.data)]
    if msgtype == FLOAT64_ARRAY:
        return [float(v) for v in msg.data]
    if msgtype == JOINT_TRAJECTORY:
        return [float(v) for v in msg.points[0].positions] if msg.points else None
    return None


class ValueStats:
    """A scalar signal's values: range, non-zero count, rising edges, and where it changes."""

    def __init__(self) -> None:
        self.count = 0
        self.lo = math.inf
        self.hi = -math.inf
        self.nonzero = 0
        self.rises = 0  # zero -> non-zero (a success flag's episodes)
        self.last: float | None = None
        self.changes: list[tuple[int, float]] = []  # (log time, new value), the first included
        self.distinct: set[float] = set()

    def add(self, log: int, x: float) -> None:
        self.count += 1
        self.lo, self.hi = min(self.lo, x), max(self.hi, x)
        if x:
            self.nonzero += 1
            if not self.last:
                self.rises += 1
        if x != self.last:
            self.changes.append((log, x))
        if len(self.distinct) <= 20:
            self.distinct.add(x)
        self.last = x

    def to_dict(self) -> dict[str, Any]:
        return {
            "min": self.lo, "max": self.hi, "nonzero": self.nonzero, "rises": self.rises,
            "changes": len(self.changes),
            "distinct": sorted(self.distinct) if len(self.distinct) <= 20 else None,
        }


def looks_like_signals(names: Sequence[str]) -> bool:
    """A JointState used as a named scalar vector (like the sim's /fdq/task_state)."""
    return any(n.lower() in SIGNAL_NAMES for n in names)


def with_hint(message: str) -> str:
    """A bad path's message, with what to give instead where it does not say so already."""
    if "expected" in message or "->" in message:
        return message
    return f"{message} -> give a rosbag2 directory, a .mcap or .db3 file, or a folder holding bags"


def check_mcap_magic(bag: BagInput) -> None:
    """Raise InspectError for an MCAP bag that is no MCAP file at all (the converter's rule)."""
    problem = mcap_magic_problem(bag)
    if problem is not None:
        raise InspectError(problem)


def read_bag(bag: BagInput, salvage: bool) -> tuple[dict[str, TopicRecord], list[str]]:
    """One record per topic that has a message (by topic name), and the bag's integrity problems;
    raises InspectError for a bag that cannot be read or holds nothing."""
    check_mcap_magic(bag)
    try:
        with BagReader(bag, salvage=salvage) as reader:
            if not reader.topics or all(c.expected == 0 for c in reader.counts.values()):
                raise InspectError(f"{bag.label}: the bag is empty (no messages) -> record some data, "
                                   "or leave this bag out")
            records = {t: TopicRecord(ty) for t, ty in sorted(reader.topics.items())}
            for topic, log, msg in reader.messages(list(reader.topics)):
                records[topic].add(log, msg)
            problems = reader.integrity_problems(list(reader.topics))
            for topic, counts in reader.counts.items():
                records[topic].undecodable = counts.undecodable
    except BagReadError as err:
        raise InspectError(str(err)) from None
    if problems and not salvage:  # the converter's rule: a draft from part of a bag, unsaid, misleads
        raise InspectError(f"{bag.label}: the bag is corrupted, messages are missing: {'; '.join(problems)} "
                           "-> rerun with --salvage to inspect what is readable")
    records = {t: r for t, r in records.items() if r.logs}
    if not records:
        raise InspectError(f"{bag.label}: no message could be read -> the bag is empty or damaged; "
                           "try --salvage, or leave this bag out")
    return records, problems
