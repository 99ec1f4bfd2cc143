"""All of one topic's spec fields read in one C-level call: the converter's and the policy node's hot path.

`topic_reader(spec, topic, ...)` is the one place those readers are built: both the converter and
the policy node read an observation topic with it, into the positions `spec.observation_layout`
gives, so they assemble the same observation from the same message.

The field-path language and its error messages stay those of `fdq_ros.spec.codec` (the one
numpy <-> message module): paths are parsed by `parse_field_path`, and whenever the fast getter
fails on a message, `conversions.FieldExtractor` re-reads it to raise the same `MessageFieldError`
the nodes would raise. What differs is only speed: `operator.attrgetter` over dotted paths and one
fancy index per array field run ~4x faster than a Python loop per field, which is what keeps the
converter near rosbags' own deserialisation speed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from operator import attrgetter, itemgetter
from typing import Any

import numpy as np

from fdq_ros.spec.codec import FieldExtractor, MessageFieldError, parse_field_path
from fdq_ros.spec.task_spec import TaskSpec

Group = tuple[Sequence[str], Sequence[str] | None]  # (field paths, expected names or None)


class TopicExtractor:
    """`extract(msg) -> float64 vector` of all groups' fields (in order), name-checked as specified.

    `groups` are (fields, names or None) pairs, e.g. the features of one topic, in spec order.
    """

    def __init__(self, groups: Sequence[Group], what: str) -> None:
        self.what = what
        self._reference = [FieldExtractor(f, n, what=what) for f, n in groups]
        self.fields = tuple(p for f, _n in groups for p in f)
        names: list[str | None] = []
        for f, n in groups:
            names.extend(n if n is not None else [None] * len(f))
        steps = [parse_field_path(p) for p in self.fields]
        plain = [i for i, s in enumerate(steps) if all(index is None for _n, index in s)]
        indexed = {i for i, s in enumerate(steps) if len(s) == 1 and s[0][1] is not None}
        self._mode = "generic"
        if len(plain) == len(steps):
            self._mode = "plain"
            getter = attrgetter(*self.fields)
            self._get = (lambda m: (getter(m),)) if len(self.fields) == 1 else getter
        elif len(indexed) == len(steps) and len({s[0][0] for s in steps}) == 1:
            self._mode = "array"
            self._array = attrgetter(steps[0][0][0])
            self._index = np.array([s[0][1] for s in steps], dtype=np.intp)
        # What FieldExtractor checks: msg.name[i] equals the expected name of an indexed field.
        checked = [i for i, n in enumerate(names) if n is not None and i in indexed]
        self._name_index = [steps[i][0][1] for i in checked]
        self._names = [names[i] for i in checked]
        self.extract: Callable[[Any], tuple[float, ...]] = self._compile()

    @property
    def dim(self) -> int:
        return len(self.fields)

    def _slow(self, msg: Any) -> np.ndarray:
        """The reference reading (raises MessageFieldError naming the problem)."""
        return np.concatenate([ex(msg) for ex in self._reference])

    def __call__(self, msg: Any) -> tuple[float, ...]:
        return self.extract(msg)

    def _failed(self, msg: Any) -> MessageFieldError:
        value = self._slow(msg)  # raises MessageFieldError with the precise reason
        return MessageFieldError(f"{self.what}: unreadable message (reads {list(value)})")

    def _slow_tuple(self, msg: Any) -> tuple[float, ...]:
        return tuple(self._slow(msg).tolist())

    def _compile(self) -> Callable[[Any], tuple[float, ...]]:
        """A closure specialised for this topic's layout (no per-message mode dispatch).

        Values come back as a tuple, not an array: the converter builds one array per step (and
        the writer one per block) instead of one per message.
        """
        name_index, names = self._name_index, self._names
        errors = (AttributeError, IndexError, TypeError, ValueError)
        if self._mode == "plain" and not names:
            get = self._get

            def plain(msg: Any) -> tuple[float, ...]:
                try:
                    return get(msg)
                except errors:
                    raise self._failed(msg) from None

            return plain
        if self._mode == "array":
            array = self._array
            pick = itemgetter(*self._index.tolist())
            single = len(self._index) == 1

            def indexed(msg: Any) -> tuple[float, ...]:
                try:
                    if names:
                        got = msg.name
                        if [got[i] for i in name_index] != names:
                            raise ValueError("names differ")
                    values = pick(array(msg))
                    return (values,) if single else values
                except errors:
                    raise self._failed(msg) from None

            return indexed
        return self._slow_tuple  # generic paths (indices inside the path)


def topic_reader(spec: TaskSpec, topic: str, what: str, extra: Sequence[Group] = ()) -> TopicExtractor:
    """The reader of `topic`'s spec fields, built here for both the converter and the policy node.

    It reads the topic's observation features first, as `spec.observation_layout[topic]` lays them
    out (value k of the read goes to position `layout.index[k]` of the observation vector, for
    k < layout.dim), then the `extra` groups (the converter's command / signals on that topic), all
    in one call. `what` names the topic in error messages.
    """
    layout = spec.observation_layout.get(topic)
    groups = [*(layout.groups if layout is not None else ()), *extra]
    return TopicExtractor(groups, what=what)
