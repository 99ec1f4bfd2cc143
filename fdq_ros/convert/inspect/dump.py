"""The draft as data, and the one small dumper that writes it as commented YAML.

The draft is a list of nodes: entries (a key and a value, or an item of a sequence, with an optional
trailing comment; a value is a scalar, a flow list / mapping, or a nested block of nodes), comment
lines and blank lines. PyYAML cannot write comments, and the draft is mostly comments, so the draft
(fdq_ros.convert.inspect.draft) describes what to write and this module alone decides how it looks.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


class Quoted(str):
    """A string written as a JSON (so YAML) double-quoted scalar; a plain `str` is written as is."""

    __slots__ = ()


@dataclass(frozen=True)
class Verbatim:
    """A scalar written as exactly this text (a number in a format of its own)."""

    text: str


@dataclass
class Entry:
    """`key: value   # comment`, or with `key` None an item of a sequence (`- value`). With `block`
    the value is a nested block of nodes (for a sequence item: its first line goes after the dash).
    `commented_out`: written as comment lines (an example the user may enable)."""

    key: str | None
    value: Any = None
    comment: str = ""
    block: list[Node] | None = None
    commented_out: bool = False


@dataclass
class Comment:
    """A comment line (`# text`) at the indentation of the block it stands in."""

    text: str


@dataclass
class Blank:
    """An empty line."""


Node = Entry | Comment | Blank


def num(x: float) -> str:
    """A float YAML reads back as a float (PyYAML takes `1e-05` for a string): fixed point."""
    text = f"{x:.6f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def scalar(v: Any) -> str:
    """One value as YAML text: strings plain (Quoted: quoted), floats fixed point, lists as JSON
    flow lists, dicts as flow mappings."""
    if isinstance(v, Verbatim):
        return v.text
    if isinstance(v, Quoted):
        return json.dumps(str(v))
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return num(v)
    if isinstance(v, list):
        return json.dumps(v)
    if isinstance(v, dict):
        return flow(v)
    return str(v)


def flow(d: dict[str, Any]) -> str:
    """A flow mapping: `{key: value, ...}`."""
    return "{" + ", ".join(f"{k}: {scalar(v)}" for k, v in d.items()) + "}"


def dump(nodes: Sequence[Node]) -> str:
    """The YAML text of a document of nodes."""
    return "\n".join(_lines(nodes, 0)) + "\n"


def _lines(nodes: Sequence[Node], indent: int) -> list[str]:
    pad = " " * indent
    out: list[str] = []
    for n in nodes:
        if isinstance(n, Blank):
            out.append("")
        elif isinstance(n, Comment):
            out.append(f"{pad}# {n.text}")
        else:
            lines = _entry(n, indent)
            out += [pad + "# " + line[indent:] for line in lines] if n.commented_out else lines
    return out


def _entry(e: Entry, indent: int) -> list[str]:
    pad = " " * indent
    tail = f"   # {e.comment}" if e.comment else ""
    if e.block is None:
        head = "- " if e.key is None else f"{e.key}: "
        return [f"{pad}{head}{scalar(e.value)}{tail}"]
    if e.key is not None:
        return [f"{pad}{e.key}:{tail}", *_lines(e.block, indent + 2)]
    inner = _lines(e.block, indent + 2)  # a sequence item's block: its first line after the dash
    return [f"{pad}- {inner[0][indent + 2:]}", *inner[1:]] if inner else [f"{pad}-{tail}"]
