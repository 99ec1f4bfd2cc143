"""Behaviour cloning, the baseline every offline-RL result is read against: an MLP actor regressed on
the dataset's actions, by mean squared error (a tanh actor) or by Gaussian negative log-likelihood
(IQL's actor with its learned log-std, deployed at its mean). "Filtered BC" (robomimic's BC on the
good data) is the same algorithm on the successful episodes only: `filtered_bc`, or `bc` with
`fdq-train --filter success`.

BC has no Q-network, so forward-dynamics pretraining does not apply: the trainer refuses a
pretraining rate or joint loss for it (`uses_q_network`). The base class still builds the shared
Q-network it builds for every algorithm; BC never trains or reads it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fdq_core.algos.base import AlgoConfig, Metrics, OfflineAlgorithm, make_optimizer
from fdq_core.batch import Batch
from fdq_core.networks import DeterministicActor, GaussianActor

BC_LOSSES = ("mse", "gaussian")


@dataclass
class BCConfig(AlgoConfig):
    loss: str = "mse"  # "mse": tanh actor, squared error on actions; "gaussian": NLL of a Gaussian actor

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.loss not in BC_LOSSES:
            raise ValueError(f"loss must be one of {BC_LOSSES}, got {self.loss!r}")


class BC(OfflineAlgorithm):
    name = "bc"
    config_class = BCConfig
    config: BCConfig
    actor: DeterministicActor | GaussianActor
    uses_q_network = False

    def build(self) -> None:
        actor_class = GaussianActor if self.config.loss == "gaussian" else DeterministicActor
        self.actor = actor_class(self.obs_dim, self.act_dim, self.config.hidden_sizes).to(self.device)
        self.actor_optimizer = make_optimizer(self.actor.parameters(), self.config.actor_lr, self.config.fused_optimizer)
        self.register(actor_optimizer=self.actor_optimizer)

    def update_step(self, batch: Batch) -> Metrics:
        """The actor's step only: no critic to train."""
        return self.update_actor(batch)

    def update_targets(self) -> None:
        """Nothing to average: the base's critic target follows a critic BC never trains."""

    def actor_loss(self, batch: Batch) -> tuple[torch.Tensor, Metrics]:
        if isinstance(self.actor, GaussianActor):
            return -self.actor.log_prob(batch.observations, batch.actions).mean(), {}
        return ((self.actor(batch.observations) - batch.actions) ** 2).mean(), {}


class FilteredBC(BC):
    """BC on the episodes that end in a task end (success in the Lift and Can specs) only."""

    name = "filtered_bc"
    episode_filter = "success"
