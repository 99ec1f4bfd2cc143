"""TD3 (Fujimoto et al., 2018) on the shared Q-network: clipped double-Q, target policy smoothing,
delayed actor and target updates. TD3+BC changes only the actor loss."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import DeterministicActor


@dataclass
class TD3Config(AlgoConfig):
    policy_noise: float = 0.2  # std of the target policy smoothing noise
    noise_clip: float = 0.5  # clip of that noise
    policy_freq: int = 2  # critic updates per actor (and target) update
    exploration_noise: float = 0.1  # online: std of the Gaussian noise on the actor's action while collecting


class TD3(OfflineAlgorithm):
    name = "td3"
    config_class = TD3Config
    config: TD3Config
    actor_grads_only = True  # its actor loss runs through the critic

    def build(self) -> None:
        self.actor = DeterministicActor(self.obs_dim, self.act_dim, self.config.hidden_sizes).to(self.device)
        self.actor_target = self.target_network(self.actor)
        self.actor_optimizer = make_optimizer(
            self.actor.parameters(), self.config.actor_lr, self.config.fused_optimizer
        )
        self.register(actor_target=self.actor_target, actor_optimizer=self.actor_optimizer)

    def policy_update_due(self) -> bool:
        """Whether this update also steps the actor and the targets: every `policy_freq`-th (delayed)."""
        return self.num_updates % self.config.policy_freq == 0

    def update_variant(self) -> bool:
        return self.policy_update_due()

    def update_step(self, batch: Batch) -> Metrics:
        metrics = self.update_critic(batch)
        if self.policy_update_due():
            metrics.update(self.update_actor(batch))
        return metrics

    def update_targets(self) -> None:
        if self.policy_update_due():
            super().update_targets()

    def next_value(self, batch: Batch) -> torch.Tensor:
        """Clipped double-Q at the target actor's action plus clipped noise (target policy smoothing)."""
        noise = (torch.randn_like(batch.actions) * self.config.policy_noise).clamp(
            -self.config.noise_clip, self.config.noise_clip
        )
        next_actions = (self.actor_target(batch.next_observations) + noise).clamp(-1.0, 1.0)
        return self.critic_target(batch.next_observations, next_actions).min(dim=0).values

    @torch.no_grad()
    def explore(self, observations: torch.Tensor) -> torch.Tensor:
        """The actor's action plus Gaussian noise (TD3's exploration), clipped to [-1, 1]."""
        action = self.actor(observations)
        return (action + self.config.exploration_noise * torch.randn_like(action)).clamp(-1.0, 1.0)

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        q = self.critic(batch.observations, self.actor(batch.observations), members=1)[0]  # Q_1 only
        return -q.mean(), {}
