"""IRIS (Mandlekar et al., 2020, "Implicit Reinforcement without Interaction at Scale"), as robomimic
0.3.0 builds it ("separate" mode): three parts trained side by side on the same data.

- Goal proposer (robomimic's GL_VAE): a conditional VAE q(z | s_t, s_{t+k}), p(s_{t+k} | s_t, z) with
  an N(0, 1) prior, where s_{t+k} is the state `subgoal_horizon` steps later in the same episode (the
  episode's last next state where it ends sooner: robomimic pads a sequence with its last frame).
- Value (robomimic: a BCQ model without its perturbation actor): fdq's BCQ on the shared Q-network,
  so `--pretrain-rate > 0` pretrains its critics' trunks h(s, a) exactly as for every Q-network
  algorithm, and the joint-loss and frozen-trunk variants apply. A state's value is BCQ's:
  V(s) = max over `policy_samples` decoded actions a of Q_1(s, a) (robomimic's `get_state_value`).
- Low-level policy (robomimic: goal-conditioned BC-RNN; here a tanh MLP, as fdq's BC): regressed
  (mean squared error) on dataset actions given (s_t, s_{t+k}).

Acting: the planner decodes `subgoal_samples` subgoals of the observation, the value scores each by
V(subgoal), and the low-level policy acts towards the best one. The deployed policy is a pure function
of the observation: its latents are a fixed set stored with the weights, the prior mean z = 0 then
seeded N(0, 1) draws, for the subgoals (seed 1) and for the value's actions (seed 0, BCQ's). It
re-plans at every step: robomimic keeps a subgoal for `subgoal_update_interval` (10) steps, which a
stateless exported program cannot.

Subgoals need episodes: the trainer hands IRIS its dataset (`attach_dataset`), where a row continues
into the next one unless it is terminal or a time-out or the next row does not start where it ended
(a dataset fraction's or filter's missing rows end an episode there, shortening its subgoals). The
planner and the low-level policy then train on their own uniform draws of (s_t, a_t, s_{t+k}) from
those rows, the value on the trainer's batch. Without a dataset (an update called on bare batches)
the subgoal is the batch's next state, a horizon of 1.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fdq_core.algos.base import Metrics, make_optimizer
from fdq_core.algos.bcq import BCQ, BCQConfig, BCQPolicy, ConditionalVAE, PerturbationActor
from fdq_core.batch import Batch, TensorBatchSampler
from fdq_core.data.dataset import TransitionDataset, chain_ends
from fdq_core.networks import DeterministicActor, EnsembleMLP, SharedQNetwork


def subgoal_rows(dataset: TransitionDataset, horizon: int) -> np.ndarray:
    """For each row i, the row j whose next state is i's subgoal: `horizon` - 1 rows on along i's
    episode, or the episode's last row when it ends sooner. A row continues into the next unless it is
    terminal or a time-out, or the next row's state is not its next state."""
    n = len(dataset)
    continues = ~chain_ends(dataset, exact=False)
    rows = np.arange(n)
    episode_end = np.minimum.accumulate(np.where(continues, n, rows)[::-1])[::-1]  # first row >= i that ends
    return np.minimum(rows + horizon - 1, episode_end)


class GoalVAE(nn.Module):
    """robomimic's goal VAE: q(z | s, g) and p(g | s, z) (g: the subgoal state), N(0, 1) prior."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int], latent_dim: int) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.encoder = EnsembleMLP(1, 2 * obs_dim, hidden_sizes, 2 * latent_dim)
        self.decoder = EnsembleMLP(1, obs_dim + latent_dim, hidden_sizes, obs_dim)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruction, latent mean and std of dataset subgoals."""
        mean, log_std = self.encoder(torch.cat([obs, goal], dim=-1))[0].chunk(2, dim=-1)
        std = log_std.clamp(-4.0, 15.0).exp()
        return self.decode(obs, mean + std * torch.randn_like(std)), mean, std

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(torch.cat([obs, z], dim=-1))[0]


class IRISPolicy(BCQPolicy):
    """The deployed IRIS policy. BCQ's policy supplies the value: its VAE, (identity) perturbation,
    critic snapshot (refreshed after every update, so pretraining leaves the policy untouched) and
    fixed action latents; this adds the planner's subgoal latents and the low-level policy."""

    goal_latents: torch.Tensor  # buffer, registered in __init__

    def __init__(self, goal_vae: GoalVAE, goal_policy: DeterministicActor, vae: ConditionalVAE,
                 perturbation: PerturbationActor, critic: SharedQNetwork, hidden_sizes: Sequence[int],
                 value_samples: int, subgoal_samples: int, seed: int = 0) -> None:
        super().__init__(vae, perturbation, critic, hidden_sizes, value_samples, seed=seed)
        self.goal_vae, self.goal_policy = goal_vae, goal_policy
        latents = torch.randn(subgoal_samples, goal_vae.latent_dim, generator=torch.Generator().manual_seed(seed + 1))
        latents[0] = 0.0  # the prior's mean: the planner's most likely subgoal is always a candidate
        self.register_buffer("goal_latents", latents.to(self.latents.device))

    def propose(self, obs: torch.Tensor) -> torch.Tensor:
        """The planner's subgoals, one per stored latent: (subgoal_samples, B, obs_dim)."""
        g, (b, d) = self.goal_latents.shape[0], obs.shape
        obs_rep = obs.unsqueeze(0).expand(g, b, d).reshape(g * b, d)
        z = self.goal_latents.unsqueeze(1).expand(g, b, self.goal_latents.shape[1]).reshape(g * b, -1)
        return self.goal_vae.decode(obs_rep, z).reshape(g, b, d)

    def state_value(self, states: torch.Tensor) -> torch.Tensor:
        """V(s) = max over the action latents of Q_1(s, decoded action): (N,) for states (N, obs_dim)."""
        k, (n, d) = self.latents.shape[0], states.shape
        rep = states.unsqueeze(0).expand(k, n, d).reshape(k * n, d)
        z = self.latents.unsqueeze(1).expand(k, n, self.latents.shape[1]).reshape(k * n, -1)
        q = self.critic(rep, self.perturbation(rep, self.vae.decode(rep, z)))[0].reshape(k, n)
        return q.gather(0, q.argmax(dim=0, keepdim=True)).squeeze(0)  # the max, in ops the flat programs know

    def subgoal(self, obs: torch.Tensor) -> torch.Tensor:
        """The proposed subgoal of the highest value, per observation: (B, obs_dim)."""
        proposals = self.propose(obs)
        g, b, d = proposals.shape
        values = self.state_value(proposals.reshape(g * b, d)).reshape(g, b)
        best = values.argmax(dim=0).reshape(1, b, 1).expand(1, b, d)
        return proposals.gather(0, best).squeeze(0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.goal_policy(torch.cat([obs, self.subgoal(obs)], dim=-1))


@dataclass
class IRISConfig(BCQConfig):
    # The value is BCQ's (lmbda, n_action_samples, latent_clip, critic_lr, vae_lr and kl_weight as
    # BCQConfig's: robomimic's BCQ template, which robomimic's IRIS uses as its value).
    phi: float = 0.0  # must stay 0: robomimic's IRIS value is BCQ with its perturbation actor disabled
    # Decoded actions per proposed subgoal; the best Q_1 among them is the subgoal's value. robomimic:
    # 100, for a subgoal it keeps 10 steps; the exported policy re-plans at every step, where 100 x 100
    # critic passes cost ~116 ms per action at 256-256 on Lift's sizes (one CPU thread), 100 x 10 ~9 ms.
    policy_samples: int = 10
    policy_latents: str = "fixed"  # "fixed" only: stored latents, so the exported policy is deterministic
    actor_lr: float = 1e-4  # Adam learning rate of the goal-conditioned policy (robomimic's BC: 1e-4)
    vae_lr: float = 1e-3  # Adam learning rate of the value's action VAE (BCQ's; the goal VAE's: goal_lr)
    subgoal_horizon: int = 10  # k: the subgoal is the state k steps later in the episode (robomimic: 10)
    subgoal_samples: int = 100  # subgoals the planner proposes per step, the best by value kept (robomimic: 100)
    goal_latent_dim: int = 16  # latent size of the goal VAE (robomimic: 16)
    goal_kl_weight: float = 1.0  # weight of the goal VAE's KL term, summed over latent dimensions (robomimic: 1)
    goal_lr: float = 1e-4  # Adam learning rate of the goal VAE (robomimic's goal learner: 1e-4)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.phi != 0:
            raise ValueError(f"iris has no perturbation actor (robomimic's IRIS value is BCQ without one): phi must "
                             f"be 0, got {self.phi}")
        if self.policy_latents != "fixed":
            raise ValueError(f"iris's policy decodes a stored latent set: policy_latents must be 'fixed', "
                             f"got {self.policy_latents!r}")
        for name in ("subgoal_horizon", "subgoal_samples", "policy_samples", "goal_latent_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} is {getattr(self, name)}: it must be 1 or more")


class IRIS(BCQ):
    name = "iris"
    config_class = IRISConfig
    config: IRISConfig
    actor: IRISPolicy

    def build(self) -> None:
        cfg, hidden, fused = self.config, self.config.hidden_sizes, self.config.fused_optimizer
        # The value: BCQ's action VAE over the shared Q-network critics, no perturbation (phi = 0).
        self.vae = ConditionalVAE(self.obs_dim, self.act_dim, hidden, cfg.latent_clip).to(self.device)
        self.perturbation = PerturbationActor(self.obs_dim, self.act_dim, (), 0.0).to(self.device)
        self.perturbation_target = self.perturbation  # the identity: nothing to average
        # The planner and the low-level policy.
        self.goal_vae = GoalVAE(self.obs_dim, hidden, cfg.goal_latent_dim).to(self.device)
        self.goal_policy = DeterministicActor(2 * self.obs_dim, self.act_dim, hidden).to(self.device)
        self.actor = IRISPolicy(self.goal_vae, self.goal_policy, self.vae, self.perturbation, self.critic, hidden,
                                cfg.policy_samples, cfg.subgoal_samples)
        self.vae_optimizer = make_optimizer(self.vae.parameters(), cfg.vae_lr, fused)
        self.goal_optimizer = make_optimizer(self.goal_vae.parameters(), cfg.goal_lr, fused)
        self.actor_optimizer = make_optimizer(self.goal_policy.parameters(), cfg.actor_lr, fused)
        self.register(vae_optimizer=self.vae_optimizer, goal_optimizer=self.goal_optimizer,
                      actor_optimizer=self.actor_optimizer)  # every network is in the actor
        self.goal_rows: torch.Tensor | None = None  # row -> the row whose next state is its subgoal
        self.goal_data: TensorBatchSampler | None = None

    def attach_dataset(self, dataset: TransitionDataset, sampler: TensorBatchSampler) -> None:
        """Index each row's subgoal, `subgoal_horizon` steps on in its episode (`subgoal_rows`)."""
        rows = subgoal_rows(dataset, self.config.subgoal_horizon)
        if self.config.subgoal_horizon > 1 and len(dataset) > 1 and np.array_equal(rows, np.arange(len(dataset))):
            warnings.warn("iris: no row of the dataset continues into the next (every transition ends its episode, "
                          "or the rows are not in time order): every subgoal is the next state, a horizon of 1",
                          stacklevel=2)
        self.goal_rows = torch.as_tensor(rows, device=sampler.device)
        self.goal_data = sampler

    def update_step(self, batch: Batch) -> Metrics:
        """BCQ's steps on the batch (the action VAE, then the critics: the value), then the planner's and
        the low-level policy's on (s_t, a_t, s_{t+k})."""
        metrics = super().update_step(batch)
        obs, actions, subgoals = self.goal_batch(batch)
        metrics.update(self.update_goal_vae(obs, subgoals))
        metrics.update(self.update_goal_policy(obs, actions, subgoals))
        return metrics

    def goal_batch(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(s_t, a_t, s_{t+k}): a uniform draw (the global generator, as the updates' other noise) of the
        attached rows with their subgoals; without a dataset, the batch with its next states."""
        if self.goal_rows is None or self.goal_data is None:
            return batch.observations, batch.actions, batch.next_observations
        data = self.goal_data
        index = torch.randint(len(self.goal_rows), (batch.observations.shape[0],), device=self.goal_rows.device)
        return data.observations[index], data.actions[index], data.next_observations[self.goal_rows[index]]

    def update_goal_vae(self, obs: torch.Tensor, subgoals: torch.Tensor) -> Metrics:
        reconstruction, mean, std = self.goal_vae(obs, subgoals)
        reconstruction_loss = ((reconstruction - subgoals) ** 2).mean()
        kl = -0.5 * (1.0 + torch.log(std**2) - mean**2 - std**2).sum(dim=-1).mean()
        loss = reconstruction_loss + self.config.goal_kl_weight * kl
        self.optimizer_step(self.goal_optimizer, loss)
        return {"losses/goal_vae_loss": loss.detach(), "losses/goal_reconstruction": reconstruction_loss.detach()}

    def update_goal_policy(self, obs: torch.Tensor, actions: torch.Tensor, subgoals: torch.Tensor) -> Metrics:
        """Goal-conditioned BC: squared error of pi(s_t, s_{t+k}) against a_t."""
        loss = ((self.goal_policy(torch.cat([obs, subgoals], dim=-1)) - actions) ** 2).mean()
        self.optimizer_step(self.actor_optimizer, loss)
        return {"losses/actor_loss": loss.detach()}
