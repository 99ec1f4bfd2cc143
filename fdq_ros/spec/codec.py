"""The one place that converts numpy <-> ROS 2 messages, by the task spec's field paths.

Why one module: the recorder, the converter and the policy node must read a message into the
same feature vector, in the same order; if each had its own code they would drift apart.

Extraction works on rclpy message objects AND on rosbags-deserialised ones (same attribute
names; sequences are numpy arrays there, lists/array.array in rclpy). Building messages needs
rclpy's generated classes, imported lazily so that extraction works without a ROS install.

Main API:
    compile_field_path(path)            -> callable(msg) -> float
    FieldExtractor(fields, names)       -> callable(msg) -> np.ndarray
    extract_signal(msg, signal)         -> float (reward / success / episode ...)
    command_to_array(msg, spec)         -> np.ndarray, raises InvalidCommand
    validate_command(values, spec)      -> (clipped array, problem or None)
    make_command(spec, action, stamp_ns), make_signals_message(spec, topic, values, stamp_ns)
    command_messages(spec, action, stamp_ns) -> [(part, message)]: one per command part
    CommandBuilder(part)(action, stamp_ns)  -> make_command's message, built fast
    CommandReader(part)(msg)                 -> a part's axes from its message
    make_pose_stamped / make_vector3_stamped / make_joint_state / make_clock / build_message
    stamp_to_ns(stamp), ns_to_stamp(ns), header_stamp_ns(msg)

Messages -> the observation vector is fdq_ros.spec.observation's (with fdq_ros.spec.extractor's
per-topic readers), built on this module's field paths.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from fdq_core.errors import FdqError
from fdq_ros.spec.messages import (
    Floats,
    _set_header,
    _set_stamp,
    make_clock,
    make_joint_state,
    make_pose_stamped,
    make_vector3_stamped,
)
from fdq_ros.spec.names import (
    MessageFieldError,
    NameLookup,
    name_array,
    named_index_checks,
    with_index,
)
from fdq_ros.spec.task_spec import (
    CommandPart,
    CommandSpec,
    FeatureSpec,
    SignalSpec,
    TaskSpec,
    parse_field_path,
)

__all__ = [
    "CommandBuilder",
    "MessageFieldError",
    "FieldExtractor",
    "NameLookup",
    "InvalidCommand",
    "build_message",
    "command_messages",
    "command_part",
    "command_to_array",
    "compile_field_path",
    "extract_signal",
    "header_stamp_ns",
    "make_clock",
    "make_command",
    "make_joint_state",
    "make_pose_stamped",
    "make_signals_message",
    "make_vector3_stamped",
    "message_class",
    "ns_to_stamp",
    "stamp_to_ns",
    "validate_command",
]




class InvalidCommand(FdqError, ValueError):
    """A command message that cannot be executed (wrong length, NaN/inf)."""


# --------------------------------------------------------------------------------------------
# Time
# --------------------------------------------------------------------------------------------


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (rclpy or rosbags) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(msg: Any) -> int:
    """A message's header.stamp in nanoseconds."""
    return stamp_to_ns(msg.header.stamp)


def ns_to_stamp(ns: int) -> Any:
    """Integer nanoseconds -> rclpy builtin_interfaces.msg.Time."""
    from builtin_interfaces.msg import Time

    ns = int(ns)
    if ns < 0:
        raise ValueError(f"negative time stamp {ns} ns")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# --------------------------------------------------------------------------------------------
# Extraction (rclpy or rosbags message objects)
# --------------------------------------------------------------------------------------------


def compile_field_path(path: str) -> Callable[[Any], float]:
    """A fast getter for one numeric field path, e.g. `pose.position.x` or `position[7]`."""
    steps = parse_field_path(path)

    def get(msg: Any) -> float:
        obj = msg
        for name, index in steps:
            try:
                obj = getattr(obj, name)
            except AttributeError:
                raise MessageFieldError(
                    f"{type(msg).__name__} message has no field {name!r} (path {path!r}): "
                    "the message type does not match the task spec") from None
            if index is not None:
                try:
                    obj = obj[index]
                except (IndexError, TypeError):
                    n = len(obj) if hasattr(obj, "__len__") else "?"
                    raise MessageFieldError(
                        f"{path}: index {index} out of range, the message's {name} has {n} "
                        "entries; the publisher does not fill what the task spec expects") from None
        return float(obj)

    get.__name__ = f"get_{path}"
    return get


class FieldExtractor:
    """Reads a fixed list of field paths from a message into a float64 vector.

    If `names` is given (JointState-style named arrays), each indexed field `x[i]` is read at the
    index of its expected name in `msg.name` (reordered or extra joints are fine); a message lacking
    an expected name is an error, not wrong data. A message already in the spec's order reads `x[i]`.
    """

    def __init__(self, fields: Sequence[str], names: Sequence[str] | None = None, what: str = "",
                 bare_ok: bool = False) -> None:
        self.fields = tuple(fields)
        self.bare_ok = bare_ok  # an empty name list reads in the spec's order (command parts)
        self._getters = [compile_field_path(p) for p in self.fields]
        self._checks = named_index_checks(self.fields, names)
        self.what = what
        self._lookup = NameLookup([c[2] for c in self._checks], what) if self._checks else None
        self._by_names: dict[tuple[str, ...], list[Callable[[Any], float]]] = {}

    @property
    def dim(self) -> int:
        return len(self.fields)

    def getters(self, msg: Any) -> list[Callable[[Any], float]]:
        """The getters for this message: the spec's paths, or (names in another order) the named
        fields at their names' indices, resolved once per distinct name list."""
        if not self._checks:
            return self._getters
        attr = name_array(msg)
        got = getattr(msg, attr) if attr is not None else None
        if got is None:
            raise MessageFieldError(f"{self.what}: message has no `name` array to check against")
        if all(i < len(got) and got[i] == expected for _k, i, expected in self._checks) or (
                self.bare_ok and not len(got)):
            return self._getters
        key = tuple(got)
        getters = self._by_names.get(key)
        if getters is None:
            assert self._lookup is not None
            found = self._lookup.resolve(key)
            getters = list(self._getters)
            for (k, _i, _expected), j in zip(self._checks, found, strict=True):
                getters[k] = compile_field_path(with_index(self.fields[k], j))
            if len(self._by_names) >= NameLookup.MAX_CACHED:
                self._by_names.clear()
            self._by_names[key] = getters
        return getters

    def __call__(self, msg: Any, out: np.ndarray | None = None) -> np.ndarray:
        getters = self.getters(msg)
        if out is None:
            out = np.empty(len(getters), dtype=np.float64)
        for i, g in enumerate(getters):
            out[i] = g(msg)
        return out


def extract_signal(msg: Any, signal: SignalSpec) -> float:
    """One scalar signal (reward, success, episode ...) from its message, name-checked if named."""
    ex = _signal_extractor(signal)
    return float(ex(msg)[0])


_SIGNAL_CACHE: dict[SignalSpec, FieldExtractor] = {}


def _signal_extractor(signal: SignalSpec) -> FieldExtractor:
    ex = _SIGNAL_CACHE.get(signal)
    if ex is None:
        names = [signal.name] if signal.name is not None else None
        ex = FieldExtractor([signal.field], names, what=f"{signal.topic} {signal.field}")
        _SIGNAL_CACHE[signal] = ex
    return ex


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def validate_command(values: Any, spec: TaskSpec | CommandSpec) -> tuple[np.ndarray | None, str | None]:
    """Check a command vector: (clipped command, None) if usable, (clipped, 'clipped ...') if it
    was out of bounds, (None, reason) if it must be rejected (wrong length, NaN/inf)."""
    cmd = spec.command if isinstance(spec, TaskSpec) else spec
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None, f"not a numeric vector: {values!r}"
    if arr.shape[0] != cmd.dim:
        return None, f"has {arr.shape[0]} values, expected {cmd.dim}"
    if not np.all(np.isfinite(arr)):
        return None, f"contains NaN/inf: {arr.tolist()}"
    clipped = np.clip(arr, cmd.low, cmd.high)
    if np.any(clipped != arr):
        return clipped, f"out of bounds, clipped: {arr.tolist()}"
    return arr, None


def command_part(spec: TaskSpec | CommandSpec | CommandPart) -> CommandPart:
    """The one command part of a one-topic spec, or the part given (a multi-part spec raises
    ValueError: each part has its own topic, reader and builder)."""
    if isinstance(spec, TaskSpec):
        spec = spec.command
    return spec.single if isinstance(spec, CommandSpec) else spec


class CommandReader:
    """`reader(msg)` -> the axes of one command part from its message (not clipped); raises
    InvalidCommand if unusable. The field paths are parsed once here, not per message (the sim arm's
    hot path).

    For JointState-style parts with names, a message whose names start with the spec's names is read
    at the spec's indices (its arrays exactly as long as they need); one that names its joints in
    another order, or with more joints, is read by name (resolved once per distinct name list), a
    missing name rejects it; an empty name list is accepted (bare arrays, in the spec's order).
    """

    def __init__(self, spec: TaskSpec | CommandSpec | CommandPart) -> None:
        cmd = command_part(spec)
        self.cmd = cmd
        steps = [parse_field_path(p) for p in cmd.fields]
        # array attribute -> the length the spec's indices need
        indexed = [(s[0][0], s[0][1]) for s in steps if len(s) == 1 and s[0][1] is not None]
        self._lengths = {a: 1 + max(i for n, i in indexed if n == a) for a in {n for n, _i in indexed}}
        self._names = list(cmd.names) if cmd.names is not None else None
        self._extract = FieldExtractor(cmd.fields, None, what=cmd.topic)
        self._lookup = NameLookup(self._names, cmd.topic) if self._names is not None else None
        self._by_names: dict[tuple[str, ...], FieldExtractor] = {}

    def _named(self, names: Sequence[str]) -> FieldExtractor:
        """The reader of a message naming its joints in another order: each field's last index moved
        to its name's index, built once per distinct name list."""
        key = tuple(names)
        found = self._by_names.get(key)
        if found is None:
            assert self._lookup is not None
            try:
                at = self._lookup.resolve(key)
            except MessageFieldError as exc:
                raise InvalidCommand(f"{self.cmd.topic}: axis names {list(key)} differ from the spec's "
                                     f"{self._names}: {str(exc).split(': ', 1)[1]}") from None
            fields = [with_index(p, j) if parse_field_path(p)[-1][1] is not None else p
                      for p, j in zip(self.cmd.fields, at, strict=True)]
            found = FieldExtractor(fields, None, what=self.cmd.topic)
            if len(self._by_names) >= NameLookup.MAX_CACHED:
                self._by_names.clear()
            self._by_names[key] = found
        return found

    def _lengths_differ(self, msg: Any) -> bool:
        """An indexed array is not as long as the spec's indices need (the positional reading's check)."""
        return any(len(getattr(msg, attr, ())) != want for attr, want in self._lengths.items())

    def __call__(self, msg: Any) -> np.ndarray:
        cmd = self.cmd
        extract = self._extract
        names: Any = None
        if self._names is not None:
            key = name_array(msg)
            names = getattr(msg, key) if key is not None else None
            if names is not None and len(names) >= len(self._names) and (  # fewer cannot hold the axes
                    list(names)[: len(self._names)] != self._names
                    or (len(names) != len(self._names) and self._lengths_differ(msg))):
                extract = self._named(names)
                for attr in self._lengths:  # a JointState's arrays run along its names
                    n = len(getattr(msg, attr, ()))
                    if n != len(names):
                        raise InvalidCommand(f"{cmd.topic}: {attr} has {n} values for {len(names)} names")
        if extract is self._extract:
            for attr, want in self._lengths.items():
                n = len(getattr(msg, attr, ()))
                if n != want:
                    raise InvalidCommand(f"{cmd.topic}: {attr} has {n} values, expected {want} ({', '.join(cmd.axes)})")
            if names is not None and 0 < len(names) < len(self._names or ()):
                raise InvalidCommand(f"{cmd.topic}: axis names {list(names)} differ from the spec's {self._names}")
        try:
            arr = extract(msg)
        except MessageFieldError as exc:
            raise InvalidCommand(str(exc)) from None
        if not np.all(np.isfinite(arr)):
            raise InvalidCommand(f"{cmd.topic}: command contains NaN/inf: {arr.tolist()}")
        return arr


def command_to_array(msg: Any, spec: TaskSpec | CommandSpec) -> np.ndarray:
    """A command message -> action vector (not clipped); see CommandReader, which a hot loop keeps."""
    return CommandReader(spec)(msg)


# --------------------------------------------------------------------------------------------
# Building messages (rclpy classes)
# --------------------------------------------------------------------------------------------


def message_class(msgtype: str) -> type:
    """`geometry_msgs/msg/PoseStamped` -> the rclpy message class."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"message type must look like pkg/msg/Name, got {msgtype!r}")
    try:
        module = importlib.import_module(f"{parts[0]}.msg")
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"message type {msgtype!r} is not installed for rclpy") from None


def build_message(msgtype: str, fields: Sequence[str], values: Iterable[float], stamp_ns: int | None = None,
                  names: Sequence[str] | None = None, frame_id: str = "") -> Any:
    """A message of `msgtype` with each field path set to its value (inverse of FieldExtractor).

    Sequences grow to fit the indices; `names` (if given) fill `msg.name` at the same indices.
    """
    msg = message_class(msgtype)()
    values = [float(v) for v in values]
    if len(values) != len(fields):
        raise ValueError(f"{len(values)} values for {len(fields)} fields")
    arrays: dict[tuple[int, str], list] = {}
    name_arr: dict[int, str] = {}
    for k, (path, value) in enumerate(zip(fields, values, strict=True)):
        steps = parse_field_path(path)
        obj = msg
        for name, index in steps[:-1]:
            obj = getattr(obj, name)
            if index is not None:
                obj = _grown(obj, index)  # a sequence of messages (JointTrajectory.points)
        name, index = steps[-1]
        if index is None:
            current = getattr(obj, name)
            setattr(obj, name, type(current)(value) if isinstance(current, (int, bool)) else value)
        else:
            arr = arrays.setdefault((id(obj), name), [obj, name, {}])
            arr[2][index] = value
            if names is not None:
                name_arr[index] = names[k]
    for obj, name, items in arrays.values():
        current = list(getattr(obj, name))
        n = max(len(current), max(items) + 1)
        current += [0.0] * (n - len(current))
        for i, v in items.items():
            current[i] = v
        setattr(obj, name, current)
    attr = name_array(msg)
    if name_arr and attr is not None:
        n = max(name_arr) + 1
        setattr(msg, attr, [name_arr.get(i, "") for i in range(n)])
    if stamp_ns is not None and hasattr(msg, "header"):
        _set_header(msg, stamp_ns, frame_id)
    return msg


def _grown(seq: Any, index: int) -> Any:
    """seq[index] of a message sequence, appending default messages until it exists."""
    if index >= len(seq):
        element = type(seq[0]) if len(seq) else _element_class(seq)
        while len(seq) <= index:
            seq.append(element())
    return seq[index]


def _element_class(seq: Any) -> type:
    """The message class of an (empty) rclpy message sequence: only JointTrajectory's points are
    built here (`points[0].positions[i]`), so that is the one known."""
    from trajectory_msgs.msg import JointTrajectoryPoint  # type: ignore[import-untyped]

    return JointTrajectoryPoint


def make_command(spec: TaskSpec | CommandSpec | CommandPart, action: Floats, stamp_ns: int,
                 period_s: float | None = None) -> Any:
    """The command message of a one-topic command (or of one part, given its axes), stamped with the
    observation it answers, in the part's `frame_id` (if given). A JointTrajectory's point is due one
    control period ahead (`period_s`)."""
    cmd = command_part(spec)
    values = np.asarray(action, dtype=np.float64).reshape(-1)
    if values.shape[0] != cmd.dim:
        raise ValueError(f"action has {values.shape[0]} values, the command has {cmd.dim} fields")
    msg = build_message(cmd.type, cmd.fields, values, stamp_ns, cmd.names, cmd.frame_id or "")
    if period_s is not None and hasattr(msg, "points"):
        for point in msg.points:
            sec, nsec = divmod(round(period_s * 1e9), 1_000_000_000)
            point.time_from_start.sec, point.time_from_start.nanosec = int(sec), int(nsec)
    return msg


def command_messages(spec: TaskSpec, action: Floats, stamp_ns: int) -> list[tuple[CommandPart, Any]]:
    """One message per command part for a whole action (the parts' axes in spec order), each of its
    part's type; the stamped ones stamped `stamp_ns`."""
    values = np.asarray(action, dtype=np.float64).reshape(-1)
    if values.shape[0] != spec.command.dim:
        raise ValueError(f"action has {values.shape[0]} values, the command has {spec.command.dim} axes")
    return [(p, make_command(p, values[p.slice], stamp_ns, spec.dt)) for p in spec.command.parts]


class CommandBuilder:
    """`builder(axes, stamp_ns)` -> the same message as `make_command`, built fast (policy node hot path),
    for one command part (or a one-topic spec).

    When the part's fields are one array's elements 0..n-1 in order (e.g. JointState position[0..6],
    Float64MultiArray data[0..n-1]), the array is assigned in one go and the axis names are set from a
    prepared list; any other layout goes through `make_command`. reuse=True refills one message
    object (for a publisher: rclpy serialises on publish, so the object may change right after).
    """

    def __init__(self, spec: TaskSpec | CommandSpec | CommandPart, reuse: bool = False,
                 period_s: float | None = None) -> None:
        self.reuse = bool(reuse)  # return the same message object each call (publish serialises at once)
        self.period_s = period_s if period_s is not None else (spec.dt if isinstance(spec, TaskSpec) else None)
        self._msg: Any = None
        self.spec = command_part(spec)
        cmd = self.spec
        self.cls = message_class(cmd.type)
        steps = [parse_field_path(p) for p in cmd.fields]
        self.array: str | None = None
        if (all(len(st) == 1 and st[0][1] is not None for st in steps) and len({st[0][0] for st in steps}) == 1
                and [st[0][1] for st in steps] == list(range(len(steps)))):
            self.array = steps[0][0][0]
        self.names = list(cmd.names) if cmd.names is not None else None
        self.name_attr = name_array(self.cls())
        self.stamped = hasattr(self.cls(), "header")
        self.frame_id = cmd.frame_id or ""  # the header's frame (moveit_servo rejects an empty one)

    def __call__(self, action: Any, stamp_ns: int) -> Any:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if self.array is None:
            return make_command(self.spec, action, stamp_ns, self.period_s)
        if action.shape[0] != self.spec.dim:
            raise ValueError(f"action has {action.shape[0]} values, the command has {self.spec.dim} fields")
        msg = self._msg
        if msg is None:
            msg = self.cls()
            if self.stamped:
                _set_header(msg, stamp_ns, self.frame_id)
            if self.names is not None and self.name_attr is not None:
                setattr(msg, self.name_attr, list(self.names))
            if self.reuse:
                self._msg = msg
        elif self.stamped:
            _set_stamp(msg.header.stamp, stamp_ns)
        setattr(msg, self.array, action.tolist())
        return msg


def make_signals_message(spec: TaskSpec, topic: str, values: Mapping[str, float], stamp_ns: int) -> Any:
    """The message on `topic` carrying the spec's scalar signals (reward, success, episode, ...).

    `values` maps signal keys (`reward`, `success`, `episode` and the keys of `signals:`) to numbers;
    every signal of the spec on this topic must be given.
    """
    sigs: dict[str, SignalSpec] = {}
    if spec.reward.signal is not None:
        sigs["reward"] = spec.reward.signal
    sigs["success"] = spec.success
    if spec.episode is not None:  # None: one bag is one episode, no episode signal
        sigs["episode"] = spec.episode
    sigs.update(spec.signals)
    mine = {k: s for k, s in sigs.items() if s.topic == topic}
    if not mine:
        raise ValueError(f"the task spec has no signal on {topic}")
    missing = [k for k in mine if k not in values]
    if missing:
        raise ValueError(f"no value for signal(s) {missing} on {topic}")
    types = {s.type for s in mine.values()}
    if len(types) != 1:
        raise ValueError(f"signals on {topic} disagree on the type: {types}")
    keys = list(mine)
    names = [mine[k].name or k for k in keys]
    return build_message(types.pop(), [mine[k].field for k in keys], [values[k] for k in keys], stamp_ns, names)


def is_finite_vector(x: Any) -> bool:
    arr = np.asarray(x, dtype=np.float64)
    return bool(arr.size) and bool(np.all(np.isfinite(arr)))


def feature_of(spec: TaskSpec, name: str) -> tuple[FeatureSpec, slice]:
    """The feature block named `name` and its slice in the observation vector."""
    for f in spec.observation:
        if f.name == name:
            return f, spec.feature_slices[name]
    raise KeyError(f"task {spec.name} has no observation feature {name!r}; it has "
                   f"{[f.name for f in spec.observation]}")

