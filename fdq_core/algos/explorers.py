"""Reward-free exploration (URLB's agents, Laskin et al., 2021), which is how ExoRL made its datasets:
an online agent is trained on an intrinsic reward alone, and what it collects, with the task's own
reward kept beside it, is the offline dataset (fdq_core/online.py, `OnlineConfig.intrinsic`).

- RND (Burda et al., 2019): a predictor learns to match a fixed random network on the observation;
  the reward is the prediction error over its running standard deviation (URLB's rnd.py). Observations
  go in normalised by running statistics and clipped to [-5, 5], as URLB's BatchNorm without affine.
- ICM (Pathak et al., 2017), URLB's state-based form: a forward model (s, a) -> s' and an inverse model
  (s, s') -> a, one hidden layer each, trained together; the reward is log(1 + scale * the forward
  model's error) (URLB's icm.py).
- SMM (Lee et al., 2019), URLB's smm.py: a policy conditioned on a one-hot skill z (4 of them, one drawn
  per episode), a VAE of (s, z) and a discriminator q(z | s); the reward is the VAE's reconstruction
  error (the state-entropy term) + log |Z| + the discriminator's cross-entropy, with URLB's signs and
  coefficients of 1. The run's observations carry z (`skill_dim` columns); its replay file does not.
- Proto (Yarats et al., 2021), URLB's proto.py on states (its encoder the identity): a predictor and a
  projector map s onto 512 unit prototypes, trained to predict the Sinkhorn-Knopp assignment of s' under
  a slowly following target predictor; each update enqueues one candidate per prototype, and the reward
  is the distance from s' to its 3rd-nearest queued candidate (a particle estimate of state entropy).
- DIAYN (Eysenbach et al., 2019), URLB's diayn.py: 16 one-hot skills, a discriminator q(z | s') trained by
  cross-entropy; the reward is log q(z | s') - log p(z), p uniform. URLB redraws the skill every 50
  steps; here, as for SMM, once per episode (a skill is a function of the run's seed and the episode).

Each module has its own optimiser and running statistics; `state_dict` holds all of it, so an online
run with an explorer resumes exactly. The networks are fdq's (EnsembleMLP of one member).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from fdq_core.algos.base import Metrics
from fdq_core.batch import Batch
from fdq_core.networks import EnsembleMLP


@dataclass
class ExplorerConfig:
    hidden_sizes: tuple[int, ...] = (256, 256)  # hidden layers of every network (URLB: 1024 wide)
    lr: float = 1e-4  # Adam learning rate (URLB's)
    scale: float = 1.0  # multiplier of the intrinsic reward (URLB's rnd_scale, icm_scale)
    rnd_rep_dim: int = 64  # RND: output width of the random target and the predictor (URLB: 512)
    smm_skills: int = 4  # SMM: number of one-hot skills (URLB's z_dim)
    smm_vae_lr: float = 1e-2  # SMM: the VAE's learning rate (URLB's vae_lr)
    smm_discriminator_lr: float = 1e-3  # SMM: q(z | s)'s learning rate (URLB's sp_lr)
    smm_vae_beta: float = 0.5  # SMM: weight of the VAE's KL term
    smm_code_dim: int = 128  # SMM: the VAE's latent width; its layers are 150 wide, as URLB's
    diayn_skills: int = 16  # DIAYN: number of one-hot skills (URLB's skill_dim)
    proto_pred_dim: int = 128  # Proto: width of the predicted (and projected) representation (URLB's pred_dim)
    proto_proj_dim: int = 512  # Proto: hidden width of the projector (URLB's proj_dim)
    proto_count: int = 512  # Proto: number of prototypes (URLB's num_protos)
    proto_tau: float = 0.1  # Proto: softmax temperature of the prototype scores (URLB's tau)
    proto_topk: int = 3  # Proto: the reward is the distance to the k-th nearest queued candidate (URLB's topk)
    proto_queue: int = 2048  # Proto: candidates kept, one per prototype enqueued per update (URLB's queue_size)
    proto_target_tau: float = 0.05  # Proto: Polyak rate of the target predictor (URLB's encoder_target_tau)


class RunningMeanStd(nn.Module):
    """Mean and variance of everything seen so far (Chan et al.'s parallel update), as buffers."""

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("var", torch.ones(shape))
        self.register_buffer("count", torch.tensor(1e-4))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        mean, var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, total = mean - self.mean, self.count + n
        self.mean.add_(delta * n / total)
        self.var.copy_((self.var * self.count + var * n + delta.pow(2) * self.count * n / total) / total)
        self.count.copy_(total)


class Explorer(nn.Module):
    """An intrinsic reward: `reward(batch)` for the agent's update, `update(batch)` trains the module."""

    name = ""

    def __init__(self, obs_dim: int, act_dim: int, config: ExplorerConfig, device: str | torch.device = "cpu") -> None:
        super().__init__()
        self.config = config
        self.build(obs_dim, act_dim)
        self.to(device)
        self.optimizer = torch.optim.Adam(self.param_groups())

    @property
    def skill_dim(self) -> int:
        """Columns of a one-hot skill the agent's observations carry (0: none)."""
        return 0

    def skill(self, seed: int, episode: int) -> torch.Tensor:
        """The skill of training episode `episode` (a function of it, so a resumed run draws the same)."""
        return torch.zeros(0)

    def build(self, obs_dim: int, act_dim: int) -> None:
        raise NotImplementedError

    def param_groups(self) -> list[dict[str, Any]]:
        return [{"params": [p for p in self.parameters() if p.requires_grad], "lr": self.config.lr}]

    def loss(self, batch: Batch) -> torch.Tensor:
        """Per-transition training loss, (B,)."""
        raise NotImplementedError

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        raise NotImplementedError

    def update(self, batch: Batch) -> Metrics:
        loss = self.loss(batch).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {f"explore/{self.name}_loss": loss.detach()}

    def checkpoint(self) -> dict[str, Any]:
        return {"module": self.state_dict(), "optimizer": self.optimizer.state_dict()}

    def restore(self, state: dict[str, Any]) -> None:
        self.load_state_dict(state["module"])
        self.optimizer.load_state_dict(state["optimizer"])


class RND(Explorer):
    name = "rnd"

    def build(self, obs_dim: int, act_dim: int) -> None:
        hidden, rep = self.config.hidden_sizes, self.config.rnd_rep_dim
        self.obs_stats = RunningMeanStd((obs_dim,))
        self.error_stats = RunningMeanStd()
        self.predictor = EnsembleMLP(1, obs_dim, hidden, rep)
        self.target = EnsembleMLP(1, obs_dim, hidden, rep)
        self.target.requires_grad_(False)  # a fixed random network: what is novel is what the predictor misses

    def _error(self, observations: torch.Tensor) -> torch.Tensor:
        x = ((observations - self.obs_stats.mean) / (self.obs_stats.var.sqrt() + 1e-8)).clamp(-5.0, 5.0)
        return (self.predictor(x)[0] - self.target(x)[0]).pow(2).mean(-1)

    def loss(self, batch: Batch) -> torch.Tensor:
        self.obs_stats.update(batch.observations)
        return self._error(batch.observations)

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        error = self._error(batch.observations)
        self.error_stats.update(error)
        return self.config.scale * error / (self.error_stats.var.sqrt() + 1e-8)


class ICM(Explorer):
    name = "icm"

    def build(self, obs_dim: int, act_dim: int) -> None:
        hidden = self.config.hidden_sizes[:1]  # URLB's ICM: one hidden layer
        self.forward_model = EnsembleMLP(1, obs_dim + act_dim, hidden, obs_dim)
        self.inverse_model = EnsembleMLP(1, 2 * obs_dim, hidden, act_dim)

    def _forward_error(self, batch: Batch) -> torch.Tensor:
        predicted = self.forward_model(torch.cat([batch.observations, batch.actions], -1))[0]
        return (predicted - batch.next_observations).norm(dim=-1)

    def loss(self, batch: Batch) -> torch.Tensor:
        actions = torch.tanh(self.inverse_model(torch.cat([batch.observations, batch.next_observations], -1))[0])
        return self._forward_error(batch) + (actions - batch.actions).norm(dim=-1)

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        return torch.log1p(self.config.scale * self._forward_error(batch))


class SkillExplorer(Explorer):
    """An agent conditioned on a one-hot skill, one drawn per episode (`skills` of them)."""

    skills = 0
    obs_dim = 0

    @property
    def skill_dim(self) -> int:
        return self.skills

    def skill(self, seed: int, episode: int) -> torch.Tensor:
        z = torch.zeros(self.skills)
        z[int(torch.randint(self.skills, (1,), generator=torch.Generator().manual_seed(seed * 1_000_003 + episode)))] = 1.0
        return z


class SMM(SkillExplorer):
    name = "smm"

    def build(self, obs_dim: int, act_dim: int) -> None:
        cfg = self.config
        self.obs_dim, self.skills = obs_dim, cfg.smm_skills
        width = obs_dim + cfg.smm_skills
        self.encoder = EnsembleMLP(1, width, (150, 150), 2 * cfg.smm_code_dim)  # mean and log-variance
        self.decoder = EnsembleMLP(1, cfg.smm_code_dim, (150, 150), width)
        self.discriminator = EnsembleMLP(1, obs_dim, self.config.hidden_sizes, cfg.smm_skills)

    def param_groups(self) -> list[dict[str, Any]]:
        vae = [*self.encoder.parameters(), *self.decoder.parameters()]
        return [{"params": vae, "lr": self.config.smm_vae_lr}, {"params": list(self.discriminator.parameters()),
                                                                 "lr": self.config.smm_discriminator_lr}]

    def _terms(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per transition: the VAE's reconstruction error (h(s|z)), its KL term, and q(z|s)'s cross-entropy."""
        obs, z = observations[:, : self.obs_dim], observations[:, self.obs_dim:]
        mean, log_var = self.encoder(observations)[0].chunk(2, dim=-1)
        code = mean + torch.randn_like(mean) * (0.5 * log_var).exp()
        reconstruction = (self.decoder(code)[0] - observations).pow(2)
        kl = -0.5 * (1 + log_var - mean.pow(2) - log_var.exp()).sum(-1)
        cross_entropy = nn.functional.cross_entropy(self.discriminator(obs)[0], z.argmax(-1), reduction="none")
        return reconstruction.sum(-1), kl, cross_entropy

    def loss(self, batch: Batch) -> torch.Tensor:
        reconstruction, kl, cross_entropy = self._terms(batch.observations)
        width = batch.observations.shape[-1]
        return self.config.smm_vae_beta * kl + reconstruction / width + cross_entropy  # URLB's VAE loss + q(z|s)'s

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        reconstruction, _, cross_entropy = self._terms(batch.observations)
        return self.config.scale * (reconstruction + math.log(self.skills) + cross_entropy)


class DIAYN(SkillExplorer):
    name = "diayn"

    def build(self, obs_dim: int, act_dim: int) -> None:
        self.obs_dim, self.skills = obs_dim, self.config.diayn_skills
        self.discriminator = EnsembleMLP(1, obs_dim, self.config.hidden_sizes, self.skills)

    def _log_q(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """log q(z | s') of every skill, and the batch's skill index."""
        logits = self.discriminator(batch.next_observations[:, : self.obs_dim])[0]
        return logits.log_softmax(-1), batch.observations[:, self.obs_dim:].argmax(-1)

    def loss(self, batch: Batch) -> torch.Tensor:
        log_q, z = self._log_q(batch)
        return -log_q.gather(-1, z[:, None])[:, 0]

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        log_q, z = self._log_q(batch)
        return self.config.scale * (log_q.gather(-1, z[:, None])[:, 0] + math.log(self.skills))


def sinkhorn_knopp(scores: torch.Tensor, iterations: int = 3) -> torch.Tensor:
    """Soft assignments of a batch (rows) to prototypes (columns) with equal mass per prototype (URLB's)."""
    q = (scores - scores.max()).exp().T
    q = q / q.sum()
    rows, cols = q.shape
    for _ in range(iterations):
        q = q * ((1.0 / rows) / q.sum(1)).unsqueeze(1)
        q = q * ((1.0 / cols) / q.sum(0)).unsqueeze(0)
    return (q / q.sum(0, keepdim=True)).T


class Proto(Explorer):
    name = "proto"
    queue: torch.Tensor
    queue_ptr: torch.Tensor

    def build(self, obs_dim: int, act_dim: int) -> None:
        cfg = self.config
        self.predictor = nn.Linear(obs_dim, cfg.proto_pred_dim)
        self.predictor_target = nn.Linear(obs_dim, cfg.proto_pred_dim)
        self.predictor_target.load_state_dict(self.predictor.state_dict())
        self.predictor_target.requires_grad_(False)
        self.projector = EnsembleMLP(1, cfg.proto_pred_dim, (cfg.proto_proj_dim,), cfg.proto_pred_dim)
        self.protos = nn.Linear(cfg.proto_pred_dim, cfg.proto_count, bias=False)
        self.register_buffer("queue", torch.zeros(cfg.proto_queue, cfg.proto_pred_dim))
        self.register_buffer("queue_ptr", torch.zeros((), dtype=torch.long))
        self.generator = torch.Generator().manual_seed(0)  # the candidates' draws, checkpointed

    def _normalize_protos(self) -> None:
        with torch.no_grad():
            self.protos.weight.copy_(nn.functional.normalize(self.protos.weight, dim=1))

    def loss(self, batch: Batch) -> torch.Tensor:
        self._normalize_protos()
        online = nn.functional.normalize(self.projector(self.predictor(batch.observations))[0], dim=1)
        log_p = (self.protos(online) / self.config.proto_tau).log_softmax(1)
        with torch.no_grad():
            target = nn.functional.normalize(self.predictor_target(batch.next_observations), dim=1)
            q = sinkhorn_knopp(self.protos(target) / self.config.proto_tau)
        return -(q * log_p).sum(1)

    def update(self, batch: Batch) -> Metrics:
        metrics = super().update(batch)
        with torch.no_grad():  # the target predictor follows slowly (URLB's encoder_target_tau)
            for target, online in zip(self.predictor_target.parameters(), self.predictor.parameters(), strict=True):
                target.lerp_(online, self.config.proto_target_tau)
        return metrics

    @torch.no_grad()
    def reward(self, batch: Batch) -> torch.Tensor:
        self._normalize_protos()
        z = nn.functional.normalize(self.predictor(batch.next_observations), dim=1)
        prob = self.protos(z).T.softmax(1).cpu()  # each prototype's pick among the batch
        picks = torch.multinomial(prob, 1, generator=self.generator)[:, 0].to(z.device)
        slots = (self.queue_ptr + torch.arange(len(picks), device=z.device)) % len(self.queue)
        self.queue[slots] = z[picks]
        self.queue_ptr.fill_(int(self.queue_ptr + len(picks)) % len(self.queue))
        distances = torch.cdist(z, self.queue)
        kth = distances.topk(self.config.proto_topk, dim=1, largest=False).values[:, -1]
        return self.config.scale * kth

    def checkpoint(self) -> dict[str, Any]:
        return {**super().checkpoint(), "generator": self.generator.get_state()}

    def restore(self, state: dict[str, Any]) -> None:
        super().restore(state)
        self.generator.set_state(state["generator"])


EXPLORERS: dict[str, type[Explorer]] = {"rnd": RND, "icm": ICM, "smm": SMM, "diayn": DIAYN, "proto": Proto}
SKILL_EXPLORERS = tuple(name for name, kind in EXPLORERS.items() if issubclass(kind, SkillExplorer))
