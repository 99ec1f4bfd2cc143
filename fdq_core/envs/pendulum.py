"""Offline data and evaluation on gymnasium's Pendulum-v1: a real control task small enough for
learning tests that would fail if an algorithm were broken.

Actions in datasets and policies are normalised to [-1, 1] (torque / 2), like every fdq command.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

import numpy as np

from fdq_core.data.dataset import TransitionDataset

MAX_TORQUE = 2.0
FEATURE_NAMES = ["cos_theta", "sin_theta", "theta_dot"]


def _make_env():
    import gymnasium as gym

    return gym.make("Pendulum-v1")


def scripted_action(obs: np.ndarray) -> float:
    """Energy-pumping swing-up, PD balance near the top: a decent but imperfect expert."""
    cos_t, sin_t, theta_dot = obs
    theta = np.arctan2(sin_t, cos_t)
    if cos_t > 0.92:
        return float(np.clip(-(10.0 * theta + 2.0 * theta_dot), -MAX_TORQUE, MAX_TORQUE))
    # dE/dt = theta_dot * u for E = I w^2 / 2 + m g (l/2) cos(theta) (m = l = 1, g = 10).
    energy = theta_dot**2 / 6.0 + 5.0 * cos_t
    pump = (5.0 - energy) * np.sign(theta_dot if abs(theta_dot) > 1e-3 else 1.0)
    return float(np.clip(2.0 * pump, -MAX_TORQUE, MAX_TORQUE))


def collect_dataset(
    episodes_per_level: int = 10,
    noise_levels: Sequence[float] = (0.0, 0.5, 1.0, 2.0),
    random_share: float = 0.2,
    seed: int = 0,
) -> TransitionDataset:
    """Mixed-quality data: the scripted expert with Gaussian action noise at several levels, plus
    `random_share` of episodes of uniformly random torque (the random-policy floor)."""
    env = _make_env()
    rng = np.random.default_rng(seed)
    n_random = int(round(random_share * episodes_per_level * len(noise_levels)))
    levels = [sigma for sigma in noise_levels for _ in range(episodes_per_level)] + [None] * n_random
    parts: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "next", "term", "tout")}
    for episode, sigma in enumerate(levels):
        obs, _ = env.reset(seed=seed * 100_003 + episode)
        done = False
        while not done:
            if sigma is None:
                torque = rng.uniform(-MAX_TORQUE, MAX_TORQUE)
            else:
                torque = np.clip(scripted_action(obs) + sigma * rng.normal(), -MAX_TORQUE, MAX_TORQUE)
            next_obs, reward, terminated, truncated, _ = env.step(np.array([torque], np.float32))
            for k, v in zip(parts, (obs, [torque / MAX_TORQUE], reward, next_obs, terminated, truncated), strict=False):
                parts[k].append(v)
            obs, done = next_obs, terminated or truncated
    env.close()
    return TransitionDataset(
        observations=np.array(parts["obs"]),
        actions=np.array(parts["act"]),
        rewards=np.array(parts["rew"]),
        next_observations=np.array(parts["next"]),
        terminals=np.array(parts["term"]),
        timeouts=np.array(parts["tout"]),
        feature_names=list(FEATURE_NAMES),
        attrs={"source": "gymnasium Pendulum-v1, scripted expert + noise", "control_rate_hz": 20.0},
    )


def evaluate(policy: Callable[[np.ndarray], np.ndarray], episodes: int = 10, seed: int = 10_000) -> dict[str, float]:
    """Mean/std return of `policy` (raw obs -> action in [-1, 1]) over seeded episodes."""
    env = _make_env()
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            action = np.clip(np.asarray(policy(obs), np.float32).reshape(1), -1.0, 1.0) * MAX_TORQUE
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return {"eval/return_mean": float(np.mean(returns)), "eval/return_std": float(np.std(returns))}


def make_evaluator(episodes: int = 10, seed: int = 10_000) -> Callable[[Callable], dict[str, float]]:
    return lambda policy: evaluate(policy, episodes=episodes, seed=seed)


def _cli_evaluator(*, episodes: int, seed: int, horizon: int, obs_dim: int, act_dim: int,
                   workers: int = 1) -> Callable:
    """`fdq-train --eval pendulum` (Pendulum-v1 has its own 200-step horizon; `horizon` is not used)."""
    from fdq_core.evaluators import EvaluatorError

    if workers > 1:
        raise EvaluatorError(f"--eval-workers {workers}: pendulum evaluates in this process (its episodes take "
                             "milliseconds); leave --eval-workers at 1")
    if (obs_dim, act_dim) != (len(FEATURE_NAMES), 1):
        raise EvaluatorError(f"--eval pendulum: Pendulum-v1 has {len(FEATURE_NAMES)} observations and 1 action, "
                             f"the dataset {obs_dim} and {act_dim}: evaluate on the dataset's own task")
    return make_evaluator(episodes, seed)


def evaluators() -> dict:
    """This module's evaluators for fdq-train (fdq_core.evaluators)."""
    from fdq_core.evaluators import EvaluatorSpec

    return {"pendulum": EvaluatorSpec(_cli_evaluator, "eval/return_mean", "gymnasium Pendulum-v1")}


def dataset_main(argv: Sequence[str] | None = None) -> int:
    """`fdq-pendulum-data --out data/pendulum.hdf5`: write the Pendulum dataset."""
    from fdq_core.data.hdf5 import write_hdf5

    parser = argparse.ArgumentParser(description=dataset_main.__doc__)
    parser.add_argument("--out", required=True)
    parser.add_argument("--episodes-per-level", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    dataset = collect_dataset(args.episodes_per_level, seed=args.seed)
    write_hdf5(args.out, dataset)
    print(f"wrote {len(dataset)} transitions to {args.out}")
    return 0
