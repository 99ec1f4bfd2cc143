"""Networks: the shared Q-network of the method, and the actors/value nets the algorithms use.

Every network here is an *ensemble* of independent members evaluated as one batched computation
(`torch.baddbmm` over a member dimension) rather than a Python loop over modules: at batch 256 the
per-operator overhead dominates, so two critics in one op cost about as much as one.

Reduced precision (AlgoConfig.bf16): under `torch.autocast(dtype=torch.bfloat16)` the hidden layers
multiply in bfloat16, while every network's output layer (Q and next-state heads, action and value
outputs) stays float32, so Q-values, TD errors and losses are never rounded to bf16's 8-bit mantissa.
Without autocast all of this is plain float32.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class EnsembleLinear(nn.Module):
    """`n` independent linear layers applied at once: (n, B, in) -> (n, B, out)."""

    def __init__(self, n: int, in_features: int, out_features: int, full_precision: bool = False) -> None:
        super().__init__()
        self.n, self.in_features, self.out_features = n, in_features, out_features
        # Output layers: computed in the weights' dtype (float32) even under bf16 autocast.
        self.full_precision = full_precision
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Same distribution as nn.Linear's default init, drawn per member.
        bound = 1.0 / math.sqrt(self.in_features)
        for i in range(self.n):
            w = torch.empty(self.out_features, self.in_features)
            nn.init.kaiming_uniform_(w, a=math.sqrt(5))
            self.weight.data[i] = w.t()
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, members: int | None = None) -> torch.Tensor:
        """`members`: evaluate only the first `members` members (x then has that many)."""
        weight, bias = (self.weight, self.bias) if members is None else (self.weight[:members], self.bias[:members])
        if self.full_precision and torch.is_autocast_enabled(x.device.type):
            with torch.autocast(x.device.type, enabled=False):
                return self._affine(bias, x.to(weight.dtype), weight)
        return self._affine(bias, x, weight)

    @staticmethod
    def _affine(bias: torch.Tensor, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        if weight.shape[-1] == 1 and weight.shape[0] > 1:
            # One output column over several members (the critics' Q heads): MKL's batched GEMM takes
            # ~145 us for this at batch 256 with two members, a batched dot product ~30 us (the same
            # sums in another order: float32 rounding apart).
            return torch.linalg.vecdot(x, weight.transpose(1, 2)).unsqueeze(-1) + bias
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"n={self.n}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleMLP(nn.Module):
    """ReLU MLP of `n` members; input (B, d) is broadcast to every member, (n, B, d) is per member."""

    def __init__(self, n: int, in_dim: int, hidden_sizes: Sequence[int], out_dim: int | None) -> None:
        super().__init__()
        self.n = n
        layers: list[nn.Module] = []
        last = in_dim
        for h in hidden_sizes:
            layers += [EnsembleLinear(n, last, h), nn.ReLU()]
            last = h
        if out_dim is not None:
            layers.append(EnsembleLinear(n, last, out_dim, full_precision=True))
            last = out_dim
        self.layers = nn.Sequential(*layers)
        self.out_dim = last

    def forward(self, x: torch.Tensor, members: int | None = None) -> torch.Tensor:
        """`members`: only the first `members` members, (members, B, out)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n if members is None else members, -1, -1)
        if members is None:
            return self.layers(x)
        for layer in self.layers:
            x = layer(x, members) if isinstance(layer, EnsembleLinear) else layer(x)
        return x


class SharedQNetwork(nn.Module):
    """The paper's shared Q-network: trunk z = h_phi(s, a), Q = f_theta(z), s'_hat = g_psi(z).

    `ensemble_size` members (twin critics: 2), each with its own trunk and heads. The next-state head
    is trained by forward-dynamics pretraining (and the joint-loss variant); the TD losses only use
    the Q head, so vanilla and pretrained runs share exactly the same architecture.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        ensemble_size: int = 2,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.ensemble_size = obs_dim, act_dim, ensemble_size
        self.trunk = EnsembleMLP(ensemble_size, obs_dim + act_dim, hidden_sizes, out_dim=None)
        self.q_head = EnsembleLinear(ensemble_size, self.trunk.out_dim, 1, full_precision=True)
        self.dynamics_head = EnsembleLinear(ensemble_size, self.trunk.out_dim, obs_dim, full_precision=True)

    def features(self, obs: torch.Tensor, act: torch.Tensor, members: int | None = None) -> torch.Tensor:
        """Trunk features h_phi(s, a): (n, B, hidden) (`members`: the first few only)."""
        return self.trunk(torch.cat([obs, act], dim=-1), members)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, members: int | None = None) -> torch.Tensor:
        """Q-values of every member: (n, B); with `members`, of the first `members` only (the same
        numbers, without computing the rest: TD3's actor loss needs Q_1 alone)."""
        return self.q_head(self.features(obs, act, members), members).squeeze(-1)

    def predict_next(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Forward-dynamics prediction of every member: (n, B, obs_dim)."""
        return self.dynamics_head(self.features(obs, act))

    def q_and_next(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both heads from one trunk pass (the joint-loss variant needs both)."""
        z = self.features(obs, act)
        return self.q_head(z).squeeze(-1), self.dynamics_head(z)

    def pretrain_parameters(self) -> list[nn.Parameter]:
        """phi and psi: what Algorithm 1 updates."""
        return list(self.trunk.parameters()) + list(self.dynamics_head.parameters())


class DeterministicActor(nn.Module):
    """TD3-style actor: tanh-squashed MLP, actions in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        self.net = EnsembleMLP(1, obs_dim, hidden_sizes, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs)[0])


class GaussianActor(nn.Module):
    """IQL/AWAC-style actor: tanh mean and a state-independent log-std; acts by its mean."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
    ) -> None:
        super().__init__()
        self.net = EnsembleMLP(1, obs_dim, hidden_sizes, act_dim)
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.log_std_bounds = log_std_bounds

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic (deployed) action."""
        return torch.tanh(self.net(obs)[0])

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mean = self.forward(obs)
        log_std = self.log_std.clamp(*self.log_std_bounds)
        return torch.distributions.Normal(mean, log_std.exp()).log_prob(act).sum(-1)


class ValueNetwork(nn.Module):
    """State-value V(s) (IQL)."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        self.net = EnsembleMLP(1, obs_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)[0].squeeze(-1)
