"""DeepMind Control tasks as ExoRL makes them (its dmc.py, state observations): `suite.load(domain,
task, task_kwargs={"random": seed}, environment_kwargs={"flat_observation": True})`, the flat
observation as float32, actions in [-1, 1] (scaled to the task's bounds), no action repeat, episodes
of the suite's 1000 steps with discount 1 (DeepMind Control's tasks never end).

For ExoRL's data (fdq_core/data/exorl.py): `relabel` recomputes an episode's rewards for a task from
its stored physics states, as ExoRL's relable_episode does before offline training; and the tasks are
evaluators (`fdq-train --eval walker_walk`). Tasks: dm_control's suite, and ExoRL's own point-mass
maze (`point_mass_maze_reach_top_right` etc., fdq_core/envs/point_mass_maze.py).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

from fdq_core.errors import FdqError

PolicyFn = Callable[[np.ndarray], np.ndarray]
# ExoRL's task names (domain_task) offered as evaluators; any suite task works with make().
EVALUATORS = ("walker_walk", "walker_run", "walker_stand", "cheetah_run", "quadruped_walk",
              "point_mass_maze_reach_top_right", "point_mass_maze_reach_bottom_right")


class DMCError(FdqError, ValueError):
    """A task name that is not domain_task of dm_control's suite, or a policy of other sizes."""


def _suite():
    # dm_control imports a renderer at import; without a display, EGL (headless) instead of GLFW's warning
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import suite

    return suite


def split_name(name: str) -> tuple[str, str]:
    """ExoRL's task name -> (domain, task): walker_walk -> (walker, walk), cup_catch -> (ball_in_cup, catch),
    point_mass_maze_reach_top_right -> (point_mass_maze, reach_top_right), as ExoRL's dmc.make."""
    from fdq_core.envs import point_mass_maze as maze

    if name.startswith(maze.DOMAIN + "_"):
        task = name[len(maze.DOMAIN) + 1:]
        if task not in maze.tasks():
            raise DMCError(f"point-mass maze task {name!r}: use one of "
                           f"{[maze.DOMAIN + '_' + t for t in maze.tasks()]}")
        return maze.DOMAIN, task
    domain, _, task = name.partition("_")
    domain = {"cup": "ball_in_cup"}.get(domain, domain)
    if (domain, task) not in _suite().ALL_TASKS:
        raise DMCError(f"DeepMind Control task {name!r}: not domain_task of dm_control's suite "
                       "(e.g. walker_walk, cheetah_run)")
    return domain, task


def _load(domain: str, task: str, seed: int) -> Any:
    from fdq_core.envs import point_mass_maze as maze

    flat = {"flat_observation": True}
    if domain == maze.DOMAIN:
        _suite()  # the renderer's environment, as for the suite's tasks
        return maze.load(task, seed, environment_kwargs=flat)
    return _suite().load(domain, task, task_kwargs={"random": seed}, environment_kwargs=flat)


class DMCEnv:
    """One task: `reset(seed)` and `step(action in [-1, 1])` -> (observation, reward, terminated,
    truncated), the observation the suite's flat one as float32."""

    def __init__(self, name: str, seed: int = 1) -> None:
        domain, task = split_name(name)
        self.name = name
        self.env = _load(domain, task, seed)
        spec = self.env.action_spec()
        self.low, self.high = np.asarray(spec.minimum, np.float64), np.asarray(spec.maximum, np.float64)
        self.act_dim = int(np.prod(spec.shape))
        self.obs_dim = int(self.env.observation_spec()["observations"].shape[0])
        limit = getattr(self.env, "_step_limit", float("inf"))  # the suite's time limit in steps (1000)
        self.horizon = int(limit) if limit != float("inf") else 0

    def _obs(self, time_step: Any) -> np.ndarray:
        return np.asarray(time_step.observation["observations"], np.float32)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:  # a fresh episode stream per seed, as ExoRL's env per seed
            self.env.task.random.seed(int(seed))
        return self._obs(self.env.reset())

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        a = np.clip(np.asarray(action, np.float64).reshape(self.act_dim), -1.0, 1.0)
        time_step = self.env.step(self.low + (a + 1.0) * 0.5 * (self.high - self.low))
        ended = time_step.last()
        terminated = bool(ended and time_step.discount == 0)
        return self._obs(time_step), float(time_step.reward or 0.0), terminated, bool(ended and not terminated)

    def physics_state(self) -> np.ndarray:
        """The simulator's state now (positions, velocities, activations), what `relabel` takes a reward from."""
        return np.asarray(self.env.physics.get_state(), np.float64).copy()

    def close(self) -> None:
        self.env.close()


def relabel(name: str, physics: np.ndarray) -> np.ndarray:
    """The task's reward at each stored physics state (rows of `physics`), as ExoRL's relable_episode."""
    env = DMCEnv(name)
    physics = np.asarray(physics)
    width = len(env.physics_state())
    if physics.ndim != 2 or physics.shape[1] != width:
        raise DMCError(f"relabelling for {name}: its simulator state has {width} values, the stored states "
                       f"{physics.shape[1:]}: relabel for a task of the domain the data was collected in")
    rewards = np.empty(len(physics), np.float32)
    for i, state in enumerate(physics):
        with env.env.physics.reset_context():
            env.env.physics.set_state(state)
        rewards[i] = env.env.task.get_reward(env.env.physics)
    return rewards


def evaluate(name: str, policy: PolicyFn, episodes: int = 10, seed: int = 1000, horizon: int = 0) -> dict[str, float]:
    """Return of `policy` over `episodes` episodes seeded seed, seed + 1, ... (horizon > 0 cuts them)."""
    from fdq_core.envs.gym_tasks import run_episodes

    returns, lengths = run_episodes(DMCEnv(name, seed), policy, episodes, seed, horizon)
    return {"eval/return_mean": float(np.mean(returns)), "eval/return_std": float(np.std(returns)),
            "eval/episode_length": float(np.mean(lengths))}


def _evaluator(name: str) -> Callable[..., Callable[[PolicyFn], dict[str, float]]]:
    def make(*, episodes: int, seed: int, horizon: int, obs_dim: int, act_dim: int, workers: int = 1):
        from fdq_core.evaluators import EvaluatorError

        if workers > 1:
            raise EvaluatorError(f"--eval-workers {workers}: {name} evaluates in this process; leave it at 1")
        env = DMCEnv(name)
        if (env.obs_dim, env.act_dim) != (obs_dim, act_dim):
            raise EvaluatorError(f"--eval {name}: it has {env.obs_dim} observations and {env.act_dim} actions, the "
                                 f"dataset {obs_dim} and {act_dim}: evaluate on the dataset's own task")
        return lambda policy: evaluate(name, policy, episodes=episodes, seed=seed, horizon=horizon)

    return make


def evaluators() -> dict:
    """This module's evaluators for fdq-train (fdq_core.evaluators): ExoRL's DeepMind Control tasks."""
    from fdq_core.evaluators import EvaluatorSpec

    return {name: EvaluatorSpec(_evaluator(name), "eval/return_mean", f"DeepMind Control {name} (ExoRL's)")
            for name in EVALUATORS}
