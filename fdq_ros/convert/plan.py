"""The task spec compiled into one handler per topic: each message of a bag is stamped (its header
stamp, checked for lying stamps, or its receive time; plus the topic's delay), read in one call, and
its values handed to the aligner's streams (observation topics, command parts, signals, tf chains).
The converter's hot loop is these handlers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from fdq_ros.convert.align import AlignConfig, PartStream, StepAligner
from fdq_ros.convert.stamps import StampCheck
from fdq_ros.spec.codec import MessageFieldError
from fdq_ros.spec.extractor import TopicExtractor, command_group, topic_reader
from fdq_ros.spec.observation import observation_assembler
from fdq_ros.spec.task_spec import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    SignalSpec,
    TaskSpec,
    TaskSpecError,
)
from fdq_ros.spec.tf import TfChains

__all__ = ["TopicPlan", "align_config"]


@dataclass
class _TopicPlan:
    """What to do with each message of one topic: one extraction, then each part to its stream."""

    topic: str
    msgtype: str
    handle: Callable[[int, Any], None]  # (log time, msg)


class TopicPlan:
    """The task spec compiled into one handler per topic feeding the aligner's streams."""

    def __init__(self, spec: TaskSpec, aligner: StepAligner, problems: dict[str, Any],
                 stamp_checks: dict[str, StampCheck] | None = None) -> None:
        self.problems = problems
        self.aligner = aligner
        self.spec = spec
        self.stamp_checks = stamp_checks if stamp_checks is not None else {}  # topic -> its lying-stamp check
        # topic -> the (fields, names) groups read after its observation features (topic_reader reads
        # those first), [(sink, offset, length)] of the values read, and how many values are read
        groups: dict[str, list[tuple[tuple[str, ...], Any]]] = {}
        sinks: dict[str, list[tuple[Callable[..., None], int, int]]] = {}
        types: dict[str, str] = {}
        width: dict[str, int] = {}
        for index, (topic, obs) in enumerate(spec.observation_layout.items()):  # the aligner's feature streams
            types[topic], groups[topic], width[topic] = obs.type, [], obs.dim
            sinks[topic] = [(_feature_sink(aligner, index), 0, obs.dim)]

        def part(topic: str, msgtype: str, parts: Sequence[tuple[Any, ...]], sink: Callable[..., None]) -> None:
            """Read `parts` ((fields, names) groups) from `topic` too, hand their values to `sink`."""
            types.setdefault(topic, msgtype)
            offset, length = width.get(topic, 0), sum(len(g[0]) for g in parts)
            groups.setdefault(topic, []).extend((tuple(g[0]), *g[1:]) for g in parts)
            sinks.setdefault(topic, []).append((sink, offset, length))
            width[topic] = offset + length

        cmd = spec.command
        others = 0
        for p in cmd.parts:  # the step part makes the steps, every other part is paired with them
            if p is cmd.step:
                part(p.topic, p.type, [command_group(p)], aligner.add_command)
            else:
                part(p.topic, p.type, [command_group(p)], _part_sink(aligner, others))
                others += 1
        signals: list[tuple[SignalSpec, Callable[[int, int, float], None]]] = [
            (spec.success, _success_sink(spec.success, aligner.success.add))]
        if spec.episode is not None:  # else one bag is one episode
            signals.append((spec.episode, aligner.add_episode))
        if spec.reward.source == "topic":
            assert spec.reward.signal is not None
            signals.insert(0, (spec.reward.signal, aligner.reward.add))
        by_topic: dict[str, list[tuple[Any, Callable[[int, int, float], None]]]] = {}
        for signal, add in signals:
            by_topic.setdefault(signal.topic, []).append((signal, add))
        for topic, items in by_topic.items():  # all scalar signals of one topic: one read, one sink
            parts = [([sig.field], [sig.name] if sig.name is not None else None) for sig, _add in items]
            part(topic, items[0][0].type, parts, _scalars_sink([add for _sig, add in items]))
        self.topics = {
            topic: _TopicPlan(
                topic, types[topic],
                self._handler(topic, topic_reader(spec, topic, what=topic, extra=groups[topic]), sinks[topic]),
            )
            for topic in groups
        }
        # tf chains: the aligner's streams after the topics', fed by /tf and /tf_static.
        self.tf: TfChains | None = None
        self.optional: set[str] = set()  # topics a bag may lack
        # A success topic that carries nothing else may be missing from some bags (not all: see
        # convert_bags): a task manager that publishes only on success never advertised it in a bag
        # whose episode failed, so the recorder has no such topic there.
        alone = len(groups[spec.success.topic]) == 1 and spec.success.topic not in spec.observation_layout
        self.success_topic = spec.success.topic if alone else None
        if spec.tf_layout:
            clash = sorted(set(spec.tf_topics) & set(self.topics))
            if clash:
                raise TaskSpecError(f"task spec {spec.source}: {clash} are read both as tf and as plain topics -> "
                                   "take the poses from tf features only")
            self.tf = TfChains.for_spec(spec)
            first = len(spec.observation_layout)
            for topic, static in ((TF_TOPIC, False), (TF_STATIC_TOPIC, True)):
                self.topics[topic] = _TopicPlan(topic, TF_TYPE, self._tf_handler(self.tf, first, static))
            self.optional.add(TF_STATIC_TOPIC)  # a tree of /tf transforms only needs none

    def _tf_handler(self, chains: TfChains, first: int, static: bool) -> Callable[[int, Any], None]:
        """/tf or /tf_static: update the tree, hand each changed chain's pose to its stream."""
        streams = self.aligner.features[first:]
        aligner = self.aligner
        pending = aligner.pending
        settle = aligner.cfg.settle_ns
        add = chains.add

        def handle(log: int, msg: Any) -> None:
            newest = -(2**63)
            for k, stamp, values in add(msg, static, log):
                streams[k].add(stamp, log, values)
                newest = max(newest, stamp)
            if pending:  # the same gate as a topic's handler (_handler): advance only when it can progress
                t = pending[0].t
                if (newest > t and aligner.blocker.latest > t) or log - pending[0].log >= settle:
                    aligner.advance(log)

        return handle

    def _handler(
        self, topic: str, extract: TopicExtractor, sinks: list[tuple[Callable[..., None], int, int]],
    ) -> Callable[[int, Any], None]:
        problems = self.problems
        whole = len(sinks) == 1 and sinks[0][1] == 0 and sinks[0][2] == extract.dim
        only = sinks[0][0]
        read = extract.extract
        timing = self.spec.timing(topic)
        header = timing.stamp == "header"
        delay = round(timing.delay_s * 1e9)  # a known latency: the message counts from stamp + delay
        aligner = self.aligner
        pending = aligner.pending  # resolution can only progress while a step is pending
        advance = aligner.advance
        settle = aligner.cfg.settle_ns

        def invalid(err: Exception) -> None:
            key = f"invalid:{topic}"
            problems[key] = problems.get(key, 0) + 1
            problems.setdefault(f"first_error:{topic}", f"{topic}: {err}")

        check = None
        if header:
            check = self.stamp_checks.setdefault(topic, StampCheck(topic, self.spec.alignment.max_stamp_skew_s))
        place = check.place if check is not None else None

        def handle(log: int, msg: Any) -> None:
            """One message: stamp, extract, hand to the streams, resolve settled steps."""
            if place is not None:
                st = msg.header.stamp
                placed = place(st.sec * 1_000_000_000 + st.nanosec, log)
                if placed is None:  # a lying stamp: dropped (convert/stamps.py)
                    return
                stamp = placed + delay
            else:
                stamp = log + delay
            try:
                value = read(msg)
            except (MessageFieldError, TypeError, ValueError) as err:
                invalid(err)
            else:
                if whole:
                    only(stamp, log, value)
                else:
                    for sink, offset, length in sinks:
                        sink(stamp, log, value[offset : offset + length])
            if pending:
                # Only a sample stamped past the oldest pending step, once the stream that held it up
                # last has also moved past it (or the settle timeout), can unblock it: skip the call
                # otherwise, it is the hottest of the loop.
                oldest = pending[0]
                t = oldest.t
                if (stamp > t and aligner.blocker.latest > t) or log - oldest.log >= settle:
                    advance(log)

        return handle


def _part_sink(aligner: StepAligner, index: int) -> Callable[[int, int, tuple[float, ...]], None]:
    def sink(stamp: int, log: int, value: tuple[float, ...]) -> None:
        aligner.add_part(index, stamp, log, value)

    return sink


def _feature_sink(aligner: StepAligner, index: int) -> Callable[[int, int, tuple[float, ...]], None]:
    return aligner.features[index].add


def _success_sink(signal: SignalSpec, add: Callable[[int, int, float], None]) -> Callable[[int, int, float], None]:
    """The success signal as 1.0 (set) or 0.0, by the spec's rule (`SignalSpec.is_set`)."""
    def sink(stamp: int, log: int, x: float) -> None:
        add(stamp, log, 1.0 if signal.is_set(x) else 0.0)

    return sink


def _scalars_sink(adds: list[Callable[[int, int, float], None]]) -> Callable[[int, int, tuple[float, ...]], None]:
    def sink(stamp: int, log: int, value: tuple[float, ...]) -> None:
        for add, x in zip(adds, value, strict=True):
            add(stamp, log, x)

    return sink


def align_config(spec: TaskSpec, settle_s: float) -> AlignConfig:
    # Samples arrive per input stream (what topic_reader reads per topic, then one composed pose per tf
    # chain); the assembler puts them in spec order and computes the derived blocks.
    streams = spec.observation_streams
    step = spec.command.step
    timings = [spec.timing(topic) for topic in spec.observation_layout] \
        + [spec.timing(TF_TOPIC) for _chain in spec.tf_layout]
    return AlignConfig(
        topics=streams,
        scalar_names=spec.feature_names,
        obs_order=None,
        assemble=observation_assembler(spec),
        period_ns=round(1e9 / spec.control_rate_hz),
        tolerance_ns=round(spec.alignment.tolerance_s * 1e9),
        step_source=spec.alignment.step_source,
        reward_topic=spec.reward.source == "topic",
        settle_ns=round(settle_s * 1e9),
        max_age_ns=[round(t.max_age_s * 1e9) for t in timings],
        episode_held=spec.episode_held,
        gap_ns=round(spec.alignment.gap_s * 1e9) if spec.alignment.gap_s is not None else None,
        command_aggregate=step.aggregate,
        command_max_age_ns=round(spec.timing(step.topic).max_age_s * 1e9),
        other_parts=[PartStream(p.topic, k, round(spec.timing(p.topic).max_age_s * 1e9), p.aggregate)
                     for k, p in enumerate(spec.command.parts) if p is not step],
        step_position=spec.command.step_part,
    )


