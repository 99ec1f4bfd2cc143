"""The one entry to every dataset format fdq trains on, by what the path is: an ExoRL episode folder
(fdq_core.data.exorl), a LeRobot dataset folder (fdq_core.data.lerobot), a Minari dataset folder or id
(fdq_core.data.minari), else an HDF5 file: fdq's own, D4RL's or robomimic's
(fdq_core.data.robomimic_spec.read_with_spec)."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from fdq_core.data import exorl, lerobot, minari
from fdq_core.data.dataset import DatasetError, TransitionDataset
from fdq_core.data.robomimic_spec import read_with_spec


def read_dataset(path: str | os.PathLike, spec: str | None = None,
                 reward_task: str | None = None) -> tuple[TransitionDataset, str]:
    """The dataset at `path` and a line saying how it was read ("" where there is nothing to say).
    `spec`: robomimic files only (read_with_spec); `reward_task`: ExoRL folders only, their rewards
    relabelled for that DeepMind Control task."""
    if exorl.is_exorl(path):
        _only_for(spec, path, "an ExoRL folder")
        dataset = exorl.read_exorl(path, reward_task=reward_task)
        rewards = f"rewards relabelled for {reward_task}" if reward_task else "the rewards stored in the files"
        return dataset, (f"read ExoRL episodes {path} ({dataset.attrs['exorl_episodes']} episodes, {len(dataset)} "
                         f"transitions, {rewards})")
    if reward_task:
        raise DatasetError(f"--reward-task relabels ExoRL episode folders; {path} is not one: drop --reward-task")
    for is_format, read, what, describe in FOLDER_FORMATS:
        if is_format(path):
            _only_for(spec, path, what)
            dataset = read(path)
            return dataset, describe(path, dataset)
    return read_with_spec(path, spec)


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
