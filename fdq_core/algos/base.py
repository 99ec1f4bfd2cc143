"""What every offline-RL algorithm of fdq shares: the shared Q-network critics, their targets, and
forward-dynamics pretraining of the critics' trunks (the paper's Algorithm 1).

`OfflineAlgorithm.update` is a template, the same for every algorithm: the algorithm's gradient
steps (`update_step`), then its target networks' Polyak updates (`update_targets`), both under the
configured precision, then the update counter. An algorithm subclasses it and fills in only what is
its own:

- `build()`: the actor (and any extra nets), with `target_network` for Polyak copies and `register`
  for what else goes into checkpoints;
- `next_value(batch)`: the value it bootstraps from s' (the base turns it into the TD target);
- `actor_loss(batch)`: its actor's loss;
- and, where it has more phases or other losses, `critic_loss`, `update_step`, `update_targets`.

Pretraining, the joint-loss and frozen-trunk variants, target syncing and state (de)serialisation
live here, so they are identical across algorithms and vanilla and pretrained runs differ only in
the pretraining switch.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Hashable, Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar, final

import torch
from torch import nn

from fdq_core.batch import Batch, TensorBatchSampler
from fdq_core.config_cli import check_finite
from fdq_core.data.dataset import TransitionDataset
from fdq_core.networks import SharedQNetwork

DYNAMICS_TARGETS = ("next_state", "delta")
# state_dict keys of every algorithm; `register` adds the algorithm's own after these.
_BASE_STATE = (
    "critic", "critic_target", "actor", "critic_optimizer", "dynamics_optimizer", "phase", "num_updates"
)

ModuleT = TypeVar("ModuleT", bound=nn.Module)
# What an update returns: detached 0-d tensors, left on the device. The trainer sums them there and
# reads them (one host sync) at its log interval; a float per metric per step would stall a GPU
# update on the host 4-8 times a step.
Metrics = dict[str, torch.Tensor]


@dataclass
class AlgoConfig:
    """Settings common to every algorithm."""

    hidden_sizes: tuple[int, ...] = (256, 256)  # trunk (and actor) MLP widths
    n_critics: int = 2  # shared Q-networks in the critic ensemble (twin critics: 2)
    critic_lr: float = 3e-4  # Adam learning rate of the critics
    actor_lr: float = 3e-4  # Adam learning rate of the actor
    gamma: float = 0.99  # discount factor
    tau: float = 0.005  # Polyak rate of the target networks
    pretrain_lr: float = 3e-4  # Adam learning rate of forward-dynamics pretraining (phi, psi)
    dynamics_target: str = "next_state"  # what g_psi predicts: "next_state" (the paper) or "delta" (s' - s)
    joint_loss_weight: float = 0.0  # > 0: add weight * dynamics loss to the critic loss throughout (App. B)
    freeze_trunk: bool = False  # after pretraining, train only the linear Q head (App. G)
    fused_optimizer: bool = True  # fused Adam kernels: same maths, fewer operator launches
    # Hidden-layer matmuls in bfloat16 (autocast; float32 weights, optimiser state, output layers and
    # losses). CHANGES the numbers at bf16 rounding (test/core/test_fast_paths.py bounds how far they move);
    # about 1.3x (TD3+BC) to 2.5x (CQL) faster on CPUs with AVX512-BF16/AMX; refused on a device
    # without native bf16 (fdq_core/precision.py), where it is slower. Off: plain float32.
    bf16: bool = False

    def __post_init__(self) -> None:
        check_finite(self)  # a NaN or infinite learning rate or weight trains a NaN policy
        self.hidden_sizes = tuple(int(h) for h in self.hidden_sizes)
        if self.n_critics < 1 or any(h < 1 for h in self.hidden_sizes):
            raise ValueError(f"n_critics must be >= 1 and every hidden size >= 1, got n_critics {self.n_critics}, "
                             f"hidden_sizes {list(self.hidden_sizes)}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 < self.tau <= 1.0):
            raise ValueError(f"gamma and tau must be in (0, 1], got gamma {self.gamma:g}, tau {self.tau:g}")
        if self.dynamics_target not in DYNAMICS_TARGETS:
            raise ValueError(f"dynamics_target must be one of {DYNAMICS_TARGETS}, got {self.dynamics_target!r}")


def make_optimizer(params: Iterable[nn.Parameter], lr: float, fused: bool) -> torch.optim.Adam:
    params = list(params)
    if fused:
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr, foreach=True)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, as one fused op over all tensors."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


class OfflineAlgorithm:
    """Base of every algorithm: critics = an ensemble of shared Q-networks with target copies."""

    name: ClassVar[str] = "base"
    config_class: ClassVar[type[AlgoConfig]] = AlgoConfig
    # True: the actor steps on gradients of its own parameters only (`actor_step`), for actor losses
    # that run through the critics, whose weight gradients would be wasted work.
    actor_grads_only: ClassVar[bool] = False
    # False: the algorithm trains no Q-network (behaviour cloning), so forward-dynamics pretraining,
    # the joint loss, the deployment monitor and the feature rank do not apply to it.
    uses_q_network: ClassVar[bool] = True
    # The episodes it trains on unless TrainConfig.episode_filter says otherwise: "all", or "success"
    # (filtered behaviour cloning).
    episode_filter: ClassVar[str] = "all"
    # Whether it trains on states standardised with the dataset's statistics unless
    # TrainConfig.normalize_states says otherwise (TD3+BC's recipe, and fdq's default).
    normalize_states: ClassVar[bool] = True

    actor: nn.Module  # created by build(): deterministic forward in [-1, 1], the deployed policy
    actor_optimizer: torch.optim.Optimizer  # created by build(), used by the base's `update_actor`

    def __init__(self, obs_dim: int, act_dim: int, config: AlgoConfig, device: str = "cpu") -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.device = torch.device(device)
        self._targets: list[tuple[nn.Module, nn.Module]] = []
        self._extra_modules: dict[str, nn.Module] = {}
        self._extra_optimizers: dict[str, torch.optim.Optimizer] = {}
        self.critic = SharedQNetwork(obs_dim, act_dim, config.hidden_sizes, config.n_critics).to(self.device)
        self.critic_target = self.target_network(self.critic)
        self.critic_optimizer = make_optimizer(self.critic.parameters(), config.critic_lr, config.fused_optimizer)
        self.dynamics_optimizer = make_optimizer(
            self.critic.pretrain_parameters(), config.pretrain_lr, config.fused_optimizer
        )
        self.phase = "pretrain"
        self.num_updates = 0
        self.build()

    # --- the update template --------------------------------------------------------------------
    @final
    def update(self, batch: Batch) -> Metrics:
        """One RL update. The gradient steps and the target updates run in one `precision()` context,
        so AlgoConfig.bf16 covers every algorithm without any of them having to remember it (one
        context, not one per phase: autocast's cache of bf16 weight copies lives as long as it does,
        and the numbers depend on that). Override the hooks, not this."""
        metrics = self.update_body(batch)
        self.num_updates += 1
        return metrics

    @final
    def update_body(self, batch: Batch) -> Metrics:
        """An update's tensor work without its counter: what a CUDA graph captures (fdq_core/graphs.py)."""
        with self.precision():
            metrics = self.update_step(batch)
            self.update_targets()
        return metrics

    def update_variant(self) -> Hashable:
        """What of the coming update's Python control flow changes from one update to the next (TD3's
        delayed actor step); a captured update is one CUDA graph per variant. Nothing, by default."""
        return None

    def precision(self) -> contextlib.AbstractContextManager[Any]:
        """bf16 autocast when AlgoConfig.bf16 is on, else nothing."""
        if self.config.bf16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    # --- hooks: what each algorithm provides ------------------------------------------------------
    def build(self) -> None:
        """Create `self.actor` (and `self.actor_optimizer`) and any extra nets; `register` what else
        is checkpointed."""
        raise NotImplementedError

    def next_value(self, batch: Batch) -> torch.Tensor:
        """The value of s' that the TD target bootstraps from, per transition (B,), computed without
        gradients. What distinguishes the algorithms' critics; `td_target` does the rest."""
        raise NotImplementedError

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        """The actor's loss and any metrics of its own; `update_actor` steps on it."""
        raise NotImplementedError

    def update_step(self, batch: Batch) -> Metrics:
        """The gradient steps of one update, with their metrics; by default the critics', then the
        actor's. Algorithms with more phases (IQL's V, BCQ's VAE) or delays (TD3) override it."""
        metrics = self.update_critic(batch)
        metrics.update(self.update_actor(batch))
        return metrics

    def update_targets(self) -> None:
        """After the gradient steps: Polyak-average every `target_network` toward its source, in
        creation order. TD3 delays this; BCQ also refreshes its policy's critic snapshot here."""
        for target, source in self._targets:
            soft_update(target, source, self.config.tau)

    def attach_dataset(self, dataset: TransitionDataset, sampler: TensorBatchSampler) -> None:
        """Before the first update, the trainer hands over the transitions it trains on: `dataset`'s rows,
        as `sampler` holds them (normalised, on the device). For an algorithm that learns from more than
        one transition at a time (IRIS: the state k steps later in the same episode); the others need
        nothing but their batches."""

    # --- the critic ---------------------------------------------------------------------------------
    def bellman_backup(self, batch: Batch, next_value: torch.Tensor) -> torch.Tensor:
        """r + gamma * (1 - terminal) * next_value, the one Bellman backup of every algorithm
        (time-outs are not terminal: they bootstrap)."""
        return batch.rewards + self.config.gamma * (1.0 - batch.dones) * next_value

    @torch.no_grad()
    def td_target(self, batch: Batch) -> torch.Tensor:
        """The regression target of every critic: the Bellman backup of `next_value`."""
        return self.bellman_backup(batch, self.next_value(batch))

    def critic_values(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Q of every critic on the batch, and the joint-loss dynamics term when that variant is on."""
        if self.config.joint_loss_weight > 0:
            q, prediction = self.critic.q_and_next(batch.observations, batch.actions)
            return q, self.config.joint_loss_weight * self.dynamics_loss(prediction, batch)
        return self.critic(batch.observations, batch.actions), None

    def critic_loss(self, batch: Batch, q: torch.Tensor) -> tuple[torch.Tensor, Metrics]:
        """TD loss of the critics' `q`, summed over critics, and any metrics of its own. CQL adds its
        conservative penalty here."""
        target = self.td_target(batch)
        return ((q - target) ** 2).mean(dim=1).sum(), {}

    def update_critic(self, batch: Batch) -> Metrics:
        """One step of every critic on `critic_loss` (plus the joint-loss dynamics term when it is on)."""
        q, dynamics = self.critic_values(batch)
        loss, extra = self.critic_loss(batch, q)
        metrics = self.critic_step(loss, dynamics)
        metrics["charts/q_mean"] = q.mean().detach()
        return {**metrics, **extra}

    def critic_step(self, loss: torch.Tensor, dynamics: torch.Tensor | None) -> Metrics:
        metrics = {"losses/critic_loss": loss.detach()}
        if dynamics is not None:
            metrics["losses/dynamics_loss"] = dynamics.detach() / (
                self.config.joint_loss_weight * self.config.n_critics
            )
            loss = loss + dynamics
        self.optimizer_step(self.critic_optimizer, loss)
        return metrics

    # --- the actor and the optimiser steps ----------------------------------------------------------
    def update_actor(self, batch: Batch) -> Metrics:
        """One step of the actor on `actor_loss`."""
        loss, metrics = self.actor_loss(batch)
        if self.actor_grads_only:
            self.actor_step(loss, self.actor_optimizer)
        else:
            self.optimizer_step(self.actor_optimizer, loss)
        return {"losses/actor_loss": loss.detach(), **metrics}

    @staticmethod
    def optimizer_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        """One step of `optimizer` on `loss`: zero_grad, backward, step, in that order for every phase
        (pretraining, critics, actors, V, VAE, temperatures)."""
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    def actor_step(self, loss: torch.Tensor, optimizer: torch.optim.Optimizer) -> None:
        """Optimiser step on `loss` for `optimizer`'s parameters only. The same gradients as
        `loss.backward()` for them, without computing the critics' weight gradients an actor loss also
        reaches (the critic step zeroes those before its own backward anyway)."""
        params = [p for group in optimizer.param_groups for p in group["params"] if p.requires_grad]
        grads = torch.autograd.grad(loss, params)
        optimizer.zero_grad(set_to_none=True)
        for p, g in zip(params, grads, strict=True):
            p.grad = g
        optimizer.step()

    # --- what is checkpointed -----------------------------------------------------------------------
    def target_network(self, source: ModuleT) -> ModuleT:
        """A frozen copy of `source` that `update_targets` Polyak-averages toward it. Checkpointed like
        any module: the critic target by the base, others via `register`."""
        target = copy.deepcopy(source).requires_grad_(False)
        self._targets.append((target, source))
        return target

    def register(self, **named: nn.Module | torch.optim.Optimizer) -> None:
        """Checkpoint these modules and optimisers under these names (state_dict keys), after the
        critics, the actor and the critic/dynamics optimisers, in the order given. Called from
        `build()`, so that no algorithm lists its state by overriding `modules()`/`optimizers()`."""
        for key, item in named.items():
            if key in _BASE_STATE or key in self._extra_modules or key in self._extra_optimizers:
                raise ValueError(f"{key!r} is already part of the state")
            if isinstance(item, nn.Module):
                self._extra_modules[key] = item
            elif isinstance(item, torch.optim.Optimizer):
                self._extra_optimizers[key] = item
            else:
                raise TypeError(f"{key!r}: expected an nn.Module or an Optimizer, got {type(item).__name__}")

    def modules(self) -> dict[str, nn.Module]:
        """Everything with weights, by name, for checkpoints."""
        base = {"critic": self.critic, "critic_target": self.critic_target, "actor": self.actor}
        return {**base, **self._extra_modules}

    def nonfinite_weights(self) -> list[str]:
        """The networks holding a NaN or infinite weight (a diverged run: none may be checkpointed or
        exported). One host sync per network: call it at checkpoints, not per update."""
        return [name for name, module in self.modules().items()
                if not all(bool(torch.isfinite(p).all()) for p in module.parameters())]

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Every optimiser, by name, for checkpoints (and the trainer's actor learning-rate schedule)."""
        return {
            "critic_optimizer": self.critic_optimizer,
            "dynamics_optimizer": self.dynamics_optimizer,
            **self._extra_optimizers,
        }

    # --- forward-dynamics pretraining ---------------------------------------------------------------
    def dynamics_target(self, batch: Batch) -> torch.Tensor:
        if self.config.dynamics_target == "delta":
            return batch.next_observations - batch.observations
        return batch.next_observations

    def dynamics_loss(self, prediction: torch.Tensor, batch: Batch) -> torch.Tensor:
        """Mean squared error of g_psi(h_phi(s, a)) against s' (normalised), summed over critics."""
        return ((prediction - self.dynamics_target(batch)) ** 2).mean(dim=(1, 2)).sum()

    def pretrain_update(self, batch: Batch) -> Metrics:
        """Algorithm 1: one step on the dynamics loss, updating the trunks (phi) and next-state heads (psi)."""
        with self.precision():
            loss = self.dynamics_loss(self.critic.predict_next(batch.observations, batch.actions), batch)
        self.optimizer_step(self.dynamics_optimizer, loss)
        return {"pretrain/dynamics_loss": loss.detach() / self.config.n_critics}

    @torch.no_grad()
    def dynamics_mse(self, batch: Batch) -> float:
        """Per-critic mean dynamics MSE (for held-out data)."""
        prediction = self.critic.predict_next(batch.observations, batch.actions)
        return self.dynamics_loss(prediction, batch).item() / self.config.n_critics

    def start_training(self) -> None:
        """Switch from pretraining to RL: every critic target starts from the pretrained critic."""
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.phase = "train"
        self._apply_phase()

    def _apply_phase(self) -> None:
        if self.phase == "train" and self.config.freeze_trunk:
            self.critic.trunk.requires_grad_(False)

    # --- acting and state ---------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, observations: torch.Tensor) -> torch.Tensor:
        """Deterministic actions for normalised observations."""
        return self.actor(observations)

    def explore(self, observations: torch.Tensor) -> torch.Tensor:
        """Actions in [-1, 1] that collect data online (fdq_core/online.py), for normalised observations.
        Only the online algorithms (SAC, TD3) have one: offline ones never act in an environment."""
        raise NotImplementedError(f"{self.name} is not an online algorithm")

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {k: m.state_dict() for k, m in self.modules().items()}
        state.update({k: o.state_dict() for k, o in self.optimizers().items()})
        state["phase"] = self.phase
        state["num_updates"] = self.num_updates
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, m in self.modules().items():
            m.load_state_dict(state[k])
        for k, o in self.optimizers().items():
            o.load_state_dict(state[k])
        self.phase = state["phase"]
        self.num_updates = int(state["num_updates"])
        self._apply_phase()
