"""CQL (Kumar et al., 2020), continuous CQL(H) as in the reference implementation (young-geng/CQL,
CORL): SAC plus a conservative penalty in the critic loss,

    alpha_cql * (logsumexp_a Q(s, a) - Q(s, a_data)),

the log-sum-exp estimated by importance sampling from `n_action_samples` uniform actions and as many
policy actions at s and at s' (all evaluated at s). All samples of a batch are one tensor: the
critics see (3 * n * B) rows in a single batched pass. `lagrange=True` tunes alpha_cql by dual
gradient descent so that the penalty gap stays at `target_action_gap`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from fdq_core.algos.base import Metrics, make_optimizer
from fdq_core.algos.sac import SAC, SACConfig
from fdq_core.batch import Batch


@dataclass
class CQLConfig(SACConfig):
    cql_alpha: float = 5.0  # weight of the conservative penalty (the multiplier when lagrange is on)
    n_action_samples: int = 10  # actions per state for each of: uniform, pi(.|s), pi(.|s')
    importance_sample: bool = True  # subtract the log-density of each sample (CQL(H) estimator)
    cql_temperature: float = 1.0  # temperature of the log-sum-exp
    lagrange: bool = False  # learn the penalty weight alpha' so that the gap approaches target_action_gap
    target_action_gap: float = 1.0  # tau of the Lagrangian variant
    alpha_prime_lr: float = 3e-4  # Adam learning rate of log(alpha')
    alpha_prime_max: float = 1e6  # clip of alpha'


class CQL(SAC):
    name = "cql"
    config_class = CQLConfig
    config: CQLConfig

    def build(self) -> None:
        super().build()
        self.log_alpha_prime = nn.Parameter(torch.zeros((), device=self.device))
        self.alpha_prime_optimizer = make_optimizer(
            [self.log_alpha_prime], self.config.alpha_prime_lr, self.config.fused_optimizer
        )
        self.register(
            alpha_prime=nn.ParameterList([self.log_alpha_prime]), alpha_prime_optimizer=self.alpha_prime_optimizer
        )

    @torch.no_grad()
    def penalty_actions(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(3n, B, A) actions to evaluate at s, and the log-density each was drawn with (3n, B)."""
        n, (b, a) = self.config.n_action_samples, batch.actions.shape
        uniform = torch.rand(n, b, a, device=self.device) * 2.0 - 1.0
        uniform_log_density = torch.full((n, b), -a * math.log(2.0), device=self.device)
        current, current_log_prob = self.actor.sample(batch.observations, n)
        following, following_log_prob = self.actor.sample(batch.next_observations, n)
        actions = torch.cat([uniform, current, following])
        log_density = torch.cat([uniform_log_density, current_log_prob, following_log_prob])
        return actions, log_density

    def conservative_gap(self, batch: Batch, q: torch.Tensor) -> torch.Tensor:
        """Per critic: mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data). Shape (n_critics,)."""
        actions, log_density = self.penalty_actions(batch)
        k, b, _ = actions.shape
        obs = batch.observations.repeat(k, 1)
        q_sampled = self.critic(obs, actions.reshape(k * b, -1)).reshape(-1, k, b)  # (critics, 3n, B)
        if self.config.importance_sample:
            logits = q_sampled - log_density
        else:  # CQL's plain variant: the sampled actions and the dataset action, unweighted
            logits = torch.cat([q_sampled, q.unsqueeze(1)], dim=1)
        temp = self.config.cql_temperature
        return (torch.logsumexp(logits / temp, dim=1) * temp - q).mean(dim=1)

    def critic_loss(self, batch: Batch, q: torch.Tensor) -> tuple[torch.Tensor, Metrics]:
        td_loss, metrics = super().critic_loss(batch, q)
        gap = self.conservative_gap(batch, q)
        if self.config.lagrange:
            # Dual ascent: alpha' grows while the gap exceeds its target, shrinks below it.
            cfg = self.config
            alpha_prime = self.log_alpha_prime.exp().clamp(0.0, cfg.alpha_prime_max)
            alpha_prime_loss = -(alpha_prime * cfg.cql_alpha * (gap.detach() - cfg.target_action_gap)).mean()
            self.optimizer_step(self.alpha_prime_optimizer, alpha_prime_loss)
            penalty = (alpha_prime.detach() * cfg.cql_alpha * (gap - cfg.target_action_gap)).sum()
            metrics["charts/alpha_prime"] = alpha_prime.detach()
        else:
            penalty = self.config.cql_alpha * gap.sum()
        metrics.update({"losses/td_loss": td_loss.detach(), "losses/cql_gap": gap.mean().detach()})
        return td_loss + penalty, metrics
