"""Minari datasets (Farama's maintained successor of D4RL), read and written in Minari's own layout.

A Minari dataset is a folder `<root>/<dataset_id>/data/` holding `metadata.json` (the dataset id,
Minari's format version, the serialised observation and action spaces, the gymnasium EnvSpec of the
env that made it, totals) and `main_data.hdf5` with one `episode_<k>` group per episode:
`observations` (T + 1 rows: the first observation and every next one), `actions`, `rewards`,
`terminations` and `truncations` (T rows each), `infos`. `<root>` is $MINARI_DATASETS_PATH, else
~/.minari/datasets, as for Minari itself, so `minari.load_dataset(id)` finds what fdq writes.

Why fdq reads and writes the layout with h5py instead of calling the `minari` package: minari 0.5
requires numpy >= 2 and fdq pins numpy 1.26. The layout is checked against minari 0.5.4 itself
(test/core/test_minari_files.py: its DataCollector writes what fdq trains on, its loader reads what
fdq writes), in a venv of its own (scripts/venv.sh --with-minari).

Actions: fdq's policies act in [-1, 1]. A dataset whose action space is a Box with finite bounds
other than [-1, 1] is read rescaled into [-1, 1] (the bounds are kept in the attrs); the env an
evaluation recovers from the EnvSpec scales them back (fdq_core.envs.gym_tasks.TaskEnv).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fdq_core.data.dataset import DatasetError, TransitionDataset, episode_bounds
from fdq_core.data.hdf5 import decode_attr, encode_attr, json_safe, read_hdf5

MAIN_FILE = "main_data.hdf5"
METADATA_FILE = "metadata.json"
NAMESPACE_FILE = "namespace_metadata.json"
# The Minari format version fdq writes: the newest one whose layout the test checks fdq against.
FORMAT_VERSION = "0.5.4"
FDQ_KEY = "fdq"  # metadata.json: fdq's own attrs (feature names, task spec, ...); Minari ignores it


def datasets_root() -> Path:
    """Where Minari keeps its local datasets: $MINARI_DATASETS_PATH, else ~/.minari/datasets."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def data_dir(path: str | os.PathLike) -> Path | None:
    """The `data/` folder of the Minari dataset `path` names: the dataset folder, its data/ folder,
    or a dataset id under datasets_root(); None when `path` is none of those."""
    path = Path(path)
    candidates = [path, path / "data"]
    if not path.is_absolute() and not path.exists():
        candidates.append(datasets_root() / path / "data")
    for candidate in candidates:
        if (candidate / METADATA_FILE).is_file() and (candidate / MAIN_FILE).is_file():
            return candidate
    return None


def is_minari(path: str | os.PathLike) -> bool:
    return data_dir(path) is not None


def _box(space: Mapping[str, Any], what: str, where: Path) -> tuple[np.ndarray, np.ndarray]:
    if space.get("type") != "Box" or len(space.get("shape", [])) != 1:
        raise DatasetError(f"{where}: its {what} space is a {space.get('type')} of shape {space.get('shape')}; "
                           "fdq trains on flat Box spaces (a Dict of flat Boxes is concatenated): flatten it first")
    shape = tuple(space["shape"])
    return (np.broadcast_to(np.asarray(space["low"], np.float64), shape),
            np.broadcast_to(np.asarray(space["high"], np.float64), shape))


def _observation_keys(space: Mapping[str, Any], where: Path) -> list[tuple[str, int]]:
    """(key, width) of each part of the observation, in the space's order; [("", width)] for a Box."""
    if space.get("type") == "Dict":
        return [(key, int(np.prod(_box(sub, f"observation {key!r}", where)[0].shape)))
                for key, sub in space["subspaces"].items()]
    return [("", int(_box(space, "observation", where)[0].shape[0]))]


def read_minari(path: str | os.PathLike) -> TransitionDataset:
    """A Minari dataset as transitions: each episode's T steps, s' the next row of its observations,
    terminal = termination, timeout = truncation (and the last step of an episode that has neither)."""
    data = data_dir(path)
    if data is None:
        raise DatasetError(f"{path}: not a Minari dataset (no data/{METADATA_FILE} and data/{MAIN_FILE}); "
                           f"give its folder or its id under {datasets_root()}")
    meta = _metadata_json(data / METADATA_FILE)
    try:
        obs_space, act_space = json.loads(meta["observation_space"]), json.loads(meta["action_space"])
    except KeyError as e:
        raise DatasetError(f"{data / METADATA_FILE} has no {e.args[0]}: a Minari dataset written before 0.4 "
                           "(load it with minari and save it again)") from None
    except (TypeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{data / METADATA_FILE}: its observation_space or action_space is not a serialised "
                           f"space ({e})") from None
    keys = _observation_keys(obs_space, data)
    low, high = _box(act_space, "action", data)
    columns: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "next", "act", "rew", "term", "trunc")}
    try:
        with h5py.File(data / MAIN_FILE, "r") as f:
            names = sorted((n for n in f if n.startswith("episode_")), key=lambda n: int(n.split("_")[1]))
            for name in names:
                _read_episode(f[name], keys, columns, data / MAIN_FILE)
    except (OSError, RuntimeError) as e:  # h5py on a truncated or damaged file
        reason = " ".join(str(e).split())
        raise DatasetError(f"{data / MAIN_FILE} is not a readable HDF5 file ({reason}); was it fully written?") from None
    if not names:
        raise DatasetError(f"{data / MAIN_FILE} holds no episode_<k> group: nothing to train on")
    actions = np.concatenate(columns["act"]).astype(np.float64)
    attrs = _read_attrs(meta, data)
    if np.isfinite(low).all() and np.isfinite(high).all() and not (np.all(low == -1) and np.all(high == 1)):
        actions = 2.0 * (actions - low) / np.where(high > low, high - low, 1.0) - 1.0
        attrs.update(action_low=low.tolist(), action_high=high.tolist())
    terminals, timeouts = np.concatenate(columns["term"]), np.concatenate(columns["trunc"])
    features = attrs.pop("feature_names", None) or [
        f"{key}[{i}]" if key else f"obs[{i}]" for key, width in keys for i in range(width)]
    try:
        return TransitionDataset(observations=np.concatenate(columns["obs"]), actions=actions,
                                 rewards=np.concatenate(columns["rew"]), next_observations=np.concatenate(columns["next"]),
                                 terminals=terminals, timeouts=timeouts & ~terminals, feature_names=list(features),
                                 attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{data}: {e}") from None


def _metadata_json(path: Path) -> dict[str, Any]:
    """metadata.json as a dict, a file that is not one (cut short, hand-edited) refused naming it."""
    try:
        meta = json.loads(path.read_bytes())
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise DatasetError(f"{path} is not readable JSON ({e}); was it fully written?") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{path} holds a JSON {type(meta).__name__}, not Minari's metadata object")
    return meta


def _read_episode(group: h5py.Group, keys: list[tuple[str, int]], columns: dict[str, list[np.ndarray]],
                  where: Path) -> None:
    try:
        if keys[0][0]:
            parts = [np.asarray(group["observations"][key][()], np.float64).reshape(len(group["observations"][key]), -1)
                     for key, _ in keys]
            obs = np.concatenate(parts, axis=1)
        else:
            obs = np.asarray(group["observations"][()], np.float64).reshape(len(group["observations"]), -1)
        actions = np.asarray(group["actions"][()], np.float64)
        steps = len(actions)
        rewards, term, trunc = (np.asarray(group[k][()]).reshape(-1) for k in ("rewards", "terminations", "truncations"))
    except KeyError as e:
        raise DatasetError(f"{where}: {group.name} lacks {e}; a Minari episode has observations, actions, "
                           "rewards, terminations and truncations") from None
    if len(obs) != steps + 1 or not len(rewards) == len(term) == len(trunc) == steps:
        raise DatasetError(f"{where}: {group.name} has {len(obs)} observations for {steps} actions, "
                           f"{len(rewards)} rewards: a Minari episode has one observation more than actions")
    if steps == 0:
        return
    trunc = trunc.astype(bool).copy()
    if not (term[-1] or trunc[-1]):
        trunc[-1] = True  # an episode that stops with neither: it ends here, its last target bootstraps
    columns["obs"].append(obs[:-1])
    columns["next"].append(obs[1:])
    columns["act"].append(actions.reshape(steps, -1))
    columns["rew"].append(rewards.astype(np.float64))
    columns["term"].append(term.astype(bool))
    columns["trunc"].append(trunc)


def _read_attrs(meta: Mapping[str, Any], data: Path) -> dict[str, Any]:
    fdq = {k: decode_attr(v) for k, v in (meta.get(FDQ_KEY) or {}).items()}
    attrs = {**fdq, "source": str(data.parent), "source_format": "minari",
             "minari_dataset_id": meta.get("dataset_id", ""), "minari_version": meta.get("minari_version", "")}
    if meta.get("env_spec"):
        attrs["env_spec"] = meta["env_spec"]
    return attrs


# --- writing ----------------------------------------------------------------------------------------

def _space(low: np.ndarray, high: np.ndarray) -> str:
    return json.dumps({"type": "Box", "dtype": "float32", "shape": [len(low)],
                       "low": [float(v) for v in low], "high": [float(v) for v in high]})


def env_spec_json(env_id: str) -> str | None:
    """The gymnasium EnvSpec of `env_id` as Minari records it (None where gymnasium lacks the id)."""
    import gymnasium as gym

    from fdq_core.envs.gym_tasks import register

    try:
        register(env_id)
        return gym.spec(env_id).to_json()
    except (gym.error.Error, ImportError):
        return None


def write_minari(dataset: TransitionDataset, dataset_id: str, root: str | os.PathLike | None = None,
                 env_spec: str | None = None, description: str = "") -> Path:
    """`dataset` saved as the Minari dataset `dataset_id` under `root` (default datasets_root());
    returns its folder. The env spec: `env_spec`, else the one the dataset was read with, else the
    gymnasium spec of its env_id attr (fdq's D4RL-style datasets), else none. fdq's [-1, 1] actions
    are written in the action bounds the dataset was read with (its action_low/high attrs), else in the
    env's (as TaskEnv scales them), else as they are, so what Minari's loader reads is what the env takes."""
    from fdq_core.atomic import atomic_dir

    check_dataset_id(dataset_id)
    root = Path(root) if root is not None else datasets_root()
    target = root / dataset_id
    if target.exists():
        raise DatasetError(f"{target} exists already: give another dataset id (bump its -v<N>) or delete it")
    spec = env_spec or dataset.attrs.get("env_spec") or (
        env_spec_json(dataset.attrs["env_id"]) if dataset.attrs.get("env_id") else None)
    obs_bounds, act_bounds = _env_bounds(spec, dataset)
    if "action_low" in dataset.attrs:
        act_bounds = (np.asarray(dataset.attrs["action_low"], np.float64), np.asarray(dataset.attrs["action_high"], np.float64))
    low, high = act_bounds
    actions = low + (dataset.actions.astype(np.float64) + 1.0) * 0.5 * (high - low)
    bounds = list(episode_bounds(dataset))
    with atomic_dir(target) as stage:
        (stage / "data").mkdir(parents=True)
        with h5py.File(stage / "data" / MAIN_FILE, "w", track_order=True) as f:
            for k, (start, end) in enumerate(bounds):
                g = f.create_group(f"episode_{k}")
                g.attrs["id"], g.attrs["total_steps"] = k, end - start
                g["observations"] = np.concatenate([dataset.observations[start:end],
                                                    dataset.next_observations[end - 1:end]])
                g["actions"] = actions[start:end].astype(np.float32)
                g["rewards"] = dataset.rewards[start:end].astype(np.float64)
                g["terminations"] = dataset.terminals[start:end]
                g["truncations"] = dataset.timeouts[start:end] | ((np.arange(start, end) == end - 1)
                                                                  & ~dataset.terminals[start:end])
                g.create_group("infos")
        meta = _metadata(dataset, dataset_id, len(bounds), spec, description, obs_bounds, act_bounds)
        meta["dataset_size"] = round((stage / "data" / MAIN_FILE).stat().st_size / 1e6, 1)
        (stage / "data" / METADATA_FILE).write_text(json.dumps(meta))
    _namespaces(root, dataset_id)
    return target


def _env_bounds(spec: str | None, dataset: TransitionDataset) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(observation, action) Box bounds: the env's where its spec makes an env of the dataset's sizes
    (finite action bounds only), else unbounded observations and [-1, 1] actions."""
    obs = (np.full(dataset.obs_dim, -np.inf), np.full(dataset.obs_dim, np.inf))
    act = (np.full(dataset.act_dim, -1.0), np.full(dataset.act_dim, 1.0))
    if not spec:
        return obs, act
    from fdq_core.envs.gym_tasks import TaskEnv, TaskError, task_for_env_spec

    try:
        env = TaskEnv(task_for_env_spec(spec))
    except TaskError as e:
        raise DatasetError(f"the dataset's env: {e}") from None
    try:
        o = env.env.observation_space
        low, high = getattr(o, "low", None), getattr(o, "high", None)
        if low is not None and high is not None and np.shape(low) == (dataset.obs_dim,):
            obs = (np.asarray(low, np.float64), np.asarray(high, np.float64))
        if (env.act_dim, env.obs_dim) != (dataset.act_dim, dataset.obs_dim):
            raise DatasetError(f"the dataset has {dataset.obs_dim} observations and {dataset.act_dim} actions, its "
                               f"env {env.task.env_id} {env.obs_dim} and {env.act_dim}: give the env that made it")
        if np.isfinite(env.low).all() and np.isfinite(env.high).all():
            act = (env.low, env.high)
    finally:
        env.close()
    return obs, act


def _metadata(dataset: TransitionDataset, dataset_id: str, episodes: int, env_spec: str | None,
              description: str, obs_bounds: tuple[np.ndarray, np.ndarray],
              act_bounds: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    fdq = {k: encode_attr(k, v) for k, v in dataset.attrs.items()
           if k not in ("action_low", "action_high", "env_spec") and json_safe(v)}
    fdq["feature_names"] = encode_attr("feature_names", list(dataset.feature_names))
    meta: dict[str, Any] = {
        "dataset_id": dataset_id, "minari_version": FORMAT_VERSION, "data_format": "hdf5", "jpeg_encoding": False,
        "total_episodes": episodes, "total_steps": len(dataset),
        "observation_space": _space(*obs_bounds), "action_space": _space(*act_bounds),
        "algorithm_name": str(dataset.attrs.get("source", "fdq")), "author": ["fdq"],
        "description": description or f"written by fdq from {dataset.attrs.get('source', 'an fdq dataset')}",
        FDQ_KEY: fdq,
    }
    if env_spec:
        meta["env_spec"] = env_spec
    return meta


def check_dataset_id(dataset_id: str) -> None:
    """Minari's id form, `(namespace/)name-v<N>`, checked before anything is written."""
    import re

    if not re.fullmatch(r"(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+", dataset_id):
        raise DatasetError(f"Minari dataset id {dataset_id!r}: use (namespace/)name-v<N>, e.g. fdq/lift/mg-v0")


def _namespaces(root: Path, dataset_id: str) -> None:
    """The namespace folders' metadata files Minari lists namespaces by (written where missing)."""
    parts = dataset_id.split("/")[:-1]
    for depth in range(1, len(parts) + 1):
        marker = root.joinpath(*parts[:depth]) / NAMESPACE_FILE
        if not marker.exists():
            marker.write_text("{}")


def save_main(argv: list[str] | None = None) -> int:
    """fdq-minari: save an fdq dataset (HDF5) as a Minari dataset, or describe a Minari dataset."""
    import argparse
    import sys

    from fdq_core.errors import run_tool

    p = argparse.ArgumentParser(prog="fdq-minari", description=save_main.__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save", help="an fdq dataset -> a Minari dataset")
    s.add_argument("dataset", help="the fdq dataset (HDF5: fdq-convert's, fdq-d4rl-data's, robomimic's)")
    s.add_argument("--id", required=True, dest="dataset_id",
                   help="the Minari dataset id, (namespace/)name-v<N>, e.g. fdq/hopper/medium-v0")
    s.add_argument("--root", default=None,
                   help="the Minari datasets folder (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)")
    s.add_argument("--env-id", default=None,
                   help="the gymnasium id of the env that made the data (default: the dataset's env_id attr); "
                        "recorded as the EnvSpec, so the dataset's env can be recovered for evaluation")
    i = sub.add_parser("info", help="what a Minari dataset holds, as fdq reads it")
    i.add_argument("dataset", help="a Minari dataset folder, or its id under the Minari datasets folder")
    args = p.parse_args(argv)

    def body() -> int:
        if args.command == "save":
            check_dataset_id(args.dataset_id)
        if args.command == "info":
            ds = read_minari(args.dataset)
            print(json.dumps({"dataset": ds.attrs["source"], "transitions": len(ds),
                              "episodes": int((ds.terminals | ds.timeouts).sum()), "obs_dim": ds.obs_dim,
                              "act_dim": ds.act_dim, "terminals": int(ds.terminals.sum()),
                              "env_recorded": "env_spec" in ds.attrs}, indent=2))
            return 0
        ds = read_hdf5(args.dataset)
        spec = env_spec_json(args.env_id) if args.env_id else None
        if args.env_id and spec is None:
            raise DatasetError(f"--env-id {args.env_id}: gymnasium has no such env id; give a registered one")
        out = write_minari(ds, args.dataset_id, args.root, env_spec=spec)
        print(f"fdq-minari: {len(ds)} transitions -> {out}", file=sys.stderr)
        print(json.dumps({"dataset_id": args.dataset_id, "path": str(out)}))
        return 0

    return run_tool("fdq-minari", body, expected=(OSError,))
