"""Command-line flags derived from a dataclass config, so each setting is declared once.

A field's help text is its comment in the class source (`total_steps: int = 100_000  # gradient-step
budget`), or `field(metadata={"help": ...})` where it needs more room; choices come from metadata
"choices". The flag is the field name with dashes (`pretrain_rate` -> `--pretrain-rate`) unless metadata
"flag" names it; metadata "aliases" adds older spellings that keep working; metadata "required" makes
the flag required; metadata "positional" makes it a positional argument (metadata "metavar" names
it, "nargs" overrides how many it takes: "+" for at least one). Type and default are the field's. Booleans get `--x / --no-x`, lists take one or more
values (numbers also comma-separated). The ROS side derives node
parameters from the same fields (fdq_ros.nodes.params.declare_config), under the field's own name.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import io
import textwrap
import tokenize
import typing
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def check_finite(config: Any) -> None:
    """ValueError naming the first float setting of a dataclass config that is NaN or infinite: such a
    value (`--reward-scale nan`) trains a NaN policy, so a config refuses it when it is made."""
    import math

    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{f.name} is {value}: give a finite number")


def field_default(f: dataclasses.Field) -> Any:
    """A field's default value (a fresh one for default_factory fields)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"config field {f.name} needs a default to become a flag or parameter")


@functools.cache
def field_help(cls: type) -> dict[str, str]:
    """Each field's comment in the source of `cls` and its dataclass bases: the comment on the field's
    line (plus comment-only lines that follow it before the next field), or, for a field without one,
    the comment-only lines just above it. Metadata "help" wins over the comment."""
    out: dict[str, str] = {}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):
        out.update(_comments_of(klass))
    for f in dataclasses.fields(cls):
        if f.metadata.get("help"):
            out[f.name] = f.metadata["help"]
    return out


def _comments_of(klass: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(klass))
    except (OSError, TypeError):  # no source (e.g. a class made at run time): no comments
        return {}
    body = ast.parse(source).body[0]
    fields = [(n.target.id, n.lineno, n.end_lineno or n.lineno) for n in getattr(body, "body", [])
              if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)]
    trailing: dict[int, str] = {}
    alone: dict[int, str] = {}
    lines = source.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#").strip()
            row = tok.start[0]
            (alone if lines[row - 1].lstrip().startswith("#") else trailing)[row] = text
    out: dict[str, list[str]] = {}
    for k, (name, start, end) in enumerate(fields):
        own = [trailing[r] for r in range(start, end + 1) if r in trailing]
        if not own:  # the comment block right above the field
            above: list[str] = []
            r = start - 1
            while r in alone:
                above.insert(0, alone[r])
                r -= 1
            own = above
        nxt_start = fields[k + 1][1] if k + 1 < len(fields) else len(lines) + 1
        nxt_has_own = k + 1 < len(fields) and any(r in trailing for r in range(fields[k + 1][1], fields[k + 1][2] + 1))
        if own and nxt_has_own:  # comment-only lines before a field that has its own: our continuation
            own += [alone[r] for r in range(end + 1, nxt_start) if r in alone]
        out[name] = own
    return {name: " ".join(parts) for name, parts in out.items() if parts}


def field_type(cls: type, f: dataclasses.Field) -> Any:
    """The field's annotated type (resolved), for flags and parameters of the right kind."""
    return typing.get_type_hints(cls).get(f.name, type(field_default(f)))


def is_bool(tp: Any, default: Any) -> bool:
    """A yes/no field: bool, or `bool | None` (None: not given, so the config resolves it itself)."""
    return tp is bool or isinstance(default, bool) or set(typing.get_args(tp)) == {bool, type(None)}


def _item_type(tp: Any, default: Any) -> type:
    args = [a for a in typing.get_args(tp) if a is not Ellipsis]
    if args and isinstance(args[0], type):
        return args[0]
    return type(default[0]) if default else str


class _NumberList(argparse.Action):
    """A list of numbers given space- or comma-separated (`--levels 2 1 0.6` or `--levels 2,1,0.6`)."""

    def __init__(self, *args: Any, item: type = float, **kwargs: Any) -> None:
        self.item = item
        super().__init__(*args, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        out = []
        for token in values:
            for part in str(token).split(","):
                try:
                    out.append(self.item(part))
                except ValueError:
                    parser.error(f"{option_string}: {part!r} is not a number (give them space- or comma-separated)")
        setattr(namespace, self.dest, out)


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = (),
                         choices: dict[str, list[Any]] | None = None,
                         aliases: dict[str, list[str]] | None = None) -> None:
    """One flag per field of the dataclass `cls` (except `skip` and fields with metadata cli=False).
    `choices` / `aliases` by field name add to (or stand in for) the fields' metadata, for a config
    class that belongs to a package the CLI should not reach into."""
    helps = field_help(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.metadata.get("cli", True):
            continue
        default = field_default(f)
        tp = field_type(cls, f)
        flags = [f.metadata.get("flag") or "--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ()),
                 *(aliases or {}).get(f.name, ())]
        kw: dict[str, Any] = {"default": default, "dest": f.name, "help": helps.get(f.name, "").replace("%", "%%")}
        if f.metadata.get("positional"):  # a positional argument (a list: any number of them)
            kw.pop("dest")
            nargs = f.metadata.get("nargs", "*" if isinstance(default, (list, tuple)) else None)
            parser.add_argument(f.name, nargs=nargs,
                                metavar=f.metadata.get("metavar", f.name.upper()), **kw)
            continue
        if (choices or {}).get(f.name) or f.metadata.get("choices"):
            kw["choices"] = (choices or {}).get(f.name) or f.metadata["choices"]
        if f.metadata.get("required"):
            kw["required"] = True
        if is_bool(tp, default):
            parser.add_argument(*flags, action=argparse.BooleanOptionalAction, **kw)
        elif isinstance(default, (list, tuple)) and _item_type(tp, default) in (int, float):
            parser.add_argument(*flags, nargs="+", action=_NumberList, item=_item_type(tp, default), **kw)
        elif isinstance(default, (list, tuple)):
            parser.add_argument(*flags, nargs="+", type=_item_type(tp, default), **kw)
        elif isinstance(default, dict):
            raise TypeError(f"config field {f.name} is a dict: skip it and give it its own flag")
        else:
            if default != "":  # %(default)s: what the parser holds, after a tool's own set_defaults too
                kw["help"] += " (default: %(default)s)" if kw["help"] else "default: %(default)s"
            parser.add_argument(*flags, type=tp if tp in (int, float, str) else type(default), **kw)


def config_from_args(cls: type[T], args: argparse.Namespace, **overrides: Any) -> T:
    """The dataclass `cls` filled from parsed flags (fields without a flag keep their defaults)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    values.update(overrides)
    return cls(**values)


def _markdown_value(value: Any) -> str:
    """A default as a ROS parameter file spells it."""
    if value is None:
        return "not set"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_markdown_value(v) for v in value) + "]"
    if value == "":
        return '""'
    return str(value)


def markdown_table(cls: type, skip: tuple[str, ...] = ()) -> str:
    """The settings of the dataclass `cls` as a Markdown table (name, default, meaning): what the docs
    show, generated from the fields so that it cannot drift (test/project/test_docs_parameters.py)."""
    helps = field_help(cls)
    lines = ["| parameter | default | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        meaning = helps.get(f.name, "").replace("|", "\\|")
        choices = f.metadata.get("choices")
        if choices and not all(c in meaning for c in choices):
            meaning += f" (one of: {', '.join(map(str, choices))})"
        lines.append(f"| {f.name} | {_markdown_value(field_default(f))} | {meaning} |")
    return "\n".join(lines)
