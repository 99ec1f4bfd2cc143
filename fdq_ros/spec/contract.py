"""Does a policy match a task spec: the check every deployment makes before its first command."""

from __future__ import annotations

from typing import Any

import numpy as np
import yaml

from fdq_core.errors import FdqError
from fdq_core.safe_yaml import load_yaml
from fdq_ros.spec.task_spec import TaskSpec, parse_task_spec


class PolicyMismatchError(FdqError, ValueError):
    """The task spec does not describe the observation/action the policy was trained on."""


def spec_from_metadata(meta: dict[str, Any], source: str) -> TaskSpec | None:
    """The task spec embedded in an exported policy's metadata (None if it has none)."""
    text = meta.get("task_spec")
    if not text:
        return None

    data = load_yaml(text, f"{source}: its embedded task spec") if isinstance(text, str) else text
    return parse_task_spec(data, source=f"{source} (embedded task spec)")


def check_policy_matches_spec(meta: dict[str, Any], spec: TaskSpec, policy_path: str) -> None:
    """Raise PolicyMismatchError naming both sides if the spec is not the one the policy was trained on."""
    where = f"policy {policy_path} and task spec {spec.source} ({spec.name})"
    problems = []
    if int(meta.get("obs_dim", -1)) != spec.obs_dim:
        problems.append(f"observation has {meta.get('obs_dim')} values in the policy, {spec.obs_dim} in the spec")
    if int(meta.get("act_dim", -1)) != spec.act_dim:
        problems.append(f"action has {meta.get('act_dim')} values in the policy, {spec.act_dim} in the spec")
    names = meta.get("feature_names")
    if names is not None and list(names) != spec.feature_names:
        diff = [(i, a, b) for i, (a, b) in enumerate(zip(names, spec.feature_names, strict=False)) if a != b]
        first = f"; first difference at [{diff[0][0]}]: policy {diff[0][1]!r} vs spec {diff[0][2]!r}" if diff else ""
        problems.append(f"feature names differ (policy: {len(names)}, spec: {len(spec.feature_names)}){first}")
    fp = meta.get("task_spec_fingerprint")
    trained = _embedded_spec(meta, policy_path)
    if not fp and trained is not None:
        # A spec embedded without its fingerprint (fdq-train reading a robomimic file onto a spec:
        # fdq_core does not parse specs): the spec is the policy's record, so its fingerprint is.
        fp = trained.fingerprint()
    if fp and not problems and fp != spec.fingerprint():
        # The same contract under today's fingerprint rule (a fingerprint written by an older
        # release): the embedded spec is the policy's own record, and it matches.
        if trained is None or trained.fingerprint() != spec.fingerprint():
            changed = contract_differences(trained, spec) if trained is not None else []
            problems.append(f"task spec fingerprint differs (policy {fp[:12]}, spec {spec.fingerprint()[:12]}): "
                            + ("; ".join(changed) if changed else
                               "topics, types, fields, bounds or control rate changed"))
    if trained is not None and not problems:
        problems += names_differences(trained, spec)
    if problems:
        raise PolicyMismatchError(f"{where} do not match: " + "; ".join(problems)
                                  + " -> use the task spec the policy was trained with (leave `task` empty to "
                                    "use the one embedded in the policy) or retrain")



def names_differences(trained: TaskSpec, spec: TaskSpec) -> list[str]:
    """The joint names (a feature's or command part's `names`, read by name) that differ from the
    trained spec's: the fingerprint leaves them out (older policies keep theirs), yet a renamed or
    swapped joint feeds the policy another joint's value, or sends its command to another joint."""
    out = []
    pairs = [(f"observation {a.name}", a.names, b.names) for a, b in zip(trained.observation, spec.observation,
                                                                          strict=False)]
    pairs += [(f"command part {a.name or a.topic}", a.names, b.names)
              for a, b in zip(trained.command.parts, spec.command.parts, strict=False)]
    for what, ours, theirs in pairs:
        if ours is not None and theirs is not None and tuple(ours) != tuple(theirs):
            out.append(f"{what}: joint names {list(theirs)} in the spec, {list(ours)} in the policy")
    return out


def _embedded_spec(meta: dict[str, Any], source: str) -> TaskSpec | None:
    """The policy's embedded spec, or None if it has none or it no longer parses."""
    try:
        return spec_from_metadata(meta, source)
    except (FdqError, ValueError, yaml.YAMLError):
        return None


def contract_differences(trained: TaskSpec, spec: TaskSpec) -> list[str]:
    """What differs between the spec a policy was trained on and `spec`, in the fingerprint's terms
    (control rate, command topic/type/fields/bounds, observation topics/types/fields)."""
    out = []
    if trained.control_rate_hz != spec.control_rate_hz:
        out.append(f"control rate {trained.control_rate_hz:g} Hz in the policy, {spec.control_rate_hz:g} Hz in the spec")
    a, b = trained.command, spec.command
    if len(a.parts) != len(b.parts):
        out.append(f"command parts {[p.topic for p in a.parts]} in the policy, {[p.topic for p in b.parts]} in the spec")
    for k, (pa, pb) in enumerate(zip(a.parts, b.parts, strict=False)):
        name = "command" if len(a.parts) == 1 else f"command part {k} ({pb.name})"
        for what, x, y in (("topic", pa.topic, pb.topic), ("type", pa.type, pb.type),
                           ("fields", list(pa.fields), list(pb.fields))):
            if x != y:
                out.append(f"{name} {what} {x} in the policy, {y} in the spec")
    if a.low.shape != b.low.shape or not (np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high)):
        out.append(f"command bounds [{a.low.min():g}, {a.high.max():g}] in the policy, "
                   f"[{b.low.min():g}, {b.high.max():g}] in the spec")
    obs_a = [(f.topic, f.type, list(f.fields)) for f in trained.observation]
    obs_b = [(f.topic, f.type, list(f.fields)) for f in spec.observation]
    for i, (fa, fb) in enumerate(zip(obs_a, obs_b, strict=False)):
        if fa != fb:
            what = "topic" if fa[0] != fb[0] else "type" if fa[1] != fb[1] else "fields"
            k = {"topic": 0, "type": 1, "fields": 2}[what]
            out.append(f"observation feature {i} {what} {fa[k]} in the policy, {fb[k]} in the spec")
            break
    if len(obs_a) != len(obs_b):
        out.append(f"{len(obs_a)} observation features in the policy, {len(obs_b)} in the spec")
    return out
