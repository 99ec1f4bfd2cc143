"""Command-line flags derived from a dataclass config, so each setting is declared once.

A field's help text and choices live in its `field(metadata={"help": ..., "choices": ...})`; the flag
is the field name with dashes (`pretrain_rate` -> `--pretrain-rate`) unless metadata "flag" names it,
its type and default are the field's. Booleans get `--x / --no-x`, lists take one or more values.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"config field {f.name} needs a default to become a flag")


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """One flag per field of the dataclass `cls` (except `skip` and fields with metadata cli=False)."""
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.metadata.get("cli", True):
            continue
        default = _default(f)
        flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
        kw: dict[str, Any] = {"default": default, "dest": f.name, "help": f.metadata.get("help", "")}
        if f.metadata.get("choices"):
            kw["choices"] = f.metadata["choices"]
        if isinstance(default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        elif isinstance(default, (list, tuple)):
            item = type(default[0]) if default else str
            parser.add_argument(flag, nargs="+", type=item, **kw)
        else:
            kw["help"] += f" (default: {default})" if kw["help"] else f"default: {default}"
            parser.add_argument(flag, type=type(default), **kw)


def config_from_args(cls: type[T], args: argparse.Namespace, **overrides: Any) -> T:
    """The dataclass `cls` filled from parsed flags (fields without a flag keep their defaults)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    values.update(overrides)
    return cls(**values)
