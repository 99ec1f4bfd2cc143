"""BCQ (Fujimoto et al., 2019), continuous: a conditional VAE models the behaviour policy, a
perturbation actor nudges its samples by at most `phi` (phi = 0: none, robomimic's template), and
twin critics regress on the best of `n_action_samples` decoded samples at s' (soft clipped double-Q
with weight `lmbda`).

Acting is argmax-Q over decoded (and perturbed) samples of the prior. `policy_latents` picks how the
deployed policy draws them: "fixed" decodes a latent set stored with the weights (z = 0 and
`policy_samples` - 1 draws; a deterministic function of the observation), "fresh" draws new latents
at every call, as robomimic's and BCQ's reference code act (a stochastic policy; the exported program
carries the random draw). The VAE and perturbation nets use `hidden_sizes` like the critics (BCQ's
paper used 750-750/400-300, robomimic 300-400).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import EnsembleMLP, SharedQNetwork

POLICY_LATENTS = ("fixed", "fresh")


class ConditionalVAE(nn.Module):
    """q(z | s, a) and p(a | s, z) with a tanh-bounded decoder; latent size 2 * act_dim (BCQ)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], latent_clip: float = 0.0) -> None:
        super().__init__()
        self.latent_dim = 2 * act_dim
        self.latent_clip = float(latent_clip)
        self.encoder = EnsembleMLP(1, obs_dim + act_dim, hidden_sizes, 2 * self.latent_dim)
        self.decoder = EnsembleMLP(1, obs_dim + self.latent_dim, hidden_sizes, act_dim)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruction, latent mean and std of dataset actions."""
        mean, log_std = self.encoder(torch.cat([obs, act], dim=-1))[0].chunk(2, dim=-1)
        std = log_std.clamp(-4.0, 15.0).exp()
        z = mean + std * torch.randn_like(std)
        return self.decode(obs, z), mean, std

    def prior_sample(self, n: int, device: torch.device, generator: torch.Generator | None = None) -> torch.Tensor:
        """n latents of the prior N(0, 1), clipped to +-latent_clip when that is > 0 (BCQ's reference
        clips at 0.5, the high-density region; robomimic does not clip)."""
        z = torch.randn(n, self.latent_dim, generator=generator, device=device)
        return z.clamp(-self.latent_clip, self.latent_clip) if self.latent_clip > 0 else z

    def decode(self, obs: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        if z is None:
            z = self.prior_sample(obs.shape[0], obs.device)
        return torch.tanh(self.decoder(torch.cat([obs, z], dim=-1))[0])


class PerturbationActor(nn.Module):
    """xi(s, a): a + phi * tanh(net(s, a)), clipped to the action box."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], phi: float) -> None:
        super().__init__()
        self.net = EnsembleMLP(1, obs_dim + act_dim, hidden_sizes, act_dim)
        self.phi = phi

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        if self.phi == 0:  # no perturbation: the VAE's samples as they are
            return act
        perturbation = self.phi * torch.tanh(self.net(torch.cat([obs, act], dim=-1))[0])
        return (act + perturbation).clamp(-1.0, 1.0)


class BCQPolicy(nn.Module):
    """The deployed BCQ policy: the best, by the first critic, of the perturbed decodings of
    `n_samples` latents (a fixed set, or fresh draws per call). Shares the VAE and perturbation actor with the algorithm; holds a snapshot of the
    first critic that the algorithm refreshes after every update (so pretraining leaves the policy
    untouched and the exported program carries one critic, not the ensemble)."""

    latents: torch.Tensor  # buffer, registered in __init__

    def __init__(
        self,
        vae: ConditionalVAE,
        perturbation: PerturbationActor,
        critic: SharedQNetwork,
        hidden_sizes: Sequence[int],
        n_samples: int,
        seed: int = 0,
        fresh: bool = False,
    ) -> None:
        super().__init__()
        self.vae, self.perturbation = vae, perturbation
        device = next(critic.parameters()).device
        self.critic = SharedQNetwork(critic.obs_dim, critic.act_dim, hidden_sizes, 1).to(device)
        self.critic.requires_grad_(False)
        self.sync_critic(critic)
        self.register_buffer("latents", torch.empty(0, vae.latent_dim, device=device))
        self.resample(n_samples, fresh, seed)

    def resample(self, n_samples: int, fresh: bool, seed: int = 0) -> None:
        """Set how the policy draws its latents: `n_samples` per call, fresh per call or a fixed set
        (z = 0 and n_samples - 1 prior draws from `seed`). Only deployment changes: training decodes
        fresh prior samples either way, so a trained policy can be redeployed with other settings."""
        self.fresh = fresh
        latents = self.vae.prior_sample(n_samples, torch.device("cpu"), torch.Generator().manual_seed(seed))
        latents[0] = 0.0
        self.latents = latents.to(self.latents.device)  # fresh: only their number and width are used

    @torch.no_grad()
    def sync_critic(self, critic: SharedQNetwork) -> None:
        """Copy the first member of `critic` into the policy's critic."""
        for mine, theirs in zip(self.critic.parameters(), critic.parameters(), strict=True):
            mine.copy_(theirs[:1])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        k, (b, d) = self.latents.shape[0], obs.shape
        obs_rep = obs.unsqueeze(0).expand(k, b, d).reshape(k * b, d)
        if self.fresh:  # randn_like: exports with a symbolic batch size, unlike randn(k * b, ...)
            z = torch.randn_like(obs_rep[:, :1].expand(-1, self.latents.shape[1]))
            if self.vae.latent_clip > 0:
                z = z.clamp(-self.vae.latent_clip, self.vae.latent_clip)
        else:
            z = self.latents.unsqueeze(1).expand(k, b, self.latents.shape[1]).reshape(k * b, -1)
        actions = self.perturbation(obs_rep, self.vae.decode(obs_rep, z))
        q = self.critic(obs_rep, actions)[0].reshape(k, b)
        best = q.argmax(dim=0).reshape(1, b, 1).expand(1, b, actions.shape[-1])
        return actions.reshape(k, b, -1).gather(0, best).squeeze(0)


@dataclass
class BCQConfig(AlgoConfig):
    # Defaults: robomimic's BCQ template (no perturbation actor, KL weight 1, unclipped prior), which on
    # Lift-MG at 20k steps took fdq's BCQ from 5/30 to 25-28/30 successes (benchmarks/robomimic/README.md);
    # BCQ's reference code: phi 0.05, kl_weight 0.5 / latent_dim, latent_clip 0.5.
    phi: float = 0.0  # largest perturbation of a decoded action (action units, actions in [-1, 1]); 0: no actor
    lmbda: float = 0.75  # weight of min over max in the soft clipped double-Q target
    n_action_samples: int = 10  # decoded actions per state in the TD target
    policy_samples: int = 100  # latents the deployed policy picks the best of (BCQ acts with 100)
    policy_latents: str = "fixed"  # "fixed": a stored latent set (deterministic); "fresh": new draws per call
    latent_clip: float = 0.0  # prior samples clipped to +-this (BCQ's reference: 0.5); 0: unclipped (robomimic)
    critic_lr: float = 1e-3  # BCQ's learning rates (Adam's default in the reference code)
    actor_lr: float = 1e-3
    vae_lr: float = 1e-3  # Adam learning rate of the VAE
    # Weight of the VAE's KL term, the KL summed over latent dimensions per transition (the ELBO's,
    # robomimic's: weight 1). BCQ's reference code averages it over dimensions with weight 0.5, which is
    # 0.5 / latent_dim here (0.036 for a 7-D action). At 1 the posterior collapses on Lift-MG (KL ~ 0):
    # the decoder gives about the state's mean action and Q picks among near-identical candidates,
    # which measured best there; where the best action is one mode among several, a smaller weight
    # keeps the modes apart in the latent (test_prefers_the_best_dataset_action_on_a_bandit).
    kl_weight: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.policy_latents not in POLICY_LATENTS:
            raise ValueError(f"policy_latents must be one of {POLICY_LATENTS}, got {self.policy_latents!r}")
        if self.phi < 0 or self.latent_clip < 0:
            raise ValueError(f"phi and latent_clip must be >= 0, got phi={self.phi}, latent_clip={self.latent_clip}")


class BCQ(OfflineAlgorithm):
    name = "bcq"
    config_class = BCQConfig
    # Raw states, as robomimic's BCQ: on Lift-MG at 20k steps, 3 seeds x 30 episodes, standardised
    # states gave 28 / 17 / 12 successes at seeds 0 / 1 / 2 and raw ones 26 / 27 / 26 (benchmarks/robomimic/README.md)
    normalize_states = False
    config: BCQConfig
    actor: BCQPolicy

    def build(self) -> None:
        cfg, hidden = self.config, self.config.hidden_sizes
        self.vae = ConditionalVAE(self.obs_dim, self.act_dim, hidden, cfg.latent_clip).to(self.device)
        self.perturbation = PerturbationActor(self.obs_dim, self.act_dim, hidden, cfg.phi).to(self.device)
        self.perturbation_target = self.target_network(self.perturbation)
        self.actor = BCQPolicy(self.vae, self.perturbation, self.critic, hidden, cfg.policy_samples,
                               fresh=cfg.policy_latents == "fresh")
        self.vae_optimizer = make_optimizer(self.vae.parameters(), cfg.vae_lr, cfg.fused_optimizer)
        self.actor_optimizer = make_optimizer(self.perturbation.parameters(), cfg.actor_lr, cfg.fused_optimizer)
        self.register(
            perturbation_target=self.perturbation_target,  # the VAE and perturbation net are in the actor
            vae_optimizer=self.vae_optimizer,
            actor_optimizer=self.actor_optimizer,
        )

    def start_training(self) -> None:
        super().start_training()
        self.actor.sync_critic(self.critic)  # act with the pretrained critic from the first step

    def update_step(self, batch: Batch) -> Metrics:
        """The VAE's step, then the critics' and (phi > 0) the perturbation actor's."""
        metrics = self.update_vae(batch)
        if self.config.phi == 0:
            metrics.update(self.update_critic(batch))
            return metrics
        metrics.update(super().update_step(batch))
        return metrics

    def update_targets(self) -> None:
        super().update_targets()
        self.actor.sync_critic(self.critic)  # the deployed policy acts with the updated critic

    def update_vae(self, batch: Batch) -> Metrics:
        reconstruction, mean, std = self.vae(batch.observations, batch.actions)
        reconstruction_loss = ((reconstruction - batch.actions) ** 2).mean()
        kl = -0.5 * (1.0 + torch.log(std**2) - mean**2 - std**2).sum(dim=-1).mean()
        loss = reconstruction_loss + self.config.kl_weight * kl
        self.optimizer_step(self.vae_optimizer, loss)
        return {"losses/vae_loss": loss.detach(), "losses/vae_reconstruction": reconstruction_loss.detach()}

    def next_value(self, batch: Batch) -> torch.Tensor:
        """The best of `n_action_samples` perturbed decodings at s', by soft clipped double-Q."""
        n, b = self.config.n_action_samples, batch.rewards.shape[0]
        next_obs = batch.next_observations.repeat(n, 1)  # (n * B, d), sample-major
        next_actions = self.perturbation_target(next_obs, self.vae.decode(next_obs))
        q = self.critic_target(next_obs, next_actions)
        q = self.config.lmbda * q.min(dim=0).values + (1.0 - self.config.lmbda) * q.max(dim=0).values
        return q.reshape(n, b).max(dim=0).values

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        """-Q_1 of the perturbed decodings: the perturbation net learns to improve on the VAE's samples."""
        with torch.no_grad():
            sampled = self.vae.decode(batch.observations)
        q = self.critic(batch.observations, self.perturbation(batch.observations, sampled))[0]
        return -q.mean(), {}
