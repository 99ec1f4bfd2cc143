"""Dataset files: our HDF5 (D4RL keys + self-describing attributes) and robomimic's layout (read)."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fdq_core.atomic import atomic_path
from fdq_core.data.dataset import ARRAY_KEYS, DatasetError, TransitionDataset

FORMAT_VERSION = 1
# Attributes stored as JSON text so any HDF5 tool shows them readably.
JSON_ATTRS = ("feature_names", "source_bags", "task_spec_dict", "extra")


def write_hdf5(path: str | os.PathLike, dataset: TransitionDataset, attrs: dict[str, Any] | None = None) -> Path:
    """Write atomically (temp file in the same folder, then rename): a crash never leaves a file that
    looks complete."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    all_attrs: dict[str, Any] = {**dataset.attrs, **(attrs or {})}
    all_attrs["feature_names"] = list(dataset.feature_names)
    all_attrs["fdq_format_version"] = FORMAT_VERSION
    all_attrs["obs_dim"] = dataset.obs_dim
    all_attrs["act_dim"] = dataset.act_dim
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for key in ARRAY_KEYS:
            f.create_dataset(key, data=getattr(dataset, key), compression="gzip", compression_opts=4)
        for key, value in all_attrs.items():
            if key in JSON_ATTRS or isinstance(value, (dict, list, tuple)):
                value = json.dumps(value)
            elif value is None:
                value = "null"
            f.attrs[key] = value
    return path


def _decode_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_hdf5(path: str | os.PathLike) -> TransitionDataset:
    """Read our format, or robomimic's (detected by its `data/demo_*` groups)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"dataset file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path} is not a readable HDF5 file ({e}); was it fully written?") from e
    with f:
        if "data" in f and isinstance(f["data"], h5py.Group) and "observations" not in f:
            return _read_robomimic(f, path)
        missing = [k for k in ARRAY_KEYS if k not in f]
        if missing:
            raise DatasetError(
                f"{path} lacks the D4RL key(s) {missing} (has {sorted(f.keys())}); "
                "expected observations, actions, rewards, next_observations, terminals, timeouts"
            )
        arrays = {k: f[k][()] for k in ARRAY_KEYS}
        attrs = {k: _decode_attr(v) for k, v in f.attrs.items()}
    feature_names = attrs.pop("feature_names", []) or []
    try:
        return TransitionDataset(**arrays, feature_names=list(feature_names), attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


# robomimic's low-dim observation keys in the order its configs list them.
ROBOMIMIC_DEFAULT_OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


def _read_robomimic(f: h5py.File, path: Path, obs_keys: Sequence[str] | None = None) -> TransitionDataset:
    """robomimic layout: data/demo_N/{obs/<key>, next_obs/<key>, actions, rewards, dones}."""
    demos = sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
    if not demos:
        raise DatasetError(f"{path}: robomimic file has no data/demo_* groups")
    first = f["data"][demos[0]]
    keys = list(obs_keys or [k for k in ROBOMIMIC_DEFAULT_OBS_KEYS if k in first["obs"]])
    if not keys:
        raise DatasetError(
            f"{path}: none of the low-dim keys {ROBOMIMIC_DEFAULT_OBS_KEYS} in data/{demos[0]}/obs "
            f"(has {sorted(first['obs'].keys())})"
        )
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ARRAY_KEYS}
    for name in demos:
        demo = f["data"][name]
        for group in ("obs", "next_obs"):
            absent = [k for k in keys if k not in demo[group]]
            if absent:
                raise DatasetError(f"{path}: data/{name}/{group} lacks {absent}")
        obs = np.concatenate([demo["obs"][k][()].reshape(len(demo["actions"]), -1) for k in keys], 1)
        nxt = np.concatenate([demo["next_obs"][k][()].reshape(len(demo["actions"]), -1) for k in keys], 1)
        dones = demo["dones"][()].astype(bool)
        timeouts = np.zeros_like(dones)
        if not dones[-1]:
            timeouts[-1] = True  # demo cut at its end without a task end: truncation
        parts["observations"].append(obs)
        parts["next_observations"].append(nxt)
        parts["actions"].append(demo["actions"][()])
        parts["rewards"].append(demo["rewards"][()])
        parts["terminals"].append(dones)
        parts["timeouts"].append(timeouts)
    feature_names = []
    for k in keys:
        width = int(np.prod(first["obs"][k].shape[1:]))
        feature_names += [f"{k}[{i}]" for i in range(width)]
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    attrs = {"source": str(path), "source_format": "robomimic", "robomimic_obs_keys": keys}
    try:
        return TransitionDataset(**arrays, feature_names=feature_names, attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def read_robomimic(path: str | os.PathLike, obs_keys: Sequence[str] | None = None) -> TransitionDataset:
    """Read a robomimic file with a chosen list of low-dim observation keys."""
    with h5py.File(path, "r") as f:
        return _read_robomimic(f, Path(path), obs_keys)
