"""The deployable policy: one `torch.export` program (.pt2) that takes raw observations and returns
clipped actions, with normalisation baked in. It loads with plain torch (`torch.export.load`), no
fdq import, and carries its metadata (feature names, dims, bounds, task spec) inside the file."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fdq_core.atomic import atomic_path
from fdq_core.data.dataset import Normalizer

METADATA_FILE = "fdq_policy.json"


class DeployablePolicy(nn.Module):
    """obs (B, obs_dim) -> clip(actor((obs - mean) / std), low, high)."""

    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor

    def __init__(self, actor: nn.Module, normalizer: Normalizer, low: float, high: float) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("mean", torch.as_tensor(normalizer.mean))
        self.register_buffer("std", torch.as_tensor(normalizer.std))
        self.low, self.high = float(low), float(high)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor((obs - self.mean) / self.std).clamp(self.low, self.high)


def export_policy(
    actor: nn.Module,
    normalizer: Normalizer,
    path: str | os.PathLike,
    metadata: dict[str, Any],
    low: float = -1.0,
    high: float = 1.0,
) -> Path:
    """Export to `path` (.pt2) atomically. `metadata` must be JSON-serialisable."""
    import copy

    path = Path(path)
    module = DeployablePolicy(copy.deepcopy(actor).cpu().eval(), normalizer, low, high).eval()
    obs_dim = int(normalizer.mean.shape[0])
    example = (torch.zeros(2, obs_dim),)
    batch = torch.export.Dim("batch", min=1, max=65536)
    program = torch.export.export(module, example, dynamic_shapes=({0: batch},))
    meta = {**metadata, "obs_dim": obs_dim, "action_low": low, "action_high": high, "format": "fdq-policy-1"}
    with atomic_path(path, suffix=".tmp.pt2") as tmp:
        torch.export.save(program, str(tmp), extra_files={METADATA_FILE: json.dumps(meta)})
    return path


def load_policy(path: str | os.PathLike) -> tuple[nn.Module, dict[str, Any]]:
    """(callable module, metadata). Exactly what a deployment without fdq would do."""
    extra = {METADATA_FILE: ""}
    program = torch.export.load(str(path), extra_files=extra)
    return program.module(), json.loads(extra[METADATA_FILE])
