"""The environments an online run collects in, under one name: gymnasium's tasks (gym_tasks: the
locomotion ones and Pendulum) and DeepMind Control's, made as ExoRL makes them (dmc). A DeepMind
Control task is a GymTask without score references whose env_id says where it comes from
("dm_control/walker_walk"), so a run's config, summary and replay file name it like any other."""

from __future__ import annotations

from typing import Any

from fdq_core.envs import dmc
from fdq_core.envs.gym_tasks import TASKS, GymTask, PolicyFn, TaskEnv, TaskError

DMC_PREFIX = "dm_control/"


def names() -> list[str]:
    """The names `fdq-train-online --env` offers (any other domain_task of dm_control's suite works too)."""
    return sorted(TASKS) + list(dmc.EVALUATORS)


def find(name: str) -> GymTask:
    if name in TASKS:
        return TASKS[name]
    try:
        dmc.split_name(name)
    except dmc.DMCError:
        raise TaskError(f"unknown task {name!r}: use one of {names()} (or another DeepMind Control "
                        "domain_task)") from None
    return GymTask(name, DMC_PREFIX + name)


def is_dmc(task: GymTask) -> bool:
    return task.env_id.startswith(DMC_PREFIX)


def make_env(task: GymTask, seed: int = 1) -> Any:
    """An env with reset(seed), step(action in [-1, 1]), obs_dim, act_dim, horizon and close()."""
    return dmc.DMCEnv(task.name, seed) if is_dmc(task) else TaskEnv(task)


def evaluate(task: GymTask, policy: PolicyFn, episodes: int, seed: int) -> dict[str, float]:
    if is_dmc(task):
        return dmc.evaluate(task.name, policy, episodes=episodes, seed=seed)
    from fdq_core.envs.gym_tasks import evaluate as gym_evaluate

    return gym_evaluate(task, policy, episodes=episodes, seed=seed)
