"""Evaluators by name, for `fdq-train --eval NAME`: the plugin seam between fdq_core and the packages
that own an environment (fdq_ros owns the simulated arm; fdq_core must not import it).

A provider is a module, named in PROVIDERS, with `evaluators() -> dict[str, EvaluatorSpec]`; it is
imported by name only when an evaluation is asked for. Why a lazy import by name and not a package
entry point: entry points are read from installed metadata, so a source checkout run through
PYTHONPATH, a colcon build or an editable install made before a provider was added would not see
it until reinstalled; a module named here is found wherever it imports. A provider that is not
installed (fdq_core on its own) contributes no names, and the error for an unknown name lists those
that are there.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fdq_core.errors import FdqError

PolicyFn = Callable[[np.ndarray], np.ndarray]
Evaluator = Callable[[PolicyFn], dict[str, float]]
# Modules that provide evaluators, in lookup order (a later one cannot shadow an earlier name).
PROVIDERS = ("fdq_core.envs.pendulum", "fdq_core.envs.gym_tasks", "fdq_core.envs.dmc", "fdq_ros.sim.rollout")


class EvaluatorError(FdqError, ValueError):
    """An evaluator that is unknown, or that cannot evaluate this dataset's policy (other sizes)."""


@dataclass(frozen=True)
class EvaluatorSpec:
    """How to build one named evaluator, and what "best" means for it."""

    # (episodes=, seed=, horizon=, obs_dim=, act_dim=[, workers=]) -> Evaluator; raises EvaluatorError for
    # a policy of other sizes than the environment's (caught before training, not at the first evaluation);
    # `workers` (> 1: episodes over worker processes) is passed only when asked for
    make: Callable[..., Evaluator]
    metric: str  # the metric policy_best.pt2 maximises unless the user names another
    description: str = ""  # one line for --help
    # (policy, out, episodes=, seed=, horizon=) -> the MP4s written, for `--video` (None: cannot film);
    # with check=True only whether this machine can render (raises an FdqError saying why not)
    film: Callable[..., list] | None = None


def available_evaluators() -> dict[str, EvaluatorSpec]:
    """Every evaluator the installed providers offer, by name."""
    out: dict[str, EvaluatorSpec] = {}
    for name in PROVIDERS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # the provider's package is not installed
            if exc.name and name.startswith(exc.name):
                continue
            raise
        for key, spec in module.evaluators().items():
            out.setdefault(key, spec)
    return out


def find_evaluator(name: str) -> EvaluatorSpec | None:
    """The evaluator called `name`; None for "none"; EvaluatorError (one line, listing the
    available names) for an unknown one."""
    if name == "none":
        return None
    found = available_evaluators()
    if name not in found:
        raise EvaluatorError(f"--eval {name!r}: no such evaluator; use one of {['none', 'dataset', *sorted(found)]}")
    return found[name]
