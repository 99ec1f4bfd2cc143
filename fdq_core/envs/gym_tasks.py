"""gymnasium continuous-control tasks by name, for online training (fdq_core/online.py), the D4RL-style
datasets made from it (fdq_experiments/d4rl_recipe.py) and in-process evaluation of offline runs on them
(`fdq-train --eval halfcheetah`).

The MuJoCo locomotion tasks of the paper's D4RL and App. A experiments, in their v5 versions (the
ones that run on the pinned mujoco; D4RL used v2, whose physics and rewards differ), Adroit's four hand
tasks (gymnasium-robotics' v1: D4RL's tasks, their dense reward) and Pendulum-v1 for toy budgets.
Policies act in [-1, 1] like every fdq command; this module scales to the task's bounds. No ROS: these
tasks have no topics.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from fdq_core.errors import FdqError

if TYPE_CHECKING:  # fdq_core.evaluators imports this module's evaluators lazily, by name
    from fdq_core.evaluators import EvaluatorSpec

PolicyFn = Callable[[np.ndarray], np.ndarray]


class TaskError(FdqError, ValueError):
    """An unknown task name, or a policy of other sizes than the task's."""


@dataclass(frozen=True)
class GymTask:
    """One task: its gymnasium id and the reference returns of its normalised score."""

    name: str  # fdq's name of the task (the --env / --eval value)
    env_id: str  # gymnasium id
    # D4RL's normalised score: 100 * (return - random_return) / (expert_return - random_return). Measured
    # here on the v5 task (docs/locomotion.md says how); None where not measured: no normalised score.
    # D4RL's own references are for v2 and do not carry over.
    random_return: float | None = None
    expert_return: float | None = None
    # the gymnasium EnvSpec as JSON (EnvSpec.to_json), where a dataset records the exact env that made
    # it (a Minari dataset's env_spec: its kwargs and time limit included); None: gym.make(env_id)
    env_spec: str | None = None
    registers: str | None = None  # the package whose import registers env_id (gymnasium_robotics for Adroit)

    def normalized_score(self, episode_return: float) -> float | None:
        if self.random_return is None or self.expert_return is None:
            return None
        return 100.0 * (episode_return - self.random_return) / (self.expert_return - self.random_return)


ADROIT = ("pen", "door", "hammer", "relocate")
ADROIT_REFERENCES: dict[str, tuple[float | None, float | None]] = {"pen": (-695.0, -78.6)}  # (random, expert)


def _adroit_task(name: str) -> GymTask:
    random_return, expert_return = ADROIT_REFERENCES.get(name, (None, None))
    return GymTask(name, f"AdroitHand{name.capitalize()}-v1", random_return, expert_return, registers="gymnasium_robotics")


TASKS: dict[str, GymTask] = {
    task.name: task
    for task in (
        # references: fdq-d4rl-data on the 150k-step SAC expert runs, 100 evaluation episodes (seeds
        # 1000-1099) each of uniform random actions and of the expert (results/locomotion/README.md)
        GymTask("halfcheetah", "HalfCheetah-v5", random_return=-294.2, expert_return=4980.8),
        GymTask("hopper", "Hopper-v5", random_return=17.7, expert_return=893.3),
        GymTask("walker2d", "Walker2d-v5", random_return=2.0, expert_return=2211.3),
        GymTask("pendulum", "Pendulum-v1"),
        # Adroit (gymnasium-robotics, D4RL's hand tasks on mujoco 3), the dense reward. pen's references:
        # fdq-d4rl-data on its 150k-step SAC run, as above (results/adroit/README.md); the others: none yet
        *(_adroit_task(name) for name in ADROIT),
    )
}
LOCOMOTION = ("halfcheetah", "hopper", "walker2d")


def find_task(name: str) -> GymTask:
    try:
        return TASKS[name]
    except KeyError:
        raise TaskError(f"unknown task {name!r}: use one of {sorted(TASKS)}") from None


def register(task: GymTask | str) -> None:
    """Import the package that registers the task's gymnasium id (a task, or an id fdq knows a task of:
    Adroit's come from gymnasium_robotics), so gym.make and gym.spec find it; nothing for gymnasium's own."""
    import gymnasium as gym

    tasks = [task] if isinstance(task, GymTask) else [t for t in TASKS.values() if t.env_id == task]
    for known in tasks:
        if known.registers:
            gym.register_envs(importlib.import_module(known.registers))


class TaskEnv:
    """One environment of a task: `reset(seed)` and `step(action in [-1, 1])`, the episode's time
    limit applied (truncated = the time limit, terminated = a true end such as a fallen hopper)."""

    def __init__(self, task: GymTask | str) -> None:
        import gymnasium as gym

        self.task = find_task(task) if isinstance(task, str) else task
        try:
            register(self.task)
            self.env = gym.make(_spec_from_json(self.task.env_spec) if self.task.env_spec else self.task.env_id)
        except (gym.error.Error, ImportError, ModuleNotFoundError) as e:  # an id or entry point this install lacks
            raise TaskError(f"{self.task.env_id}: gymnasium cannot make it here ({e}); install the package that "
                            "registers it") from None
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TaskError(f"{self.task.env_id}: its actions are not continuous (a Box); fdq's policies act in [-1, 1]")
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.obs_dim = int(np.prod(self.env.observation_space.shape or ()))
        self.act_dim = int(np.prod(space.shape))
        self.horizon = int(self.env.spec.max_episode_steps) if self.env.spec and self.env.spec.max_episode_steps else 0

    def reset(self, seed: int) -> np.ndarray:
        obs, _ = self.env.reset(seed=int(seed))
        return np.asarray(obs, np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        a = np.clip(np.asarray(action, np.float64).reshape(self.act_dim), -1.0, 1.0)
        scaled = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        obs, reward, terminated, truncated, _ = self.env.step(scaled.astype(np.float32))
        return np.asarray(obs, np.float32), float(reward), bool(terminated), bool(truncated)

    def close(self) -> None:
        self.env.close()


def _spec_from_json(text: str):
    """gymnasium's EnvSpec from its JSON, with the keys gymnasium 1.0 dropped removed (as Minari does
    for datasets recorded under gymnasium 0.x)."""
    from gymnasium.envs.registration import EnvSpec

    for old in ('"order_enforce": true,', '"apply_api_compatibility": false,', '"autoreset": false, '):
        text = text.replace(old, "")
    return EnvSpec.from_json(text)


def task_for_env_spec(env_spec: str) -> GymTask:
    """The task of a recorded EnvSpec: fdq's own task of that gymnasium id where there is one (with its
    normalised-score references), else a task named by the id; the recorded spec is what is made."""
    import gymnasium as gym

    try:
        env_id = _spec_from_json(env_spec).id
    except (ValueError, TypeError, KeyError, gym.error.Error) as e:
        raise TaskError(f"the dataset's recorded env spec cannot be read by this gymnasium ({e})") from None
    known = [task for task in TASKS.values() if task.env_id == env_id]
    return replace(known[0] if known else GymTask(env_id, env_id), env_spec=env_spec)


def dataset_evaluator(attrs: dict) -> EvaluatorSpec:
    """`--eval dataset`: the env the dataset records: a Minari dataset's env_spec, or the gymnasium id
    of fdq's D4RL-style datasets (their env_id attribute)."""
    from fdq_core.evaluators import EvaluatorError, EvaluatorSpec

    try:
        if attrs.get("env_spec"):
            task = task_for_env_spec(attrs["env_spec"])
        elif attrs.get("env_id"):
            known = [t for t in TASKS.values() if t.env_id == attrs["env_id"]]
            task = known[0] if known else GymTask(attrs["env_id"], attrs["env_id"])
        else:
            raise EvaluatorError(f"--eval dataset: {attrs.get('source', 'the dataset')} records no environment (a "
                                 "Minari dataset's env_spec, an env_id); name the evaluator instead (--eval hopper, lift, ...)")
    except TaskError as e:
        raise EvaluatorError(f"--eval dataset: {e}") from None
    return EvaluatorSpec(_cli_evaluator(task), "eval/return_mean", f"gymnasium {task.env_id}, as the dataset records it")


def check_sizes(task: GymTask, obs_dim: int, act_dim: int) -> None:
    env = TaskEnv(task)
    sizes = (env.obs_dim, env.act_dim)
    env.close()
    if (obs_dim, act_dim) != sizes:
        raise TaskError(f"--eval {task.name}: {task.env_id} has {sizes[0]} observations and {sizes[1]} actions, "
                        f"the dataset {obs_dim} and {act_dim}: evaluate on the dataset's own task")


def run_episodes(env: Any, policy: PolicyFn, episodes: int, seed: int, horizon: int = 0) -> tuple[list[float], list[int]]:
    """The return and length of each of `episodes` episodes of `policy` on `env` (anything with
    reset(seed) -> obs and step(action) -> (obs, reward, terminated, truncated)), seeded seed, seed + 1,
    ...; `horizon` > 0 cuts each at that many steps."""
    returns, lengths = [], []
    for episode in range(episodes):
        obs, total, steps, done = env.reset(seed + episode), 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated = env.step(policy(obs))
            total, steps = total + reward, steps + 1
            done = terminated or truncated or 0 < horizon <= steps
        returns.append(total)
        lengths.append(steps)
    return returns, lengths


def evaluate(task: GymTask | str, policy: PolicyFn, episodes: int = 10, seed: int = 1000,
             horizon: int = 0) -> dict[str, float]:
    """Return of `policy` (observation -> action in [-1, 1], deterministic) over `episodes` episodes
    seeded seed, seed + 1, ...: mean, std, and the normalised score where the task has references.
    `horizon` > 0 cuts each episode at that many steps (before the env's own time limit)."""
    env = TaskEnv(task)
    try:
        returns, lengths = run_episodes(env, policy, episodes, seed, horizon)
    finally:
        env.close()
    metrics = {"eval/return_mean": float(np.mean(returns)), "eval/return_std": float(np.std(returns)),
               "eval/episode_length": float(np.mean(lengths))}
    score = env.task.normalized_score(metrics["eval/return_mean"])
    if score is not None:
        metrics["eval/normalized_score"] = score
    return metrics


def _cli_evaluator(task: GymTask) -> Callable[..., Callable[[PolicyFn], dict[str, float]]]:
    def make(*, episodes: int, seed: int, horizon: int, obs_dim: int, act_dim: int, workers: int = 1):
        from fdq_core.evaluators import EvaluatorError

        if workers > 1:
            raise EvaluatorError(f"--eval-workers {workers}: {task.name} evaluates in this process; "
                                 "leave --eval-workers at 1")
        try:
            check_sizes(task, obs_dim, act_dim)
        except TaskError as exc:
            raise EvaluatorError(str(exc)) from None
        return lambda policy: evaluate(task, policy, episodes=episodes, seed=seed, horizon=horizon)

    return make


def evaluators() -> dict:
    """This module's evaluators for fdq-train (fdq_core.evaluators): the locomotion and Adroit tasks
    (Pendulum has its own in fdq_core.envs.pendulum, with its dataset's action scaling)."""
    from fdq_core.evaluators import EvaluatorSpec

    return {name: EvaluatorSpec(_cli_evaluator(TASKS[name]), "eval/return_mean", f"gymnasium {TASKS[name].env_id}")
            for name in LOCOMOTION + ADROIT}
