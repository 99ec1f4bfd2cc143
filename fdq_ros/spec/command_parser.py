"""`command` of a task spec: one mapping (the one-topic form) or a list of parts, one per command
topic (docs/task_spec.md, "Commands over several topics"): each part's topic, type, fields, bounds,
safe command, aggregation, names and axis names; `alignment.step_part`."""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from fdq_ros.spec.spec_context import MAX_INT_FLOAT, Ctx, frame_id_for, names_for
from fdq_ros.spec.spec_types import AlignmentSpec, CommandPart, CommandSpec, FeatureSpec

__all__ = ["AGGREGATES", "parse_command"]

AGGREGATES = ("latest", "mean", "sum")
_PART_KEYS = {"name", "topic", "type", "fields", "names", "axes", "dim", "low", "high", "safe_command", "aggregate",
              "frame_id"}
_PART_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


def _vector(ctx: Ctx, value: Any, dim: int, entry: str) -> np.ndarray:
    if any(isinstance(v, int) and abs(v) > MAX_INT_FLOAT for v in (value if isinstance(value, list) else [value])):
        raise ctx.fail(entry, "holds a number too large for a float", f"give bounds within +-{MAX_INT_FLOAT:.3g}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        arr = np.full(dim, float(value))
    elif isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        if len(value) != dim:
            raise ctx.fail(entry, f"has {len(value)} values but the command has {dim} fields",
                           f"give one number or {dim} numbers")
        arr = np.asarray(value, dtype=np.float64)
    else:
        raise ctx.fail(entry, f"expected a number or a list of {dim} numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ctx.fail(entry, f"must be finite, got {value!r}")
    return arr


def _aggregate(ctx: Ctx, value: str | list, dim: int, entry: str = "command.aggregate") -> str | tuple[str, ...]:
    """`command.aggregate`: one mode for the whole command, or mean / sum per axis (a list of `dim`)."""
    modes = [value] if isinstance(value, str) else value
    if isinstance(value, list) and len(value) != dim:
        raise ctx.fail(entry, f"has {len(value)} entries but the command has {dim} fields",
                       f"give one of {AGGREGATES}, or one of mean / sum per field")
    for m in modes:
        if m not in AGGREGATES:
            raise ctx.fail(entry, f"is {m!r}", f"use one of {AGGREGATES}")
    if len(set(modes)) > 1 and "latest" in modes:
        raise ctx.fail(entry, f"{modes} mixes latest with mean / sum: latest takes a whole command "
                       "(the one in force at the step)", "per axis give mean or sum (e.g. sum for delta axes, "
                       "mean for an absolute gripper)")
    return modes[0] if len(set(modes)) == 1 else tuple(modes)


def parse_command(ctx: Ctx, data: dict[str, Any], features: list[FeatureSpec],
                   alignment: AlignmentSpec) -> CommandSpec:
    """`command`: one mapping (the one-topic form) or a list of parts, one per command topic (an arm
    and a gripper on topics of their own); the action is the parts' fields in list order."""
    c = data.get("command")
    if c is None:
        raise ctx.fail("command", "missing", "add it (see docs/task_spec.md)")
    legacy = isinstance(c, dict)
    if not legacy and not isinstance(c, list):
        raise ctx.fail("command", f"expected a mapping (one command topic) or a list of parts (one per topic), "
                       f"got {type(c).__name__}", "see docs/task_spec.md, 'Commands over several topics'")
    blocks = [c] if legacy else c
    if not blocks:
        raise ctx.fail("command", "is an empty list", "list one part per command topic")
    observed = {f.topic for f in features}
    parts: list[CommandPart] = []
    for i, block in enumerate(blocks):
        part = _command_part(ctx, block, "command" if legacy else f"command[{i}]", legacy, sum(p.dim for p in parts),
                             observed, alignment)
        if part.name in {p.name for p in parts}:
            raise ctx.fail(f"command[{i}].name", f"{part.name!r} repeats", "give each part its own name")
        if part.topic in {p.topic for p in parts}:
            raise ctx.fail(f"command[{i}] ({part.name}).topic",
                           f"{part.topic} is already command[{[p.topic for p in parts].index(part.topic)}]'s",
                           "one topic per part (list a topic's axes in one part)")
        parts.append(part)
    return CommandSpec(tuple(parts), _step_part(ctx, data, parts), legacy)


def _step_part(ctx: Ctx, data: dict[str, Any], parts: list[CommandPart]) -> int:
    """`alignment.step_part`: the part whose messages make the steps (default: the first)."""
    a = data.get("alignment") or {}
    given = a.get("step_part") if isinstance(a, dict) else None
    if given is None:
        return 0
    names = [p.name for p in parts]
    topics = [p.topic for p in parts]
    if given in names:
        return names.index(given)
    if given in topics:
        return topics.index(given)
    raise ctx.fail("alignment.step_part", f"{given!r} is no command part", f"use one of {names}")


def _command_part(ctx: Ctx, c: Any, entry: str, legacy: bool, start: int, observed: set[str],
                  alignment: AlignmentSpec) -> CommandPart:
    """One command part: topic, type, fields, bounds, safe command, aggregation, names and axes."""
    if not isinstance(c, dict):
        raise ctx.fail(entry, f"expected a mapping (name, topic, type, fields, low, high), got {c!r}")
    allowed = _PART_KEYS - ({"name"} if legacy else set())
    extra = set(c) - allowed
    if extra:
        raise ctx.fail(entry, f"unknown key(s) {sorted(extra)}", f"a command part takes {', '.join(sorted(allowed))}")
    name = "command" if legacy else ctx.get(c, "name", entry, str)
    if not _PART_NAME.fullmatch(name):
        raise ctx.fail(f"{entry}.name", f"{name!r} is not a part name", "letters, digits and _, e.g. arm, gripper")
    entry = entry if legacy else f"{entry} ({name})"
    ctopic = ctx.topic(ctx.get(c, "topic", entry, str), f"{entry}.topic")
    ctype = ctx.msgtype(ctx.get(c, "type", entry, str), f"{entry}.type")
    if ctopic in observed:
        raise ctx.fail(f"{entry}.topic", f"{ctopic} is also an observation topic", "give the command its own topic")
    ctx.claim(ctopic, ctype, f"{entry}.type")
    cfields = ctx.get(c, "fields", entry, list)
    if not cfields:
        raise ctx.fail(f"{entry}.fields", "is empty", "list one field path per action axis")
    for j, p in enumerate(cfields):
        ctx.path(ctype, p, f"{entry}.fields[{j}]")
    if len(set(cfields)) != len(cfields):
        raise ctx.fail(f"{entry}.fields", f"repeat a field: {cfields}", "one field per axis")
    if "dim" in c and c["dim"] != len(cfields):
        raise ctx.fail(f"{entry}.dim", f"says {c['dim']} but {len(cfields)} fields are listed")
    cdim = len(cfields)
    low = _vector(ctx, ctx.get(c, "low", entry, (int, float, list)), cdim, f"{entry}.low")
    high = _vector(ctx, ctx.get(c, "high", entry, (int, float, list)), cdim, f"{entry}.high")
    if np.any(low >= high):
        raise ctx.fail(f"{entry}.low/high", f"low must be < high on every axis (low={low.tolist()}, "
                       f"high={high.tolist()})", "swap or fix the bounds")
    safe = _vector(ctx, ctx.get(c, "safe_command", entry, (int, float, list), 0.0), cdim, f"{entry}.safe_command")
    if np.any(safe < low) or np.any(safe > high):
        raise ctx.fail(f"{entry}.safe_command", f"{safe.tolist()} is outside [low, high]",
                       "pick a safe command within the bounds")
    aggregate = _aggregate(ctx, ctx.get(c, "aggregate", entry, (str, list), "latest"), cdim, f"{entry}.aggregate")
    if aggregate != "latest" and alignment.step_source != "grid":
        raise ctx.fail(f"{entry}.aggregate", f"{aggregate if isinstance(aggregate, str) else 'mean / sum'} needs "
                       f"alignment.step_source: grid (with step_source: {alignment.step_source} every command "
                       "is a step of its own)", f"set alignment.step_source: grid, or {entry}.aggregate: latest")
    names = names_for(ctx, c, cfields, entry, ctype)
    axes = _axes(ctx, c, cfields, entry, name, names)
    frame_id = frame_id_for(ctx, c, entry, ctype)
    return CommandPart(name, ctopic, ctype, tuple(cfields), names, axes, low, high, safe, aggregate, start, frame_id)


def _axes(ctx: Ctx, c: dict[str, Any], fields: list[str], entry: str, part: str,
          names: tuple[str, ...] | None) -> tuple[str, ...]:
    """A part's axis names: `axes`, else its `names`, else from the field paths (`twist.linear.x` ->
    `linear_x`, a bare `data` -> the part's name, `data[2]` -> `<part>[2]`)."""
    given = c.get("axes")
    if given is not None:
        if not isinstance(given, list) or not all(isinstance(n, str) and n for n in given):
            raise ctx.fail(f"{entry}.axes", f"expected a list of names, got {given!r}")
        if len(given) != len(fields):
            raise ctx.fail(f"{entry}.axes", f"has {len(given)} names for {len(fields)} fields", "one name per field")
        if len(set(given)) != len(given):
            raise ctx.fail(f"{entry}.axes", f"names repeat: {given}")
        return tuple(given)
    if names is not None:
        return names
    out = []
    for path in fields:
        steps = path.split(".")
        last = steps[-1]
        index = re.fullmatch(r"[A-Za-z_]\w*\[(\d+)\]", last)
        if index:
            out.append(f"{part}[{index.group(1)}]")
        elif len(steps) == 1:
            out.append(part)
        else:
            out.append(f"{steps[-2].split('[')[0]}_{last}")
    if len(set(out)) != len(out):  # e.g. two paths ending alike: number them
        out = [f"{part}[{k}]" for k in range(len(fields))]
    return tuple(out)
