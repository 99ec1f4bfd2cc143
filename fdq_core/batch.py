"""The one place numpy data becomes torch tensors.

The whole (normalised) dataset is moved to the device once; each batch is an index into it drawn
on the device with a dedicated, checkpointed generator, so sampling is cheap (on a GPU, no host
round trip) and a resumed run draws exactly the batches an uninterrupted one would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fdq_core.data.dataset import Normalizer, TransitionDataset


@dataclass
class Batch:
    """A minibatch of normalised transitions; `dones` is 1.0 only at true terminals."""

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    dones: torch.Tensor


def as_tensor(array: np.ndarray, device: torch.device | str = "cpu") -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(array, dtype=np.float32), device=device)


class TensorBatchSampler:
    """Uniform minibatches of a dataset, as tensors."""

    def __init__(
        self,
        dataset: TransitionDataset,
        normalizer: Normalizer,
        seed: int,
        device: torch.device | str = "cpu",
        reward_scale: float = 1.0,
    ) -> None:
        self.device = torch.device(device)
        self.observations = as_tensor(normalizer(dataset.observations), device)
        self.actions = as_tensor(dataset.actions, device)
        self.rewards = as_tensor(dataset.rewards * reward_scale, device)
        self.next_observations = as_tensor(normalizer(dataset.next_observations), device)
        self.dones = as_tensor(dataset.terminals.astype(np.float32), device)
        self.size = len(dataset)
        # On the data's device, so that drawing a batch on a GPU copies nothing from the host and waits
        # for nothing there (a checkpoint's generator state therefore resumes on the same device type).
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def sample(self, batch_size: int, pool: torch.Tensor | None = None) -> Batch:
        """Draw `batch_size` transitions, from `pool` (row indices, best kept on the device) when given."""
        if pool is None:
            index = torch.randint(self.size, (batch_size,), generator=self.generator, device=self.device)
        else:
            draw = torch.randint(len(pool), (batch_size,), generator=self.generator, device=self.device)
            index = pool.to(self.device)[draw]
        return self.take(index)

    def take(self, index: torch.Tensor) -> Batch:
        return Batch(
            observations=self.observations[index],
            actions=self.actions[index],
            rewards=self.rewards[index],
            next_observations=self.next_observations[index],
            dones=self.dones[index],
        )

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.generator.set_state(state["generator"])
