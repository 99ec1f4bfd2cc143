"""IQL (Kostrikov et al., 2021) on the shared Q-network: expectile regression of V against the
target critics, Q regressed on r + gamma V(s'), and an advantage-weighted (AWR) Gaussian actor."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import GaussianActor, ValueNetwork


@dataclass
class IQLConfig(AlgoConfig):
    expectile: float = 0.7  # expectile tau of the value regression
    temperature: float = 3.0  # inverse temperature beta of the advantage weights
    max_weight: float = 100.0  # clip of exp(beta * advantage)
    value_lr: float = 3e-4  # Adam learning rate of V


class IQL(OfflineAlgorithm):
    name = "iql"
    config_class = IQLConfig
    config: IQLConfig
    actor: GaussianActor

    def build(self) -> None:
        hidden = self.config.hidden_sizes
        fused = self.config.fused_optimizer
        self.actor = GaussianActor(self.obs_dim, self.act_dim, hidden).to(self.device)
        self.value = ValueNetwork(self.obs_dim, hidden).to(self.device)
        self.actor_optimizer = make_optimizer(self.actor.parameters(), self.config.actor_lr, fused)
        self.value_optimizer = make_optimizer(self.value.parameters(), self.config.value_lr, fused)
        self.register(value=self.value, actor_optimizer=self.actor_optimizer, value_optimizer=self.value_optimizer)

    def update_step(self, batch: Batch) -> Metrics:
        """V's expectile step first: its advantages Q_target(s, a) - V(s) weight the actor's regression."""
        metrics, advantage = self.update_value(batch)
        metrics.update(self.update_critic(batch))
        metrics.update(self.update_weighted_actor(batch, advantage))
        return metrics

    def update_value(self, batch: Batch) -> tuple[Metrics, torch.Tensor]:
        with torch.no_grad():
            target_q = self.critic_target(batch.observations, batch.actions).min(dim=0).values
        advantage = target_q - self.value(batch.observations)
        weight = torch.abs(self.config.expectile - (advantage < 0).float())
        loss = (weight * advantage**2).mean()
        self.optimizer_step(self.value_optimizer, loss)
        return {"losses/value_loss": loss.detach()}, advantage.detach()

    def next_value(self, batch: Batch) -> torch.Tensor:
        """V(s'): IQL never queries Q at actions outside the dataset."""
        return self.value(batch.next_observations)

    def update_weighted_actor(self, batch: Batch, advantage: torch.Tensor) -> Metrics:
        """AWR on dataset actions, weighted by exp(beta * advantage) of this update's value step."""
        weights = torch.exp(self.config.temperature * advantage).clamp(max=self.config.max_weight)
        loss = -(weights * self.actor.log_prob(batch.observations, batch.actions)).mean()
        self.optimizer_step(self.actor_optimizer, loss)
        return {"losses/actor_loss": loss.detach()}
