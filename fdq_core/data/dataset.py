"""The transition dataset (D4RL keys), its validation, fractions and normalisation statistics."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdq_core.errors import FdqError

ARRAY_KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


class DatasetError(FdqError, ValueError):
    """A dataset that cannot be trained on; the message names the key and what to do."""


def refuse_non_finite(where: object, columns: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Raise DatasetError on a NaN/inf (as float32) in the rows of each column (name -> (array, rows
    used)) that a reader derives transitions from, naming the file and its own row: after the
    derivation the rows are renumbered, and a row the reader drops is not refused."""
    for key, (array, rows) in columns.items():
        if not len(rows):
            continue
        with np.errstate(over="ignore", invalid="ignore"):  # beyond float32's range: inf, refused below
            used = np.asarray(array[rows], dtype=np.float32).reshape(len(rows), -1)
        bad = ~np.isfinite(used).all(axis=1)
        if bad.any():
            raise DatasetError(f"{where}: '{key}' has NaN/inf values in {int(bad.sum())} of the rows used (first "
                               f"at row {int(rows[bad][0])} of the file): drop or repair those transitions first")


def fraction_size(n: int, fraction: float) -> int:
    """How many of `n` transitions `TransitionDataset.fraction(fraction)` keeps."""
    return n if fraction >= 1.0 else max(1, int(round(fraction * n)))


@dataclass
class TransitionDataset:
    """Transitions (s, a, r, s', terminal, timeout) as flat arrays, D4RL style.

    `terminals` marks true task ends (no bootstrapping); `timeouts` marks truncations (horizon, bag
    end, gap) after which the episode continues conceptually, so TD targets still bootstrap.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    feature_names: list[str] = field(default_factory=list)
    attrs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.observations = np.asarray(self.observations, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        if self.actions.ndim == 1:  # a 1-D action space stored flat, (N,), as many D4RL-style writers do
            self.actions = self.actions.reshape(-1, 1)
        self.rewards = np.asarray(self.rewards, dtype=np.float32).reshape(-1)
        self.next_observations = np.asarray(self.next_observations, dtype=np.float32)
        self.terminals = np.asarray(self.terminals, dtype=bool).reshape(-1)
        self.timeouts = np.asarray(self.timeouts, dtype=bool).reshape(-1)
        self.validate()
        if not self.feature_names:
            self.feature_names = [f"obs[{i}]" for i in range(self.obs_dim)]

    @classmethod
    def from_columns(cls, columns: Mapping[str, Any], feature_names: list[str] | None = None,
                     attrs: dict[str, Any] | None = None) -> TransitionDataset:
        """From a mapping of the D4RL keys to arrays (other keys are not read)."""
        return cls(observations=np.asarray(columns["observations"]), actions=np.asarray(columns["actions"]),
                   rewards=np.asarray(columns["rewards"]), next_observations=np.asarray(columns["next_observations"]),
                   terminals=np.asarray(columns["terminals"]), timeouts=np.asarray(columns["timeouts"]),
                   feature_names=list(feature_names or []), attrs=dict(attrs or {}))

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    def validate(self) -> None:
        """Fail early, naming the key: a NaN found at step 40k of training is far more costly."""
        for key in ("observations", "actions", "next_observations"):
            if getattr(self, key).ndim != 2:
                raise DatasetError(f"'{key}' must be 2-D (N, dim), got shape {getattr(self, key).shape}")
        n = len(self.observations)
        if n == 0:
            raise DatasetError("dataset is empty: 'observations' has no rows; convert or collect more data")
        for key in ARRAY_KEYS:
            if len(getattr(self, key)) != n:
                raise DatasetError(
                    f"'{key}' has {len(getattr(self, key))} rows but 'observations' has {n}: "
                    "all D4RL keys must have one row per transition"
                )
        if self.next_observations.shape[1] != self.observations.shape[1]:
            raise DatasetError(
                f"'next_observations' has dim {self.next_observations.shape[1]}, "
                f"'observations' has {self.observations.shape[1]}"
            )
        for key in ("observations", "actions", "rewards", "next_observations"):
            bad = ~np.isfinite(getattr(self, key))
            if bad.any():
                rows = np.unique(np.nonzero(bad)[0])
                raise DatasetError(
                    f"'{key}' has {int(bad.sum())} NaN/inf values in {len(rows)} rows "
                    f"(first at row {int(rows[0])}): drop or repair those transitions before training"
                )
        if self.feature_names and len(self.feature_names) != self.obs_dim:
            raise DatasetError(
                f"{len(self.feature_names)} feature names for observations of dim {self.obs_dim}"
            )

    def subset(self, index: np.ndarray) -> TransitionDataset:
        return TransitionDataset(
            **{k: getattr(self, k)[index] for k in ARRAY_KEYS},
            feature_names=list(self.feature_names),
            attrs=dict(self.attrs),
        )

    def with_actions(self, actions: np.ndarray) -> TransitionDataset:
        """The same transitions with other actions (the networks' [-1, 1]: fdq_core.action_bounds)."""
        return TransitionDataset(**{k: actions if k == "actions" else getattr(self, k) for k in ARRAY_KEYS},
                                 feature_names=list(self.feature_names), attrs=dict(self.attrs))

    def without_front(self, rows: int) -> TransitionDataset:
        """The dataset less its first `rows` rows (an exploration run's random seed steps)."""
        if rows == 0:
            return self
        if rows >= len(self):
            raise DatasetError(f"dataset_skip {rows} drops every row of a dataset of {len(self)} transitions: "
                               f"skip fewer")
        out = self.subset(np.arange(rows, len(self)))
        out.attrs["dataset_skip"] = rows
        return out

    def fraction(self, fraction: float, seed: int, order: str = "random") -> TransitionDataset:
        """A share of the transitions (the paper's 1/3/10/30/100%): `order` "random", a uniform draw
        reproducible by seed (its D4RL and Robomimic protocol); "front", the first rows in the
        dataset's order (ExoRL's protocol: the data an exploration agent collected first), the last kept
        row then ending its episode (a timeout unless terminal)."""
        if not 0.0 < fraction <= 1.0:
            raise DatasetError(f"dataset fraction must be in (0, 1], got {fraction}")
        if order not in ("random", "front"):
            raise DatasetError(f"fraction order {order!r}: use random or front")
        if fraction == 1.0:
            return self
        n_keep = fraction_size(len(self), fraction)
        if order == "front":
            out = self.subset(np.arange(n_keep))
            out.timeouts[-1] = not out.terminals[-1]
            out.attrs["fraction_order"] = "front"
        else:
            out = self.subset(np.sort(np.random.default_rng(seed).choice(len(self), size=n_keep, replace=False)))
            out.attrs["fraction_seed"] = seed
        out.attrs["fraction"] = fraction
        return out

    def successful_episodes(self) -> TransitionDataset:
        """The episodes that end in a terminal (a task end: success in the Lift and Can specs, whose
        converter ends an episode at success), for filtered behaviour cloning; episodes cut by a
        timeout, and an open last one, are left out."""
        ends = np.nonzero(self.terminals | self.timeouts)[0]
        starts = np.concatenate([[0], ends[:-1] + 1]) if len(ends) else np.zeros(0, dtype=np.int64)
        keep = np.zeros(len(self), dtype=bool)
        for start, end in zip(starts, ends, strict=True):
            if self.terminals[end]:
                keep[start:end + 1] = True
        if not keep.any():
            raise DatasetError("no episode of the dataset ends in a terminal (a task end): nothing for the "
                               "success filter to keep; train on all episodes (episode_filter 'all')")
        out = self.subset(np.nonzero(keep)[0])
        out.attrs["episode_filter"] = "success"
        return out

    def episode_returns(self) -> np.ndarray:
        """Sum of rewards per episode, episodes ending at terminals or timeouts (the last may be open)."""
        ends = np.nonzero(self.terminals | self.timeouts)[0]
        if len(ends) == 0 or ends[-1] != len(self) - 1:
            ends = np.append(ends, len(self) - 1)
        starts = np.concatenate([[0], ends[:-1] + 1])
        cums = np.concatenate([[0.0], np.cumsum(self.rewards, dtype=np.float64)])
        return cums[ends + 1] - cums[starts]


@dataclass
class Normalizer:
    """Per-feature state mean/std (TD3+BC's normalisation); stored with every checkpoint and export."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, observations: np.ndarray, eps: float = 1e-3) -> Normalizer:
        return cls(
            mean=observations.mean(0).astype(np.float32),
            std=(observations.std(0) + eps).astype(np.float32),
        )

    @classmethod
    def identity(cls, dim: int) -> Normalizer:
        return cls(mean=np.zeros(dim, np.float32), std=np.ones(dim, np.float32))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def state_dict(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Normalizer:
        return cls(np.asarray(state["mean"], np.float32), np.asarray(state["std"], np.float32))


def chain_ends(dataset: TransitionDataset, exact: bool = True) -> np.ndarray:
    """Whether each row ends its episode's chain: a terminal, a time-out, the last row, or a row whose s'
    is not the next row's s (a random fraction of a dataset, a gap) - compared exactly, or with
    `exact=False` to float32 rounding (for a learner that only follows the chain)."""
    cut = dataset.terminals | dataset.timeouts
    after, before = dataset.next_observations[:-1], dataset.observations[1:]
    same = np.all(after == before, axis=1) if exact else np.isclose(after, before, rtol=1e-5, atol=1e-6).all(axis=1)
    cut[:-1] |= ~same
    cut[-1] = True
    return cut


def episode_bounds(dataset: TransitionDataset) -> Iterator[tuple[int, int]]:
    """[start, end) of each episode as the formats that store each observation once write them (Minari,
    LeRobot): fdq's episodes (ending at a terminal or timeout, the last one open), cut also where s' is
    not exactly the next row's s."""
    start = 0
    for end in np.nonzero(chain_ends(dataset))[0]:
        yield start, int(end) + 1
        start = int(end) + 1
