"""Offline-RL algorithms on the shared Q-network, by name."""

from __future__ import annotations

from typing import Any

from fdq_core.algos.awac import AWAC
from fdq_core.algos.base import AlgoConfig, OfflineAlgorithm
from fdq_core.algos.bc import BC, FilteredBC
from fdq_core.algos.bcq import BCQ
from fdq_core.algos.cql import CQL
from fdq_core.algos.iql import IQL
from fdq_core.algos.iris import IRIS
from fdq_core.algos.td3 import TD3
from fdq_core.algos.td3_bc import TD3BC

ALGORITHMS: dict[str, type[OfflineAlgorithm]] = {cls.name: cls for cls in (TD3BC, IQL, TD3, CQL, AWAC, BCQ, IRIS, BC, FilteredBC)}


def algorithm_class(name: str) -> type[OfflineAlgorithm]:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {sorted(ALGORITHMS)}") from None


def make_algo_config(name: str, overrides: dict[str, Any] | None = None) -> AlgoConfig:
    """The algorithm's config with `overrides` applied; unknown keys are an error, not ignored."""
    cls = algorithm_class(name).config_class
    overrides = dict(overrides or {})
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"{name} has no setting(s) {unknown}; its settings are {sorted(known)}")
    return cls(**overrides)


__all__ = ["ALGORITHMS", "AlgoConfig", "OfflineAlgorithm", "algorithm_class", "make_algo_config"]
