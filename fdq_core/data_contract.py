"""What a training run records of the dataset it trains on: the task contract its exported policies
carry, the command bounds they export with, and the dataset file (path and content hash). Used by
fdq_core/training.py (and importable from there, as before).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fdq_core.safe_yaml import load_yaml


def dataset_contract(attrs: dict[str, Any]) -> dict[str, Any]:
    """The task contract a converted dataset carries, as policy metadata: the task name, its spec (YAML
    text) and the spec's fingerprint. Why: a policy must deploy on exactly the topics, fields, bounds
    and rate its data came from, and the policy node refuses any other spec by this fingerprint.
    Plain data here (fdq_core knows no ROS); fdq_ros.spec.contract parses and checks it. Empty for a
    dataset without a spec (D4RL or robomimic files)."""
    units = _action_units(attrs)
    spec = _attrs_spec(attrs)
    if not isinstance(spec, dict):
        return units
    out: dict[str, Any] = {**units, "task_spec": yaml.safe_dump(spec, sort_keys=False)}
    if spec.get("name"):
        out["task"] = str(spec["name"])
    if attrs.get("task_fingerprint"):
        out["task_spec_fingerprint"] = str(attrs["task_fingerprint"])
    return out


def _action_units(attrs: dict[str, Any]) -> dict[str, Any]:
    """A dataset whose reader rescaled its actions into [-1, 1] (Minari, LeRobot: attrs action_low /
    action_high): the policy acts in [-1, 1] as the gym evaluators step it, and its file says how to
    map that back to the dataset's units for a deployment without fdq."""
    if "action_low" not in attrs or "action_high" not in attrs:
        return {}
    low, high = (np.asarray(attrs[k], float).reshape(-1).tolist() for k in ("action_low", "action_high"))
    return {"action_units": {"low": low, "high": high,
                             "map": "command = low + (policy output + 1) / 2 * (high - low), per axis"}}


def _attrs_spec(attrs: dict[str, Any]) -> Any:
    """The task spec a dataset's attributes carry, as plain data (YAML text parsed within the budget
    of fdq_core.safe_yaml: a dataset is somebody else's file)."""
    spec = attrs.get("task_spec_dict") or attrs.get("task_spec")
    return load_yaml(spec, "the dataset's task spec") if isinstance(spec, str) else spec


def contract_action_bounds(attrs: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-axis (low, high) command bounds of the dataset's task spec (its command, or its parts in
    action order), as the trainer trains and exports with (fdq_core.action_bounds); None without a spec
    or bounds."""
    spec = _attrs_spec(attrs)
    command = spec.get("command") if isinstance(spec, dict) else None
    parts = command if isinstance(command, list) else [command]
    lows: list[np.ndarray] = []
    highs: list[np.ndarray] = []
    for part in parts:
        if not isinstance(part, dict) or "low" not in part or "high" not in part:
            return None
        try:
            dim = len(part["fields"]) if isinstance(part.get("fields"), list) else int(part.get("dim", 1))
            lows.append(np.broadcast_to(np.asarray(part["low"], float), (dim,)))
            highs.append(np.broadcast_to(np.asarray(part["high"], float), (dim,)))
        except (TypeError, ValueError):
            return None
    return np.concatenate(lows), np.concatenate(highs)


def dataset_source(path: Any) -> dict[str, str]:
    """The dataset file a run trains on, for config.yaml and summary.json: its path and content hash
    (fdq_core.data.hdf5.dataset_content_sha256). Why: a run's record must name its data, not only the
    exported policy. A Minari dataset: its folder, and the sha256 of its main_data.hdf5; a LeRobot
    dataset: its folder, and the sha256 of its data files in order. Empty when
    no file is named (an in-memory dataset)."""
    from fdq_core.data import lerobot, minari
    from fdq_core.data.hdf5 import dataset_content_sha256, file_sha256

    if path and lerobot.is_lerobot(path):
        return {"path": str(path), "content_sha256": lerobot.content_sha256(path)}
    data = minari.data_dir(path) if path else None
    if data is not None:
        return {"path": str(data.parent), "content_sha256": file_sha256(data / minari.MAIN_FILE)}
    if not path or not Path(str(path)).is_file():
        return {}

    return {"path": str(path), "content_sha256": dataset_content_sha256(str(path))}
