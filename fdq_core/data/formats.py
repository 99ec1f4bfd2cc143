"""The one entry to every dataset format fdq trains on, by what the path is: an ExoRL episode folder
(fdq_core.data.exorl), a LeRobot dataset folder (fdq_core.data.lerobot), a Minari dataset folder or id
(fdq_core.data.minari), else an HDF5 file: fdq's own, D4RL's or robomimic's
(fdq_core.data.robomimic_spec.read_with_spec)."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fdq_core.data import exorl, lerobot, minari
from fdq_core.data.dataset import DatasetError, TransitionDataset
from fdq_core.data.hdf5 import NO_TIMEOUTS_ATTR, read_column
from fdq_core.data.robomimic_spec import read_with_spec


def read_dataset(path: str | os.PathLike, spec: str | None = None,
                 reward_task: str | None = None) -> tuple[TransitionDataset, str]:
    """The dataset at `path` and a line saying how it was read ("" where there is nothing to say).
    `spec`: robomimic files only (read_with_spec); `reward_task`: the rewards relabelled for that DeepMind
    Control task from the stored simulator states (ExoRL folders, and HDF5 files with `next_physics`)."""
    if exorl.is_exorl(path):
        _only_for(spec, path, "an ExoRL folder")
        dataset = exorl.read_exorl(path, reward_task=reward_task)
        rewards = f"rewards relabelled for {reward_task}" if reward_task else "the rewards stored in the files"
        return dataset, (f"read ExoRL episodes {path} ({dataset.attrs['exorl_episodes']} episodes, {len(dataset)} "
                         f"transitions, {rewards})")
    for is_format, read, what, describe in FOLDER_FORMATS:
        if is_format(path):
            _only_for(spec, path, what)
            _no_relabel(reward_task, path)
            dataset = read(path)
            return dataset, describe(path, dataset)
    if Path(path).is_dir():
        raise DatasetError(unknown_folder(path))
    dataset, note = read_with_spec(path, spec)
    if dataset.attrs.get(NO_TIMEOUTS_ATTR):
        note = "; ".join(filter(None, [note, (
            f"read {path} ({len(dataset)} transitions), which has no 'timeouts' (an old D4RL file): every timeout "
            f"taken as False, as d4rl.qlearning_dataset does, so its episodes end only at its "
            f"{int(dataset.terminals.sum())} terminals")]))
    if not reward_task:
        return dataset, note
    return relabelled(path, dataset, reward_task), (f"read {path} ({len(dataset)} transitions, rewards relabelled "
                                                    f"for {reward_task} from its next_physics column)")


EXPECTED_FOLDERS = ("give an HDF5 dataset file, an ExoRL folder of <stamp>_<index>_<length>.npz episode files (or "
                    "its buffer/), a LeRobot dataset folder (meta/info.json) or a Minari dataset folder "
                    "(data/metadata.json and data/main_data.hdf5)")


def unknown_folder(path: str | os.PathLike) -> str:
    """Why the folder `path` is none of the dataset folders fdq reads: what was found in it, and what
    each format expects, so a near miss (ExoRL files renamed, a Minari dataset in arrow) says so."""
    folder = Path(path)
    npz = sorted(p.name for d in (folder, folder / "buffer") if d.is_dir() for p in d.glob("*.npz"))
    if npz:
        return (f"{path} holds .npz files ({', '.join(npz[:3])}{', ...' if len(npz) > 3 else ''}) not named as "
                "ExoRL's episode files <stamp>_<index>_<length>.npz (e.g. 20220101T000000_0_500.npz; read in name "
                "order): rename them so")
    for data in (folder / "data", folder):
        meta, main = data / "metadata.json", data / "main_data.hdf5"
        if main.is_file() and not meta.is_file():
            return (f"{data} has main_data.hdf5 but no metadata.json: a Minari dataset needs both (load it with "
                    "minari and save it again)")
        if meta.is_file() and not main.is_file():
            try:
                data_format = json.loads(meta.read_bytes()).get("data_format", "hdf5")
            except (OSError, ValueError, AttributeError):
                data_format = "unknown"
            if data_format != "hdf5":
                return (f"{data} is a Minari dataset in the {data_format!r} data format: fdq reads Minari's "
                        "'hdf5' format (data/main_data.hdf5); save it again with minari's data_format='hdf5'")
            return f"{data} has metadata.json but no main_data.hdf5: a Minari dataset needs both"
    found = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    shown = ", ".join(found[:6]) + (", ..." if len(found) > 6 else "") if found else "nothing"
    return f"{path} is a folder of none of the dataset formats fdq reads (it holds {shown}): {EXPECTED_FOLDERS}"


def relabelled(path: str | os.PathLike, dataset: TransitionDataset, reward_task: str) -> TransitionDataset:
    """`dataset` (read from the HDF5 file `path`) with its rewards those of `reward_task` at each transition's
    stored simulator state (`next_physics`, which fdq-train-online writes for DeepMind Control tasks), as
    ExoRL relabels its episodes."""
    from fdq_core.envs import dmc

    physics = read_column(path, "next_physics")
    if physics is None:
        raise DatasetError(_NO_STATES.format(path=path))
    exorl.check_reward_task(reward_task)
    try:
        rewards = dmc.relabel(reward_task, physics)
    except dmc.DMCError as e:
        raise DatasetError(f"{path}: {e}") from None
    return dataclasses.replace(dataset, rewards=rewards, attrs={**dataset.attrs, "reward_task": reward_task})


_NO_STATES = ("--reward-task relabels from stored simulator states (an ExoRL episode folder, or a DeepMind Control "
              "run's replay.hdf5 with next_physics); {path} has none: drop --reward-task")


def _no_relabel(reward_task: str | None, path: str | os.PathLike) -> None:
    if reward_task:
        raise DatasetError(_NO_STATES.format(path=path))


def _lerobot_line(path: str | os.PathLike, dataset: TransitionDataset) -> str:
    scaled = "; actions rescaled into [-1, 1] from their range" if "action_low" in dataset.attrs else ""
    return (f"read LeRobot dataset {path} ({len(dataset)} transitions, {int(dataset.terminals.sum())} terminals; "
            f"rewards: {dataset.attrs['reward_rule']}{scaled})")


def _minari_line(_path: str | os.PathLike, dataset: TransitionDataset) -> str:
    recorded = "its env recorded: --eval dataset evaluates on it" if "env_spec" in dataset.attrs else "no env recorded"
    return f"read Minari dataset {dataset.attrs['minari_dataset_id']} ({len(dataset)} transitions; {recorded})"


# The dataset folders read by their own module, in lookup order: (detect, read, what it is, the line said).
FOLDER_FORMATS: tuple[tuple[Callable[[Any], bool], Callable[[Any], TransitionDataset], str,
                            Callable[[Any, TransitionDataset], str]], ...] = (
    (lerobot.is_lerobot, lerobot.read_lerobot, "a LeRobot dataset", _lerobot_line),
    (minari.is_minari, minari.read_minari, "a Minari dataset", _minari_line),
)


def _only_for(spec: str | None, path: str | os.PathLike, what: str) -> None:
    if spec not in (None, "none"):
        raise DatasetError(f"--spec maps robomimic files onto a task spec; {path} is {what}: drop --spec")
