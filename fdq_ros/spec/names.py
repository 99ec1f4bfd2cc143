"""Named array entries (JointState `name`, JointTrajectory `joint_names`) found by name, not by
position: real drivers publish joints in their own order, often merged (arm + gripper in one
joint_state_broadcaster). Used by the codec's FieldExtractor / CommandReader and the per-topic
readers (fdq_ros.spec.extractor); MessageFieldError lives here so both can raise it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fdq_core.errors import FdqError
from fdq_ros.spec.message_defs import parse_field_path

__all__ = ["MessageFieldError", "NameLookup", "name_array", "named_index_checks", "with_index"]


class MessageFieldError(FdqError, ValueError):
    """A message does not have what the spec says (missing field, short array, wrong name).

    One message's fields, not a whole conversion: the converter counts such messages as invalid and
    goes on, the policy node skips them. Raised by the codec, per message; not
    `fdq_ros.convert.converter.BagConversionError`, which is the bag -> dataset conversion failing as a
    whole."""


class NameLookup:
    """The spec's expected names -> their indices in a message's name list, cached per distinct list.

    Why: real drivers publish joints in their own order, often merged (arm + gripper in one
    joint_state_broadcaster); a spec picks its joints by name. A converter reads 100k+ messages of a
    few distinct name lists, so each list is resolved once (a dict keyed by tuple(msg.name)).
    """

    MAX_CACHED = 256  # distinct name lists kept; a publisher that renames every message is unusual

    def __init__(self, expected: Sequence[str], what: str) -> None:
        self.expected = tuple(expected)
        self.what = what
        self._cache: dict[tuple[str, ...], tuple[int, ...]] = {}

    def resolve(self, got: tuple[str, ...]) -> tuple[int, ...]:
        """Uncached: each expected name's first index in `got`; a missing one raises MessageFieldError."""
        where: dict[str, int] = {}
        for j, n in enumerate(got):
            where.setdefault(n, j)
        missing = [n for n in self.expected if n not in where]
        if missing:
            listed = ", ".join(map(repr, got[:20])) + (", ..." if len(got) > 20 else "")
            raise MessageFieldError(
                f"{self.what}: joint {missing[0]!r} missing from the message's names [{listed}]"
                + (f" (also missing: {', '.join(map(repr, missing[1:]))})" if len(missing) > 1 else "")
                + ": the publisher does not publish what the task spec names")
        return tuple(where[n] for n in self.expected)

    def indices(self, got: Sequence[str]) -> tuple[int, ...]:
        """Each expected name's index in the name list `got` (cached per distinct list)."""
        key = got if isinstance(got, tuple) else tuple(got)
        found = self._cache.get(key)
        if found is None:
            found = self.resolve(key)
            if len(self._cache) >= self.MAX_CACHED:
                self._cache.clear()
            self._cache[key] = found
        return found


def named_index_checks(fields: Sequence[str], names: Sequence[str] | None) -> list[tuple[int, int, str]]:
    """For fields ending in `x[i]` (JointState `position[i]`, JointTrajectory `points[0].positions[i]`)
    with expected names: (field number, i, expected name)."""
    if names is None:
        return []
    checks = []
    for k, (path, expected) in enumerate(zip(fields, names, strict=True)):
        index = parse_field_path(path)[-1][1]
        if index is not None:
            checks.append((k, index, expected))
    return checks


def with_index(path: str, j: int) -> str:
    """`path` with its last index replaced by `j`: where a named entry sits in this message."""
    return f"{path[: path.rindex('[')]}[{j}]"


def name_array(msg_or_cls: Any) -> str | None:
    """The attribute naming a message's array entries: JointState `name`, JointTrajectory `joint_names`."""
    for key in ("name", "joint_names"):
        if hasattr(msg_or_cls, key):
            return key
    return None
