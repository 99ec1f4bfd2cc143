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
from typing import Any, cast

import numpy as np

from fdq_ros.spec.codec import FieldExtractor, MessageFieldError, NameLookup, parse_field_path
from fdq_ros.spec.task_spec import CommandPart, TaskSpec

# (field paths, expected names or None[, bare_ok]): bare_ok (command parts) reads a message with an empty
# name list in the spec's order, as CommandReader does; observation features and signals need the names.
Group = tuple[Sequence[str], Sequence[str] | None] | tuple[Sequence[str], Sequence[str] | None, bool]


class TopicExtractor:
    """`extract(msg) -> float64 vector` of all groups' fields (in order), name-checked as specified.

    `groups` are (fields, names or None[, bare_ok]), e.g. the features of one topic, in spec order.
    """

    def __init__(self, groups: Sequence[Group], what: str, frame_id: str | None = None) -> None:
        self.what = what
        self.frame_id = frame_id  # the header.frame_id every message must carry (None: not checked)
        self._reference = [FieldExtractor(g[0], g[1], what=what, bare_ok=len(g) > 2 and bool(g[2])) for g in groups]
        self.fields = tuple(p for g in groups for p in g[0])
        names: list[str | None] = []
        for g in groups:
            names.extend(g[1] if g[1] is not None else [None] * len(g[0]))
        # an empty name list reads in the spec's order only where every named group allows it
        self._bare_ok = all(len(g) > 2 and bool(g[2]) for g in groups if g[1] is not None)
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
        self._checked = checked  # read positions of the named fields
        self._name_index: list[int] = [cast(int, steps[i][0][1]) for i in checked]
        self._names: list[str] = [cast(str, names[i]) for i in checked]
        self.extract: Callable[[Any], tuple[float, ...]] = self._compile()
        if frame_id is not None:
            self.extract = self._framed(self.extract, frame_id)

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

    def _framed(self, read: Callable[[Any], tuple[float, ...]], frame_id: str) -> Callable[[Any], tuple[float, ...]]:
        """`read`, for messages in frame `frame_id` only: a pose in a camera frame is no pose in world."""
        what = self.what

        def framed(msg: Any) -> tuple[float, ...]:
            try:
                seen = msg.header.frame_id
            except AttributeError:
                raise MessageFieldError(f"{what}: message has no header.frame_id to check against "
                                        f"{frame_id!r}") from None
            if seen != frame_id and seen.lstrip("/") != frame_id:
                raise MessageFieldError(f"{what}: header.frame_id is {seen!r}, the task spec expects "
                                        f"{frame_id!r}: the message is in another frame")
            return read(msg)

        return framed

    def _compile(self) -> Callable[[Any], tuple[float, ...]]:
        """A closure specialised for this topic's layout (no per-message mode dispatch).

        Values come back as a tuple, not an array: the converter builds one array per step (and
        the writer one per block) instead of one per message.
        """
        names = self._names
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
            return self._compile_array()
        return self._slow_tuple  # generic paths (indices inside the path)

    def _compile_array(self) -> Callable[[Any], tuple[float, ...]]:
        """One array's elements (JointState position[i], ...): one fancy index per message.

        Named fields: a message in the spec's order is read at the spec's indices (checked
        positionally, as ever); any other name list (reordered, extra joints) is resolved by name once
        per distinct list and its picker cached, so the hot path stays one dict lookup.
        """
        name_index, names = self._name_index, self._names
        errors = (AttributeError, IndexError, TypeError, ValueError)
        array = self._array
        spec_index = self._index.tolist()
        pick = itemgetter(*spec_index)
        single = len(spec_index) == 1
        lookup = NameLookup(names, self.what) if names else None
        last_named = max(name_index) if names else -1
        bare_ok = self._bare_ok
        pickers: dict[tuple[str, ...], Callable[[Any], Any]] = {}

        def picker(got: Any) -> Callable[[Any], Any]:
            """The picker for a name list not in the spec's order (MessageFieldError: a name is missing)."""
            key = tuple(got)
            found = pickers.get(key)
            if found is None:
                assert lookup is not None
                index = list(spec_index)
                for pos, j in zip(self._checked, lookup.resolve(key), strict=True):
                    index[pos] = j
                found = itemgetter(*index)  # resolved once per name list: the cache is `pickers`
                if len(pickers) >= NameLookup.MAX_CACHED:
                    pickers.clear()
                pickers[key] = found
            return found

        def indexed(msg: Any) -> tuple[float, ...]:
            try:
                get: Callable[[Any], Any] = pick
                if names:
                    got = msg.name
                    if len(got) <= last_named or [got[i] for i in name_index] != names:
                        get = pick if bare_ok and not len(got) else picker(got)
                values = get(array(msg))
                return (values,) if single else values
            except errors:
                raise self._failed(msg) from None

        return indexed


def command_group(part: CommandPart) -> Group:
    """A command part's group for a topic reader (the converter's): its fields, read by its `names`
    where given (a message with an empty name list in the spec's order, as CommandReader reads it)."""
    return (part.fields, part.names, True)


def topic_reader(spec: TaskSpec, topic: str, what: str, extra: Sequence[Group] = ()) -> TopicExtractor:
    """The reader of `topic`'s spec fields, built here for both the converter and the policy node.

    It reads the topic's observation features first, as `spec.observation_layout[topic]` lays them
    out (value k of the read goes to position `layout.index[k]` of the observation vector, for
    k < layout.dim), then the `extra` groups (the converter's command / signals on that topic), all
    in one call. `what` names the topic in error messages. A topic whose features give `frame_id` reads
    only messages in that frame (others raise MessageFieldError: counted as unusable, not misread).
    """
    layout = spec.observation_layout.get(topic)
    groups = [*(layout.groups if layout is not None else ()), *extra]
    return TopicExtractor(groups, what=what, frame_id=layout.frame_id if layout is not None else None)
