"""AWAC (Nair et al., 2020) on the shared Q-network, as in CORL's offline AWAC: clipped double-Q
critics regressed on r + gamma Q_target(s', a'), a' ~ pi(.|s'), and a Gaussian actor fitted by
advantage-weighted maximum likelihood on dataset actions, A = Q(s, a) - Q(s, a_pi)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import GaussianActor


@dataclass
class AWACConfig(AlgoConfig):
    awac_lambda: float = 1.0  # temperature lambda of the advantage weights exp(A / lambda)
    max_weight: float = 100.0  # clip of exp(A / lambda)


class AWAC(OfflineAlgorithm):
    name = "awac"
    config_class = AWACConfig
    config: AWACConfig
    actor: GaussianActor

    def build(self) -> None:
        self.actor = GaussianActor(self.obs_dim, self.act_dim, self.config.hidden_sizes).to(self.device)
        self.actor_optimizer = make_optimizer(
            self.actor.parameters(), self.config.actor_lr, self.config.fused_optimizer
        )
        self.register(actor_optimizer=self.actor_optimizer)

    def sample_actions(self, obs: torch.Tensor) -> torch.Tensor:
        """a ~ N(mu(s), sigma), clipped to the action box."""
        log_std = self.actor.log_std.clamp(*self.actor.log_std_bounds)
        mean = self.actor(obs)
        return (mean + log_std.exp() * torch.randn_like(mean)).clamp(-1.0, 1.0)

    def next_value(self, batch: Batch) -> torch.Tensor:
        """Clipped double-Q at a' ~ pi(.|s')."""
        next_actions = self.sample_actions(batch.next_observations)
        return self.critic_target(batch.next_observations, next_actions).min(dim=0).values

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        """Advantage-weighted log-likelihood of the dataset actions (the weights without gradients)."""
        with torch.no_grad():
            # Q(s, a_data) and V(s) ~ Q(s, a_pi) in one critic pass over the 2B rows.
            obs = batch.observations.repeat(2, 1)
            actions = torch.cat([batch.actions, self.sample_actions(batch.observations)])
            q, v = self.critic(obs, actions).min(dim=0).values.chunk(2)
            advantage = q - v
            weights = torch.exp(advantage / self.config.awac_lambda).clamp(max=self.config.max_weight)
        loss = -(weights * self.actor.log_prob(batch.observations, batch.actions)).mean()
        return loss, {"charts/advantage_mean": advantage.mean().detach()}
