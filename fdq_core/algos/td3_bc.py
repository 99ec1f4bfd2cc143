"""TD3+BC (Fujimoto & Gu, 2021): TD3 with a behaviour-cloning term in the actor loss, the Q term
scaled by alpha / mean|Q| so the two stay balanced. States are normalised by the trainer."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fdq_core.algos.base import Metrics
from fdq_core.algos.td3 import TD3, TD3Config
from fdq_core.batch import Batch


@dataclass
class TD3BCConfig(TD3Config):
    alpha: float = 2.5  # weight of the RL term against behaviour cloning


class TD3BC(TD3):
    name = "td3_bc"
    config_class = TD3BCConfig
    config: TD3BCConfig

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        actions = self.actor(batch.observations)
        q = self.critic(batch.observations, actions, members=1)[0]  # Q_1 only
        lmbda = self.config.alpha / q.abs().mean().detach()
        bc_loss = ((actions - batch.actions) ** 2).mean()
        return -lmbda * q.mean() + bc_loss, {"losses/bc_loss": bc_loss.detach()}
