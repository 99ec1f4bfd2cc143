"""The observation vector from its input streams: the one place, for the converter, the policy node,
the in-process rollout and the behaviour node.

Both hold the latest values of each input stream (`spec.observation_streams`: the observation topics
as `topic_reader` reads them, then one composed transform per tf chain, `fdq_ros.spec.tf`) and turn
them into the spec's observation with `observation_assembler(spec)`: the streams' values put in spec
order, then each derived block (`difference: [a, b]`) computed as a - b in float64 from the values as
read. The same code on the same messages gives the same observation, bit for bit, in the dataset
and at deployment (test_real_logs checks it). `ObservationReader` (one message per topic: the rollout)
and `StampedObservations` (messages joined on their stamp: the behaviour node) are built on the same
two functions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from fdq_ros.spec.codec import MessageFieldError, header_stamp_ns
from fdq_ros.spec.extractor import topic_reader
from fdq_ros.spec.task_spec import TaskSpec

Values = tuple[float, ...]
Assembler = Callable[[Sequence[Values]], Values]


def stream_positions(spec: TaskSpec) -> list[tuple[int, ...]]:
    """Per input stream (spec.observation_streams order): the observation positions its values fill."""
    return [*(layout.index for layout in spec.observation_layout.values()),
            *(chain.index for chain in spec.tf_layout.values())]


def observation_assembler(spec: TaskSpec) -> Assembler:
    """`assemble(parts) -> observation`: parts[k] is the latest values of stream k (a tuple of floats).

    The returned function is specialised for the spec: the streams' concatenation as it is when it
    already is the spec order and nothing is derived (the common case), else one gather.
    """
    source: dict[int, int] = {}  # observation position -> index into the streams' concatenation
    n = 0
    for positions in stream_positions(spec):
        for p in positions:
            source[p] = n
            n += 1
    diffs: list[tuple[int, int]] = []
    for dest, a, b in spec.differences:
        for k in range(dest.stop - dest.start):
            source[dest.start + k] = n + len(diffs)
            diffs.append((source[a.start + k], source[b.start + k]))
    order = [source[i] for i in range(spec.obs_dim)]
    if not diffs and order == list(range(spec.obs_dim)):
        def concatenated(parts: Sequence[Values]) -> Values:
            return parts[0] if len(parts) == 1 else sum(parts, ())

        return concatenated

    def gathered(parts: Sequence[Values]) -> Values:
        flat = parts[0] if len(parts) == 1 else sum(parts, ())
        if diffs:
            flat = flat + tuple([flat[i] - flat[j] for i, j in diffs])
        return tuple([flat[i] for i in order])

    return gathered


class ObservationReader:
    """The observation from one message per observation topic, for the code that holds whole states
    rather than streams: the in-process rollout, the behaviour node, robomimic-layout writers. It reads
    each topic with `topic_reader` and assembles with `observation_assembler`, the converter's and the
    policy node's own functions, so every path to an observation is this module's."""

    def __init__(self, spec: TaskSpec) -> None:
        if spec.tf_layout:
            raise MessageFieldError(
                f"task {spec.name}: its tf features ({', '.join(c.stream for c in spec.tf_layout.values())}) are "
                "composed by the converter and the policy node; the simulator's nodes publish no tf -> use a spec "
                "that reads the poses from topics for simulation")
        self.spec = spec
        self.obs_dim = spec.obs_dim
        self.topics = list(spec.observation_layout)
        self._read = {t: topic_reader(spec, t, what=f"{t} ({layout.type})").extract
                      for t, layout in spec.observation_layout.items()}
        self._assemble = observation_assembler(spec)

    def read(self, topic: str, msg: Any) -> Values:
        """`topic`'s feature values from one of its messages (MessageFieldError if they cannot be read)."""
        return self._read[topic](msg)

    def assemble_parts(self, parts: Sequence[Values]) -> np.ndarray:
        """The float64 observation from each topic's values, in `topics` order."""
        return np.asarray(self._assemble(parts), dtype=np.float64)

    def assemble(self, msgs: Mapping[str, Any]) -> np.ndarray:
        """The float64 observation from one message per observation topic."""
        missing = [t for t in self.topics if t not in msgs]
        if missing:
            raise MessageFieldError(f"no message for observation topic(s) {missing}")
        return self.assemble_parts([self._read[t](msgs[t]) for t in self.topics])


class StampedObservations:
    """Collects observation messages as they arrive and gives the observation once every topic has a
    message with the same, new header stamp (what the sim publishes per step): the behaviour node's
    lock-step input."""

    def __init__(self, spec: TaskSpec, tolerance_ns: int = 0) -> None:
        self.reader = ObservationReader(spec)
        self.tolerance_ns = int(tolerance_ns)
        self._latest: dict[str, tuple[int, Values]] = {}
        self.last_stamp_ns: int | None = None

    @property
    def topics(self) -> list[str]:
        return self.reader.topics

    def reset(self) -> None:
        self._latest.clear()
        self.last_stamp_ns = None

    def add(self, topic: str, msg: Any) -> tuple[int, np.ndarray] | None:
        """Feed one message; returns (stamp_ns, obs) when all topics agree on a new stamp."""
        stamp = header_stamp_ns(msg)
        self._latest[topic] = (stamp, self.reader.read(topic, msg))
        if len(self._latest) < len(self.topics):
            return None
        if any(abs(s - stamp) > self.tolerance_ns for s, _ in self._latest.values()):
            return None
        if self.last_stamp_ns is not None and stamp == self.last_stamp_ns:
            return None
        self.last_stamp_ns = stamp
        return stamp, self.reader.assemble_parts([self._latest[t][1] for t in self.topics])
