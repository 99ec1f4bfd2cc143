"""The command bounds a run trains and exports with, and the [-1, 1] action space its networks see.

Why: the actors are tanh-squashed and TD3's noise and BCQ's perturbation are scaled for [-1, 1]. A task
whose command bounds are wider (a joint-position target of +-2.5 rad) or narrower (a servo twist of
+-0.05 m/s) is learnt in [-1, 1], each axis mapped affinely from [low, high], and the exported policy
maps its output back to the command. Bounds of exactly [-1, 1] on every axis are the identity: the
dataset's actions and the policy's outputs are used as they are, bit for bit as before this map.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True, eq=False)
class ActionBounds:
    """Per-axis command bounds; `scaled`: the networks act in [-1, 1], mapped to [low, high]."""

    low: np.ndarray  # (act_dim,) float64
    high: np.ndarray  # (act_dim,) float64
    scaled: bool  # False: actions used as they are (the bounds are [-1, 1], or a run from before the map)

    @classmethod
    def of(cls, bounds: Any, act_dim: int, scaled: bool | None = None) -> ActionBounds:
        """From (low, high), each a number or one per axis; `scaled` None: wherever they are not [-1, 1]."""
        low, high = (np.broadcast_to(np.asarray(b, dtype=np.float64), (act_dim,)).copy() for b in bounds)
        if np.any(low >= high) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"action bounds must be finite with low < high on every axis (low={low.tolist()}, "
                             f"high={high.tolist()})")
        unit = bool(np.all(low == -1.0) and np.all(high == 1.0))
        return cls(low, high, (not unit) if scaled is None else scaled)

    @property
    def mid(self) -> np.ndarray:
        return (self.high + self.low) / 2.0

    @property
    def half(self) -> np.ndarray:
        return (self.high - self.low) / 2.0

    def to_unit(self, actions: np.ndarray) -> np.ndarray:
        """Dataset actions (in [low, high]) -> the networks' [-1, 1]; unchanged when not scaled."""
        if not self.scaled:
            return actions
        return np.clip((np.asarray(actions, np.float64) - self.mid) / self.half, -1.0, 1.0).astype(np.float32)

    def state(self) -> dict[str, Any]:
        """What a checkpoint records to export as its run did."""
        return {"action_bounds": [self.low.tolist(), self.high.tolist()], "action_scaled": self.scaled}

    @classmethod
    def from_state(cls, export: dict[str, Any], act_dim: int) -> ActionBounds:
        """A checkpoint's export settings; one written before the map (no `action_scaled`) clamps only."""
        bounds: Sequence[Any] = export["action_bounds"]
        return cls.of(bounds, act_dim, scaled=bool(export.get("action_scaled", False)))

    def metadata(self) -> dict[str, Any]:
        """The policy file's action_low / action_high (numbers where every axis has the same bound)."""
        def one(v: np.ndarray) -> float | list[float]:
            return float(v[0]) if np.all(v == v[0]) else v.tolist()
        return {"action_low": one(self.low), "action_high": one(self.high), "action_scaled": self.scaled}
