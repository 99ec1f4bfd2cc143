"""The deployment monitor: the Q-network's trunk with a next-state head that still fits it after RL.

Why: the trunk h(s, a) was pretrained to predict s' through a linear head g, but RL moves the trunk
and leaves g stale. At the end of training the head is refit by ridge least squares on the final
trunk's features (closed form), so g(h(s, a)) predicts s' again, and the gap to the s' a robot
actually reaches is a per-step measure of "this is not the world the data came from".

The per-step score (SCORE) is the mean over state dimensions of ((predicted s' - observed s') / std)^2,
std the training normaliser's per-feature std (1 for a run without state normalisation): the
dynamics MSE of training, per transition. Its quantiles on held-out transitions are the calibration.

The monitor file (monitor.pt2, beside policy.pt2) is one `torch.export` program
(obs, action) -> predicted next obs, raw units, normalisation inside; it loads with plain
`torch.export.load` and carries the calibration in its metadata, written and verified by the same
machinery (atomic write, content hash, zip CRCs) as the policy file.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdq_core.batch import Batch
from fdq_core.data.dataset import Normalizer
from fdq_core.export import PolicyFileError, load_program, save_program
from fdq_core.networks import EnsembleLinear, EnsembleMLP, SharedQNetwork

FORMAT = "fdq-monitor-2"  # fdq-monitor-1: before its metadata was inside the content hash
READABLE_FORMATS = ("fdq-monitor-1", FORMAT)
QUANTILES = (0.5, 0.9, 0.95, 0.99, 0.999)
SCORE = "mean over state dims of ((predicted s' - observed s') / normaliser std)^2"
RIDGE = 1e-4  # ridge strength relative to the features' mean squared norm: keeps dead ReLU units solvable
MAX_FIT_ROWS = 100_000  # transitions the head is refit on (a seeded subsample beyond this)


class MonitorModule(nn.Module):
    """(obs, action) raw -> predicted next obs raw: member 0's trunk, a linear head, the normaliser."""

    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor
    weight: torch.Tensor
    bias: torch.Tensor

    def __init__(self, trunk: EnsembleMLP, weight: torch.Tensor, bias: torch.Tensor, normalizer: Normalizer,
                 act_dim: int, delta: bool) -> None:
        super().__init__()
        self.trunk = trunk
        self.obs_dim, self.act_dim = int(normalizer.mean.shape[0]), int(act_dim)
        self.register_buffer("weight", weight.detach().float().contiguous().clone())  # (hidden, obs_dim)
        self.register_buffer("bias", bias.detach().float().clone())  # (obs_dim,)
        self.register_buffer("mean", torch.as_tensor(normalizer.mean, dtype=torch.float32).clone())
        self.register_buffer("std", torch.as_tensor(normalizer.std, dtype=torch.float32).clone())
        self.delta = bool(delta)  # the head predicts s' - s (AlgoConfig.dynamics_target == "delta")

    def normalised(self, obs_n: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Predicted next obs in the normaliser's units, from a normalised obs."""
        z = self.trunk(torch.cat([obs_n, action], dim=-1))[0]
        pred = z @ self.weight + self.bias
        return pred + obs_n if self.delta else pred

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.normalised((obs - self.mean) / self.std, action) * self.std + self.mean


def member_trunk(critic: SharedQNetwork, member: int = 0) -> EnsembleMLP:
    """A one-member copy of one critic's trunk (on the CPU, float32), for export."""
    sizes = [layer.out_features for layer in critic.trunk.layers if isinstance(layer, EnsembleLinear)]
    trunk = EnsembleMLP(1, critic.obs_dim + critic.act_dim, sizes, out_dim=None)
    source = [layer for layer in critic.trunk.layers if isinstance(layer, EnsembleLinear)]
    target = [layer for layer in trunk.layers if isinstance(layer, EnsembleLinear)]
    with torch.no_grad():
        for dst, src in zip(target, source, strict=True):
            dst.weight.copy_(src.weight[member:member + 1].detach().cpu().float())
            dst.bias.copy_(src.bias[member:member + 1].detach().cpu().float())
    return trunk.eval().requires_grad_(False)


def step_scores(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """SCORE per transition, (B,), for prediction and target in the normaliser's units."""
    return ((prediction - target) ** 2).mean(dim=-1)


def ridge_head(features: torch.Tensor, targets: torch.Tensor, ridge: float = RIDGE) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares linear head (weight (hidden, out), bias (out,)) by the ridge normal equations on
    centred data (the bias unregularised), in float64: seconds for 100k x 256 on a CPU."""
    z, y = features.double(), targets.double()
    z_mean, y_mean = z.mean(0), y.mean(0)
    zc, yc = z - z_mean, y - y_mean
    gram = zc.T @ zc
    lam = ridge * max(float(gram.diagonal().mean()), 1e-12)
    weight = torch.linalg.solve(gram + lam * torch.eye(gram.shape[0], dtype=gram.dtype), zc.T @ yc)
    return weight.float(), (y_mean - z_mean @ weight).float()


@torch.no_grad()
def _features(trunk: EnsembleMLP, batch: Batch, chunk: int = 16384) -> torch.Tensor:
    x = torch.cat([batch.observations.cpu().float(), batch.actions.cpu().float()], dim=-1)
    return torch.cat([trunk(x[i:i + chunk])[0] for i in range(0, len(x), chunk)])


def _target(batch: Batch, delta: bool) -> torch.Tensor:
    nxt = batch.next_observations.cpu().float()
    return nxt - batch.observations.cpu().float() if delta else nxt


@torch.no_grad()
def fit_monitor(critic: SharedQNetwork, normalizer: Normalizer, fit: Batch, heldout: Batch | None,
                delta: bool, ridge: float = RIDGE) -> tuple[MonitorModule, dict[str, Any]]:
    """Refit member 0's next-state head on `fit` (normalised transitions) and calibrate on `heldout`
    (on `fit` itself when there is none: `calibrated_on` says which). The report holds the held-out
    MSE of the network's own head (stale after RL, or trained throughout with the joint loss) and of
    the refit one, and `calibration` (what goes into the monitor file)."""
    trunk = member_trunk(critic)
    head_w = critic.dynamics_head.weight[0].detach().cpu().float()
    head_b = critic.dynamics_head.bias[0, 0].detach().cpu().float()
    weight, bias = ridge_head(_features(trunk, fit), _target(fit, delta), ridge)
    module = MonitorModule(trunk, weight, bias, normalizer, critic.act_dim, delta).eval()
    calib = heldout if heldout is not None else fit
    z, target = _features(trunk, calib), _target(calib, delta)
    network_scores = step_scores(z @ head_w + head_b, target)
    refit_scores = step_scores(z @ weight + bias, target)
    scores = refit_scores.double().numpy()
    calibration = {
        "quantiles": {str(q): float(v) for q, v in zip(QUANTILES, np.quantile(scores, QUANTILES), strict=True)},
        "heldout_mse": float(scores.mean()),
        "score": SCORE,
        "calibrated_on": "heldout" if heldout is not None else "training",
        "transitions": len(scores),
    }
    report = {
        "network_head_heldout_mse": float(network_scores.mean()),
        "refit_head_heldout_mse": calibration["heldout_mse"],
        "fit_transitions": len(fit.observations),
        "calibration": calibration,
    }
    return module, report


def export_monitor(module: MonitorModule, path: str | os.PathLike, metadata: dict[str, Any],
                   calibration: dict[str, Any]) -> Path:
    """Write `module` to `path` (.pt2) atomically, `calibration` and the normaliser in its metadata."""
    module = copy.deepcopy(module).cpu().eval()
    obs_dim, act_dim = module.obs_dim, module.act_dim
    batch = torch.export.Dim("batch", min=1, max=65536)
    program = torch.export.export(module, (torch.zeros(2, obs_dim), torch.zeros(2, act_dim)),
                                  dynamic_shapes=({0: batch}, {0: batch}))
    meta = {**metadata, "obs_dim": obs_dim, "act_dim": act_dim, "calibration": calibration,
            "normalizer": {"mean": module.mean.tolist(), "std": module.std.tolist()}, "format": FORMAT}
    return save_program(program, path, meta, kind="monitor")


class LoadedMonitor:
    """A verified monitor file: `predict` the next observation, `score` a transition against the
    calibration (`calibration["quantiles"]`). numpy float32 in and out, raw units."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = str(path)
        if not os.path.isfile(self.path):
            raise FileNotFoundError(f"monitor file {self.path} does not exist: train with the monitor on "
                                    "(monitor.pt2 beside policy.pt2 in the run's output directory)")
        self.module, self.metadata = load_program(self.path, kind="monitor")
        try:
            if self.metadata.get("format") not in READABLE_FORMATS:
                raise ValueError(f"format {self.metadata.get('format')!r}, expected {FORMAT!r}")
            self.obs_dim, self.act_dim = int(self.metadata["obs_dim"]), int(self.metadata["act_dim"])
            self.calibration: dict[str, Any] = dict(self.metadata["calibration"])
            self._std = np.asarray(self.metadata["normalizer"]["std"], np.float32).reshape(self.obs_dim)
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"monitor file {self.path} is not an fdq monitor ({exc}): "
                                  "train again with the monitor on") from exc

    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Predicted next observation, (obs_dim,) float32 (or (B, obs_dim) for batches)."""
        o = torch.as_tensor(np.asarray(obs, np.float32)).reshape(-1, self.obs_dim)
        a = torch.as_tensor(np.asarray(action, np.float32)).reshape(-1, self.act_dim)
        with torch.inference_mode():
            out = self.module(o, a).numpy()
        return out.reshape(np.shape(obs)).astype(np.float32, copy=False)

    def score(self, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> float:
        """The per-step score (SCORE) of one observed transition."""
        return float(self.scores(np.reshape(obs, (1, -1)), np.reshape(action, (1, -1)),
                                 np.reshape(next_obs, (1, -1)))[0])

    def scores(self, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """The per-step scores of a batch of transitions, (B,) float64 (one program call)."""
        next_obs = np.asarray(next_obs, np.float32).reshape(-1, self.obs_dim)
        error = (self.predict(np.reshape(obs, (-1, self.obs_dim)), action) - next_obs) / self._std
        return np.mean(np.square(error, dtype=np.float64), axis=1)
