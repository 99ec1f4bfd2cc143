"""LeRobot datasets (format v3.0, lerobot 0.4's), read and written in LeRobot's own layout.

A LeRobot dataset is a folder: `meta/info.json` (codebase_version, fps, the features with dtype,
shape and names, totals, the data path pattern), `meta/tasks.parquet` (task text -> task_index),
`meta/episodes/chunk-000/file-000.parquet` (one row per episode: length, tasks, its rows in the data
files, per-episode stats), `meta/stats.json`, and `data/chunk-000/file-000.parquet` (one row per
frame: the features, timestamp, frame_index, episode_index, index, task_index). fdq reads the
low-dimensional features only; image and video features are ignored.

Frames and transitions. A frame is the observation at t, the action taken at t, and `next.reward`
and `next.done` after it. fdq writes one frame per transition: observation.state = s, action = a,
next.reward = r, next.done = terminal, and `next.observation.state` = s' (fdq's own key, which
LeRobot's loader carries as one more feature: it keeps a time-out's s' and a fraction's gaps exact).
Reading, s' is next.observation.state where the dataset has it, else the next frame's state in the
same episode; an episode's last frame then has no s': it is kept with s' = s where it is terminal
(the Bellman backup does not read a terminal's s'), else dropped, the frame before it ending the
episode as a time-out.

Datasets that lack rewards or ends (a teleoperated recording): reward = next.reward, else
next.success as 1 / 0, else 0 everywhere (the read says so: only behaviour cloning learns from that).
Terminal = next.done, else next.success, else none (every episode ends in a time-out).

The observation is observation.state, then observation.environment_state where there is one
(LeRobot's sim datasets keep the object's state there). Actions within [-1, 1] are read as they are;
otherwise each axis is rescaled from its [min, max] over the dataset into [-1, 1], fdq's action
range, the bounds kept in the attrs `action_low` / `action_high` (as for a Minari dataset).

Why fdq writes the layout with pyarrow instead of calling the `lerobot` package: lerobot 0.4 pins
torch < 2.11 and imports torchvision, where fdq pins torch 2.13. The layout is checked against
lerobot 0.4.4 itself (test/core/test_lerobot_files.py: its LeRobotDataset loads what fdq writes,
its writer makes what fdq trains on), in a venv of its own (scripts/venv.sh --with-lerobot).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.data.dataset import DatasetError, TransitionDataset, episode_bounds
from fdq_core.data.hdf5 import decode_attr, encode_attr, json_safe

CODEBASE_VERSION = "v3.0"  # the LeRobot format fdq writes and reads (lerobot >= 0.4)
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATTERN = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
STATE, ENV_STATE, ACTION = "observation.state", "observation.environment_state", "action"
NEXT_STATE = "next.observation.state"  # fdq's own key: s' of every frame
REWARD, DONE, SUCCESS = "next.reward", "next.done", "next.success"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # the per-feature quantiles LeRobot's stats hold
FDQ_KEY = "fdq"  # info.json: fdq's own attrs (task spec, fingerprint, ...); LeRobot ignores it


def is_lerobot(path: str | os.PathLike) -> bool:
    """Whether `path` is a LeRobot dataset folder (it has meta/info.json)."""
    return (Path(path) / INFO_PATH).is_file()


def content_sha256(path: str | os.PathLike) -> str:
    """sha256 over the dataset's data files in path order: what a run's record names as its data."""
    import hashlib

    digest = hashlib.sha256()
    for f in sorted((Path(path) / "data").glob("*/*.parquet")):
        with open(f, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


# --- reading ----------------------------------------------------------------------------------------

def _pq() -> Any:
    try:
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - pyarrow is in requirements.txt
        raise DatasetError("reading or writing a LeRobot dataset needs pyarrow: pip install -r requirements.txt") from None
    return pq


def _info(root: Path) -> dict[str, Any]:
    try:
        info = json.loads((root / INFO_PATH).read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"{root / INFO_PATH}: cannot be read as LeRobot's info.json ({e})") from None
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise DatasetError(f"{root}: LeRobot format {version or 'unknown'}; fdq reads {CODEBASE_VERSION} (convert it with "
                           "lerobot's convert_dataset_v21_to_v30 first)")
    if STATE not in info.get("features", {}) or ACTION not in info["features"]:
        raise DatasetError(f"{root}: a LeRobot dataset needs the features {STATE!r} and {ACTION!r}; it has "
                           f"{sorted(info.get('features', {}))}")
    return info


def _column(table: Any, key: str, rows: int) -> np.ndarray:
    """One feature column as a (rows, width) float64 array (a scalar feature: width 1)."""
    import pyarrow as pa

    col = table.column(key).combine_chunks()
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        col = col.flatten()
    try:
        return np.asarray(col.to_numpy(zero_copy_only=False), np.float64).reshape(rows, -1)
    except (ValueError, TypeError, pa.ArrowException) as e:
        raise DatasetError(f"the LeRobot column {key!r} is not numbers of one width per frame ({e})") from None


def _names(feature: dict[str, Any], key: str, width: int) -> list[str]:
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:  # LeRobot's {"motors": [...]} form
        names = next(iter(names.values()))
    if isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names):
        return list(names)
    return [f"{key}[{i}]" for i in range(width)]


def read_lerobot(path: str | os.PathLike) -> TransitionDataset:
    """A LeRobot v3.0 dataset folder as transitions (the rules in the module docstring)."""
    pq, root = _pq(), Path(path)
    info = _info(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no data/chunk-*/file-*.parquet files: nothing to train on")
    try:
        import pyarrow as pa

        table = pa.concat_tables([pq.read_table(f) for f in files])
    except (OSError, ValueError) as e:
        raise DatasetError(f"{root}: a data file cannot be read as parquet ({e})") from None
    rows, feats = table.num_rows, info["features"]
    missing = [k for k in (STATE, ACTION, "episode_index", "frame_index") if k not in table.column_names]
    if missing:
        raise DatasetError(f"{root}: the data files lack the column(s) {missing}")
    keys = [STATE] + ([ENV_STATE] if ENV_STATE in table.column_names and ENV_STATE in feats else [])
    obs = np.concatenate([_column(table, k, rows) for k in keys], axis=1)
    cols = {k: _column(table, k, rows)[:, 0] for k in (REWARD, DONE, SUCCESS, "episode_index", "frame_index")
            if k in table.column_names}
    order = np.lexsort((cols["frame_index"], cols["episode_index"]))
    obs, act = obs[order], _column(table, ACTION, rows)[order]
    nxt = _column(table, NEXT_STATE, rows)[order] if NEXT_STATE in table.column_names else None
    cols = {k: v[order] for k, v in cols.items()}
    reward, reward_note = _rewards(cols, rows)
    terminal = (cols[DONE] if DONE in cols else cols.get(SUCCESS, np.zeros(rows))) > 0.5
    dataset = _transitions(obs, act, nxt, reward, terminal, cols["episode_index"], root)
    names = [n for k in keys for n in _names(feats[k], k, int(np.prod(feats[k]["shape"])))]
    attrs = {k: decode_attr(v) for k, v in (info.get(FDQ_KEY) or {}).items()}
    attrs.update(source=str(root), source_format="lerobot", lerobot_fps=info.get("fps"), reward_rule=reward_note,
                 action_names=_names(feats[ACTION], ACTION, act.shape[1]))
    dataset.attrs.update(attrs)
    if len(names) == dataset.obs_dim:
        dataset.feature_names = names
    return _scaled_actions(dataset)


def _rewards(cols: dict[str, np.ndarray], rows: int) -> tuple[np.ndarray, str]:
    if REWARD in cols:
        return cols[REWARD], REWARD
    if SUCCESS in cols:
        return (cols[SUCCESS] > 0.5).astype(np.float64), f"no {REWARD}: 1 where {SUCCESS}, else 0"
    return np.zeros(rows), f"no {REWARD} or {SUCCESS}: every reward 0 (only behaviour cloning learns from it)"


def _transitions(obs: np.ndarray, act: np.ndarray, nxt: np.ndarray | None, reward: np.ndarray,
                 terminal: np.ndarray, episode: np.ndarray, root: Path) -> TransitionDataset:
    """Frames (sorted by episode, then frame) -> transitions, s' from next.observation.state or the next frame."""
    n = len(obs)
    last = np.ones(n, bool)
    last[:-1] = episode[1:] != episode[:-1]
    if nxt is None:
        nxt = np.empty_like(obs)
        nxt[:-1] = obs[1:]
        nxt[last] = obs[last]  # a terminal last frame's s' (not read by the backup); a non-terminal one is dropped
        keep = ~last | terminal
    else:
        keep = np.ones(n, bool)
    timeout = np.zeros(n, bool)
    ends = np.flatnonzero(last)
    timeout[ends] = ~terminal[ends]
    before = ends[~keep[ends]] - 1  # the frame before a dropped last frame ends its episode
    before = before[(before >= 0) & ~last[np.maximum(before, 0)]]
    timeout[before] = ~terminal[before]
    try:
        return TransitionDataset(observations=obs[keep], actions=act[keep], rewards=reward[keep], next_observations=nxt[keep],
                                 terminals=terminal[keep], timeouts=timeout[keep] & ~terminal[keep])
    except DatasetError as e:
        raise DatasetError(f"{root}: {e}") from None


def _scaled_actions(dataset: TransitionDataset) -> TransitionDataset:
    if len(dataset) == 0 or (np.abs(dataset.actions) <= 1.0 + 1e-6).all():
        return dataset
    low, high = dataset.actions.min(axis=0), dataset.actions.max(axis=0)
    dataset.actions = (2.0 * (dataset.actions - low) / np.where(high > low, high - low, 1.0) - 1.0).astype(dataset.actions.dtype)
    dataset.attrs.update(action_low=low.tolist(), action_high=high.tolist())
    return dataset


# --- writing ----------------------------------------------------------------------------------------

def _fps(dataset: TransitionDataset, fps: float | None) -> int:
    rate = fps if fps is not None else dataset.attrs.get("control_rate_hz")
    try:
        value = float(rate)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise DatasetError("the dataset records no control rate (control_rate_hz): give --fps, the frames per second") from None
    if not value > 0 or abs(value - round(value)) > 1e-6:
        raise DatasetError(f"fps {value}: LeRobot stores a whole number of frames per second; give --fps N")
    return int(round(value))


def _feature(dtype: str, width: int, names: list[str] | None) -> dict[str, Any]:
    return {"dtype": dtype, "shape": [width], "names": names}


def _stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature stats (min, max, mean, std, count, q01..q99) over frames; quantiles exact here."""
    v = values.reshape(len(values), -1)
    kind = bool if v.dtype == bool else (int if v.dtype.kind in "iu" else float)
    out: dict[str, list] = {"min": [kind(x) for x in v.min(axis=0)], "max": [kind(x) for x in v.max(axis=0)],
                            "mean": v.mean(axis=0, dtype=np.float64).tolist(), "std": v.std(axis=0, dtype=np.float64).tolist(),
                            "count": [len(v)]}
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(v.astype(np.float64), q, axis=0).tolist()
    return out


def _frames(dataset: TransitionDataset, fps: int) -> dict[str, np.ndarray]:
    bounds = list(episode_bounds(dataset))
    episode = np.concatenate([np.full(e - s, k) for k, (s, e) in enumerate(bounds)]).astype(np.int64)
    frame = np.concatenate([np.arange(e - s) for s, e in bounds]).astype(np.int64)
    return {STATE: dataset.observations.astype(np.float32), ACTION: dataset.actions.astype(np.float32),
            NEXT_STATE: dataset.next_observations.astype(np.float32), REWARD: dataset.rewards.astype(np.float32),
            DONE: dataset.terminals.astype(bool), "timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
            "episode_index": episode, "index": np.arange(len(dataset), dtype=np.int64),
            "task_index": np.zeros(len(dataset), np.int64)}


def _table(columns: dict[str, np.ndarray]) -> Any:
    """Columns as the arrow table LeRobot's writer makes (a vector feature: a fixed-size list)."""
    import pyarrow as pa

    arrays = {}
    for key, values in columns.items():
        if values.ndim == 2:
            arrays[key] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
        else:
            arrays[key] = pa.array(values)
    return pa.table(arrays)


def _tasks_table(task: str) -> Any:
    """meta/tasks.parquet as pandas writes it (the task text as the frame's index), without pandas."""
    import pyarrow as pa

    pandas_meta = {"index_columns": ["__index_level_0__"], "column_indexes": [],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    table = pa.table({"task_index": pa.array([0], pa.int64()), "__index_level_0__": pa.array([task], pa.large_string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _episodes_table(frames: dict[str, np.ndarray], task: str) -> Any:
    import pyarrow as pa

    episode = frames["episode_index"]
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], len(episode)]
    rows: dict[str, list] = {"episode_index": [], "tasks": [], "length": [], "data/chunk_index": [], "data/file_index": [],
                             "dataset_from_index": [], "dataset_to_index": []}
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        for key, value in (("episode_index", k), ("tasks", [task]), ("length", int(e - s)), ("data/chunk_index", 0),
                           ("data/file_index", 0), ("dataset_from_index", int(s)), ("dataset_to_index", int(e))):
            rows[key].append(value)
        for key, values in frames.items():
            for stat, value in _stats(values[s:e]).items():
                rows.setdefault(f"stats/{key}/{stat}", []).append(value)
    rows["meta/episodes/chunk_index"] = [0] * len(starts)
    rows["meta/episodes/file_index"] = [0] * len(starts)
    return pa.Table.from_pydict(rows)


def write_lerobot(dataset: TransitionDataset, out: str | os.PathLike, fps: float | None = None, task: str = "",
                  robot_type: str | None = None) -> Path:
    """`dataset` saved as a LeRobot v3.0 dataset in the new folder `out` (atomically: complete or not there).
    fps: the dataset's control_rate_hz unless given; task: the text of the one task (default: the task name)."""
    from fdq_core.atomic import atomic_dir

    pq, out = _pq(), Path(out)
    if out.exists():
        raise DatasetError(f"{out} exists already: choose another --out or delete it")
    rate = _fps(dataset, fps)
    task = task or str(dataset.attrs.get("task_name") or dataset.attrs.get("env_id") or "fdq task")
    frames = _frames(dataset, rate)
    features: dict[str, Any] = {
        STATE: _feature("float32", dataset.obs_dim, list(dataset.feature_names) or None),
        ACTION: _feature("float32", dataset.act_dim, list(dataset.attrs.get("action_names") or []) or None),
        NEXT_STATE: _feature("float32", dataset.obs_dim, list(dataset.feature_names) or None),
        REWARD: _feature("float32", 1, None), DONE: _feature("bool", 1, None),
        **{k: _feature("float32" if k == "timestamp" else "int64", 1, None) for k in INDEX_FEATURES}}
    if features[ACTION]["names"] and len(features[ACTION]["names"]) != dataset.act_dim:
        features[ACTION]["names"] = None
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": int(frames["episode_index"][-1]) + 1,
            "total_frames": len(dataset), "total_tasks": 1, "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": rate, "splits": {"train": f"0:{int(frames['episode_index'][-1]) + 1}"},
            "data_path": DATA_PATTERN, "video_path": None, "features": features,
            FDQ_KEY: {k: encode_attr(k, v) for k, v in dataset.attrs.items() if json_safe(v)}}
    with atomic_dir(out) as stage:
        (stage / "data" / "chunk-000").mkdir(parents=True)
        (stage / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(_table(frames), stage / DATA_PATTERN.format(chunk_index=0, file_index=0), compression="snappy")
        pq.write_table(_episodes_table(frames, task), stage / EPISODES_PATH, compression="snappy")
        pq.write_table(_tasks_table(task), stage / TASKS_PATH)
        (stage / STATS_PATH).write_text(json.dumps({k: _stats(v) for k, v in frames.items()}, indent=2))
        (stage / INFO_PATH).write_text(json.dumps(info, indent=4))
    return out


def main(argv: list[str] | None = None) -> int:
    """fdq-lerobot: save an fdq dataset (HDF5) as a LeRobot dataset, or describe a LeRobot dataset."""
    import argparse
    import sys

    from fdq_core.data.formats import read_dataset
    from fdq_core.errors import run_tool

    p = argparse.ArgumentParser(prog="fdq-lerobot", description=main.__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save", help="an fdq dataset -> a LeRobot v3.0 dataset folder")
    s.add_argument("dataset", help="the dataset: HDF5 (fdq-convert's, fdq-d4rl-data's, robomimic's, D4RL's), or any "
                   "folder fdq-train reads (Minari, ExoRL)")
    s.add_argument("--out", required=True, help="the LeRobot dataset folder to write (must not exist)")
    s.add_argument("--fps", type=float, default=None, help="frames per second (default: the dataset's control rate)")
    s.add_argument("--task", default="", help="the task's text (default: the dataset's task name)")
    s.add_argument("--robot-type", default=None, help="info.json's robot_type (default: none)")
    i = sub.add_parser("info", help="what a LeRobot dataset holds, as fdq reads it")
    i.add_argument("dataset", help="a LeRobot dataset folder")
    args = p.parse_args(argv)

    def body() -> int:
        if args.command == "info":
            ds = read_lerobot(args.dataset)
            print(json.dumps({"dataset": ds.attrs["source"], "transitions": len(ds), "obs_dim": ds.obs_dim,
                              "act_dim": ds.act_dim, "episodes": int((ds.terminals | ds.timeouts).sum()),
                              "terminals": int(ds.terminals.sum()), "fps": ds.attrs.get("lerobot_fps"),
                              "rewards": ds.attrs["reward_rule"]}, indent=2))
            return 0
        ds = read_dataset(args.dataset)[0]  # any dataset fdq-train reads; a missing or foreign one: one line
        out = write_lerobot(ds, args.out, fps=args.fps, task=args.task, robot_type=args.robot_type)
        print(f"fdq-lerobot: {len(ds)} transitions -> {out}", file=sys.stderr)
        print(json.dumps({"path": str(out), "frames": len(ds)}))
        return 0

    return run_tool("fdq-lerobot", body, expected=(OSError,))
