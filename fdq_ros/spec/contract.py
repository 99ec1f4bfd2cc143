"""Does a policy match a task spec: the check every deployment makes before its first command."""

from __future__ import annotations

from typing import Any

import yaml

from fdq_core.errors import FdqError
from fdq_ros.spec.task_spec import TaskSpec, parse_task_spec


class PolicyMismatchError(FdqError, ValueError):
    """The task spec does not describe the observation/action the policy was trained on."""


def spec_from_metadata(meta: dict[str, Any], source: str) -> TaskSpec | None:
    """The task spec embedded in an exported policy's metadata (None if it has none)."""
    text = meta.get("task_spec")
    if not text:
        return None

    data = yaml.safe_load(text) if isinstance(text, str) else text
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
    if fp and not problems and fp != spec.fingerprint():
        problems.append(f"task spec fingerprint differs (policy {fp[:12]}, spec {spec.fingerprint()[:12]}): "
                        "topics, types, fields, bounds or control rate changed")
    if problems:
        raise PolicyMismatchError(f"{where} do not match: " + "; ".join(problems)
                                  + " -> use the task spec the policy was trained with (leave `task` empty to "
                                    "use the one embedded in the policy) or retrain")

