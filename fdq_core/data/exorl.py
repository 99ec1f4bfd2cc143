"""ExoRL's datasets (Yarats et al., 2022: reward-free exploration data on DeepMind Control), read from
their own files: a folder of episode files `<stamp>_<index>_<length>.npz` (ExoRL's `buffer/` folder of
`datasets/<domain>/<agent>/`), each holding `observation`, `action`, `reward`, `discount` (and
`physics`) with one row more than the episode has steps: row 0 is the reset, with a dummy action.

As ExoRL's own OfflineReplayBuffer reads them: files in name order, transition i of an episode is
(observation[i], action[i + 1], reward[i + 1], observation[i + 1]), discount[i + 1] == 0 is a terminal
(DeepMind Control's tasks never end, so there are none in ExoRL's data), and each episode's last step
a time-out. The rewards are those stored in the files: ExoRL relabels them for the task at hand from
`physics` before training, which needs that task's dm_control env; a folder relabelled for a task is
read the same way. `max_transitions` keeps the episodes from the front, as ExoRL's replay_buffer_size
does (it stops after the episode that passes the size), for its 1/10/100% "from the front" protocol.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from fdq_core.data.dataset import DatasetError, TransitionDataset, refuse_non_finite

KEYS = ("observation", "action", "reward", "discount")


def episode_files(path: str | os.PathLike) -> list[Path]:
    """The episode files of an ExoRL folder (or of its buffer/ subfolder), in ExoRL's order: by name."""
    path = Path(path)
    folder = path / "buffer" if (path / "buffer").is_dir() else path
    if not folder.is_dir():
        return []
    return sorted(f for f in folder.glob("*.npz") if len(f.stem.split("_")) == 3)


def is_exorl(path: str | os.PathLike) -> bool:
    return bool(episode_files(path))


def read_exorl(path: str | os.PathLike, max_transitions: int | None = None,
               reward_task: str | None = None) -> TransitionDataset:
    """The transitions of ExoRL's episode files under `path`; with `max_transitions`, the episodes
    from the front until more than that many are held (the last one whole), as ExoRL loads them;
    with `reward_task` (a DeepMind Control task, e.g. walker_walk), the rewards relabelled for it from
    each row's stored physics (fdq_core.envs.dmc.relabel)."""
    files = episode_files(path)
    if not files:
        raise DatasetError(f"{path}: no ExoRL episode files (<stamp>_<index>_<length>.npz) in it or its buffer/")
    relabel = None
    if reward_task:
        from fdq_core.envs import dmc

        check_reward_task(reward_task)
        relabel = dmc.relabel
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "next", "act", "rew", "term", "end")}
    total = 0
    for f in files:
        if max_transitions is not None and total > max_transitions:  # ExoRL: `if self._size > self._max_size: break`
            break
        episode = _load(f, physics=relabel is not None)
        if relabel is not None:
            episode["reward"] = relabel(str(reward_task), episode["physics"])
        steps = len(episode["observation"]) - 1
        used = np.arange(1, steps + 1)  # row 0 is the reset: its action and reward are not read
        refuse_non_finite(f, {"observation": (episode["observation"], np.arange(steps + 1)),
                              "action": (episode["action"], used), "reward": (episode["reward"], used)})
        parts["obs"].append(episode["observation"][:-1])
        parts["next"].append(episode["observation"][1:])
        parts["act"].append(episode["action"][1:])
        parts["rew"].append(episode["reward"][1:].reshape(steps))
        parts["term"].append(episode["discount"][1:].reshape(steps) == 0)
        end = np.zeros(steps, bool)
        end[-1] = True
        parts["end"].append(end)
        total += steps
    terminals = np.concatenate(parts["term"])
    attrs = {"source": str(path), "source_format": "exorl", "exorl_episodes": len(parts["obs"])}
    if reward_task:
        attrs["reward_task"] = reward_task
    if max_transitions is not None:
        attrs["exorl_max_transitions"] = int(max_transitions)
    return TransitionDataset(observations=np.concatenate(parts["obs"]), actions=np.concatenate(parts["act"]),
                             rewards=np.concatenate(parts["rew"]), next_observations=np.concatenate(parts["next"]),
                             terminals=terminals, timeouts=np.concatenate(parts["end"]) & ~terminals, attrs=attrs)


def check_reward_task(reward_task: str) -> None:
    """`--reward-task`'s name: a DeepMind Control task the rewards can be relabelled for, else DatasetError."""
    from fdq_core.envs import dmc

    try:
        dmc.split_name(reward_task)
    except dmc.DMCError as e:
        raise DatasetError(f"--reward-task: {e}") from None


def _load(path: Path, physics: bool = False) -> dict[str, np.ndarray]:
    keys = KEYS + ("physics",) if physics else KEYS
    try:
        with np.load(path) as f:
            present = sorted(f.keys())
            episode = {k: np.asarray(f[k]) for k in keys if k in f}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{path}: not a readable .npz file ({e}); was it fully written?") from None
    missing = [k for k in keys if k not in episode]
    if missing == ["physics"]:
        raise DatasetError(f"{path}: an ExoRL episode file without 'physics' (has {present}): --reward-task "
                           "relabels the rewards from each step's stored simulator state; drop --reward-task to "
                           "train on the rewards stored in the files")
    if missing:
        raise DatasetError(f"{path}: an ExoRL episode file lacks {missing} (has {present})")
    rows = len(episode["observation"])
    if rows < 2 or any(len(v) != rows for v in episode.values()):
        raise DatasetError(f"{path}: an ExoRL episode has one row per step plus the reset in every key; got "
                           f"{ {k: len(v) for k, v in episode.items()} }")
    return episode
