"""SAC (Haarnoja et al., 2018) on the shared Q-network, as the base of CQL: a tanh-Gaussian actor,
clipped double-Q targets from a sampled next action, and a learned entropy temperature.

Not registered as an offline algorithm of its own (without a conservative term it overestimates
out-of-distribution actions); CQL adds exactly that term to its critic loss. `OnlineSAC` is SAC as
an online algorithm (fdq_core/online.py): the entropy term kept in its target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import EnsembleMLP


class TanhGaussianActor(nn.Module):
    """SAC actor: a = tanh(u), u ~ N(mu(s), sigma(s)); deploys tanh(mu(s))."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.net = EnsembleMLP(1, obs_dim, hidden_sizes, 2 * act_dim)
        self.log_std_bounds = log_std_bounds

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic (deployed) action."""
        return torch.tanh(self.net(obs)[0][..., : self.act_dim])

    def sample(self, obs: torch.Tensor, n: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised actions and their log-probabilities: (B, A), (B) or, with `n`, n draws per
        state from one pass of the network: (n, B, A), (n, B)."""
        mean, log_std = self.net(obs)[0].split(self.act_dim, dim=-1)
        log_std = log_std.clamp(*self.log_std_bounds)
        shape = mean.shape if n is None else (n, *mean.shape)
        eps = torch.randn(shape, dtype=mean.dtype, device=mean.device)
        u = mean + log_std.exp() * eps
        # log N(u; mean, std) - sum log(1 - tanh(u)^2), the latter in its stable softplus form.
        log_prob = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob


@dataclass
class SACConfig(AlgoConfig):
    init_temperature: float = 1.0  # initial entropy temperature alpha
    temperature_lr: float = 3e-4  # Adam learning rate of log(alpha)
    target_entropy: float | None = None  # entropy target of the temperature; None: -act_dim
    backup_entropy: bool = False  # subtract alpha * log pi(a'|s') in the TD target (CQL's default: off)


class SAC(OfflineAlgorithm):
    name = "sac"
    config_class = SACConfig
    config: SACConfig
    actor: TanhGaussianActor

    def build(self) -> None:
        cfg = self.config
        self.actor = TanhGaussianActor(self.obs_dim, self.act_dim, cfg.hidden_sizes).to(self.device)
        self.actor_optimizer = make_optimizer(self.actor.parameters(), cfg.actor_lr, cfg.fused_optimizer)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_temperature), device=self.device))
        self.temperature_optimizer = make_optimizer([self.log_alpha], cfg.temperature_lr, cfg.fused_optimizer)
        self.target_entropy = -float(self.act_dim) if cfg.target_entropy is None else cfg.target_entropy
        self.register(
            temperature=nn.ParameterList([self.log_alpha]),  # log(alpha) itself, checkpointed as a module
            actor_optimizer=self.actor_optimizer,
            temperature_optimizer=self.temperature_optimizer,
        )

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def next_value(self, batch: Batch) -> torch.Tensor:
        """Clipped double-Q at a' ~ pi(.|s'), less alpha * log pi(a'|s') with `backup_entropy`."""
        next_actions, next_log_prob = self.actor.sample(batch.next_observations)
        next_q = self.critic_target(batch.next_observations, next_actions).min(dim=0).values
        if self.config.backup_entropy:
            next_q = next_q - self.alpha * next_log_prob
        return next_q

    def update_actor(self, batch: Batch) -> Metrics:
        """The actor's step, then the temperature's on the same sampled actions' log-probabilities."""
        actions, log_prob = self.actor.sample(batch.observations)
        q = self.critic(batch.observations, actions).min(dim=0).values
        actor_loss = (self.alpha * log_prob - q).mean()
        self.optimizer_step(self.actor_optimizer, actor_loss)
        temperature_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.optimizer_step(self.temperature_optimizer, temperature_loss)
        return {
            "losses/actor_loss": actor_loss.detach(),
            "losses/temperature_loss": temperature_loss.detach(),
            "charts/alpha": self.alpha.detach(),
            "charts/entropy": -log_prob.mean().detach(),
        }

    @torch.no_grad()
    def explore(self, observations: torch.Tensor) -> torch.Tensor:
        """An action sampled from the tanh-Gaussian policy (SAC explores through its own entropy)."""
        return self.actor.sample(observations)[0]


@dataclass
class OnlineSACConfig(SACConfig):
    backup_entropy: bool = True  # online SAC (Haarnoja et al.) keeps the entropy term in its TD target


class OnlineSAC(SAC):
    """SAC for online training: only its target's entropy term differs from CQL's base."""

    config_class = OnlineSACConfig
