"""D4RL-style datasets made here, with D4RL's recipe (Fu et al., 2020), from one online SAC run of
`fdq-train-online` (D4RL's own files cannot be downloaded on machines without internet, and its v2
tasks are not ours):

- random: uniformly random actions (Algorithm 2's data; D4RL itself rolled out a randomly initialised
  policy);
- medium: rollouts of the run's "medium" policy: the evaluation whose return is nearest a third of the
  way from the random to the expert return (D4RL: "early-stopped at about a third of the expert");
- medium-replay: the run's replay buffer up to that evaluation's step (everything it collected until it
  reached the medium level);
- expert: rollouts of the run's final policy;
- medium-expert: medium and expert, concatenated.

Our exported policies are deterministic; D4RL sampled from its SAC policies, so rollouts add Gaussian
action noise (`noise`, 0.1 by default) for the spread of a stochastic policy. Every file is an fdq HDF5
dataset (D4RL keys) with the recipe in its attributes; `recipe.json` lists sizes, returns and seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.atomic import atomic_write_text
from fdq_core.data.dataset import ARRAY_KEYS, TransitionDataset
from fdq_core.envs.gym_tasks import TaskEnv, find_task
from fdq_core.errors import FdqError

KINDS = ("random", "medium", "medium-replay", "expert", "medium-expert")
# Rollout episodes of dataset kind k reset with ROLLOUT_SEED_BASE * (k + 1) + seed * 100_000 + episode:
# away from evaluation seeds (1000...) and from training episodes ((seed + 1) * 1_000_003 + ...).
ROLLOUT_SEED_BASE = 50_000_000


class RecipeError(FdqError, ValueError):
    """A run that cannot give these datasets (no evaluations, no replay file, no medium-level policy)."""


@dataclass
class RecipeConfig:
    """What fdq-d4rl-data makes from one run."""

    size: int = 100_000  # transitions of random, medium and expert each (D4RL: 1M); medium-replay: its own
    noise: float = 0.1  # std of the Gaussian noise on a policy's actions in rollouts (D4RL sampled its SAC policy)
    seed: int = 0  # seeds the rollouts' resets and noise
    medium_fraction: float = 1 / 3  # the medium policy: nearest this share of the way from random to expert return
    # evaluation episodes of random actions and of the expert that measure the normalised score's references
    # (recipe.json "references"; 0: not measured)
    reference_episodes: int = 100


def rollouts(task_name: str, policy: Callable[[np.ndarray], np.ndarray] | None, size: int, seed: int,
             noise: float, kind: int) -> tuple[TransitionDataset, list[float]]:
    """`size` transitions of `policy` (None: uniform random actions) with Gaussian action noise, the
    cut last episode ending in a timeout; and the returns of the episodes that ended."""
    env = TaskEnv(task_name)
    rng = np.random.default_rng([seed, kind])
    cols: dict[str, list] = {k: [] for k in ARRAY_KEYS}
    returns: list[float] = []
    episode = 0
    try:
        while len(cols["observations"]) < size:
            obs = env.reset(ROLLOUT_SEED_BASE * (kind + 1) + seed * 100_000 + episode)
            total, done = 0.0, False
            while not done and len(cols["observations"]) < size:
                if policy is None:
                    action = rng.uniform(-1.0, 1.0, env.act_dim)
                else:
                    action = np.clip(np.asarray(policy(obs), np.float64) + noise * rng.normal(size=env.act_dim),
                                     -1.0, 1.0)
                next_obs, reward, terminated, truncated = env.step(action)
                for key, value in zip(ARRAY_KEYS, (obs, action, reward, next_obs, terminated, truncated), strict=True):
                    cols[key].append(value)
                total, obs, done = total + reward, next_obs, terminated or truncated
            if done:
                returns.append(total)
            episode += 1
    finally:
        env.close()
    cols["timeouts"][-1] = cols["timeouts"][-1] or not cols["terminals"][-1]
    return TransitionDataset.from_columns(cols), returns


def eval_curve(run: Path) -> list[tuple[int, float]]:
    """(step, eval/return_mean) of every evaluation of an online run, in step order."""
    from fdq_core.metrics import read_metrics

    series = read_metrics(run / "metrics.csv").get("eval/return_mean")
    if series is None:
        raise RecipeError(f"{run} has no evaluations in metrics.csv: train it with --eval-interval > 0")
    return [(int(s), float(v)) for s, v in zip(*series, strict=True)]


def pick_medium(curve: list[tuple[int, float]], random_return: float, expert_return: float,
                fraction: float) -> tuple[int, float]:
    """The evaluation nearest `fraction` of the way from the random to the expert return (the earliest
    of equally near ones), before the final one."""
    target = random_return + fraction * (expert_return - random_return)
    candidates = curve[:-1] or curve
    return min(candidates, key=lambda sv: (abs(sv[1] - target), sv[0]))


def make_datasets(run: str | Path, out: str | Path, config: RecipeConfig,
                  progress: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """Write <task>-<kind>.hdf5 for every kind and recipe.json into `out`; returns the recipe record."""
    from fdq_core.data.hdf5 import read_hdf5, write_hdf5
    from fdq_core.inference import LoadedPolicy

    run, out = Path(run), Path(out)
    summary_path = run / "summary.json"
    if not summary_path.exists():
        raise RecipeError(f"{run} is not a finished online run (no summary.json): finish it with fdq-train-online")
    summary = json.loads(summary_path.read_text())
    task = find_task(summary["env"])
    replay_path = run / "replay.hdf5"
    if not replay_path.exists():
        raise RecipeError(f"{run} kept no replay.hdf5 (trained with --no-save-buffer): medium-replay needs it")
    curve = eval_curve(run)
    random_data, random_returns = rollouts(task.name, None, config.size, config.seed, 0.0, KINDS.index("random"))
    random_return = float(np.mean(random_returns))
    expert_step, expert_eval = curve[-1]
    medium_step, medium_eval = pick_medium(curve, random_return, expert_eval, config.medium_fraction)
    medium_policy = run / f"policy_step_{medium_step}.pt2"
    if not medium_policy.exists():
        raise RecipeError(f"{run} kept no {medium_policy.name} (trained with --no-keep-policies): the medium "
                          "dataset needs the policy of that evaluation")
    out.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {"run": str(run), "task": task.name, "env_id": task.env_id, "recipe": asdict(config),
                              "medium_step": medium_step, "medium_eval_return": medium_eval,
                              "expert_step": expert_step, "expert_eval_return": expert_eval, "datasets": {}}
    made: dict[str, TransitionDataset] = {"random": random_data}
    returns: dict[str, list[float]] = {"random": random_returns}
    for kind, policy_path in (("medium", medium_policy), ("expert", run / "policy.pt2")):
        progress(f"{kind}: rolling out {policy_path.name}")
        policy = LoadedPolicy(policy_path, backend="torch")
        made[kind], returns[kind] = rollouts(task.name, policy, config.size, config.seed, config.noise,
                                             KINDS.index(kind))
    replay = read_hdf5(replay_path)
    medium_replay = replay.subset(np.arange(min(medium_step, len(replay))))
    medium_replay.timeouts[-1] = medium_replay.timeouts[-1] or not medium_replay.terminals[-1]
    made["medium-replay"] = medium_replay
    returns["medium-replay"] = [float(r) for r in medium_replay.episode_returns()[:-1]]
    made["medium-expert"] = concatenate(made["medium"], made["expert"])
    returns["medium-expert"] = returns["medium"] + returns["expert"]
    for kind in KINDS:
        data = made[kind]
        rets = returns[kind]
        attrs = {"source": f"fdq D4RL recipe: {kind}", "task": task.name, "env_id": task.env_id, "kind": kind,
                 "recipe": json.dumps({**record["recipe"], "run": str(run), "medium_step": medium_step})}
        path = write_hdf5(out / f"{task.name}-{kind}.hdf5",
                          TransitionDataset.from_columns({k: getattr(data, k) for k in ARRAY_KEYS}, attrs=attrs))
        record["datasets"][kind] = {
            "file": path.name, "transitions": len(data), "episodes_ended": len(rets),
            "return_mean": float(np.mean(rets)) if rets else None, "return_std": float(np.std(rets)) if rets else None,
            "terminals": int(data.terminals.sum()), "timeouts": int(data.timeouts.sum())}
        progress(f"{kind}: {len(data)} transitions, return {record['datasets'][kind]['return_mean']}")
    if config.reference_episodes:
        progress(f"references: {config.reference_episodes} evaluation episodes of random actions and of the expert")
        record["references"] = measure_references(task.name, run / "policy.pt2", config.reference_episodes)
    atomic_write_text(out / "recipe.json", json.dumps(record, indent=2))
    return record


def measure_references(task_name: str, expert_policy: Path, episodes: int, seed: int = 1000) -> dict[str, Any]:
    """The normalised score's references as D4RL defines them: the mean return of random behaviour
    (uniform actions) and of the expert policy (deterministic), here over the same `episodes`
    evaluation episodes (seeds `seed`...). They go into fdq_core/envs/gym_tasks.py TASKS."""
    from fdq_core.envs.gym_tasks import evaluate
    from fdq_core.inference import LoadedPolicy

    env = TaskEnv(task_name)
    act_dim = env.act_dim
    env.close()
    rng = np.random.default_rng(seed)
    random = evaluate(task_name, lambda _obs: rng.uniform(-1.0, 1.0, act_dim), episodes=episodes, seed=seed)
    expert = evaluate(task_name, LoadedPolicy(expert_policy, backend="torch"), episodes=episodes, seed=seed)
    return {"episodes": episodes, "eval_seed": seed,
            "random_return": random["eval/return_mean"], "random_return_std": random["eval/return_std"],
            "expert_return": expert["eval/return_mean"], "expert_return_std": expert["eval/return_std"]}


def concatenate(a: TransitionDataset, b: TransitionDataset) -> TransitionDataset:
    return TransitionDataset.from_columns({k: np.concatenate([getattr(a, k), getattr(b, k)]) for k in ARRAY_KEYS})


def main(argv: Sequence[str] | None = None) -> int:
    """`fdq-d4rl-data --run RUN --out DIR`: D4RL-style datasets (random, medium, medium-replay, expert,
    medium-expert) from one finished online SAC run."""
    from fdq_core.config_cli import add_config_arguments, config_from_args
    from fdq_core.errors import run_tool
    from fdq_core.shutdown import interrupt_on_signals

    p = argparse.ArgumentParser(prog="fdq-d4rl-data", description=main.__doc__)
    p.add_argument("--run", required=True, help="finished fdq-train-online run directory (the expert run)")
    p.add_argument("--out", required=True, help="folder for <task>-<kind>.hdf5 and recipe.json")
    add_config_arguments(p, RecipeConfig)
    args = p.parse_args(argv)

    def body() -> int:
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown); each file is written atomically
            record = make_datasets(args.run, args.out, config_from_args(RecipeConfig, args),
                                   progress=lambda line: print(f"fdq-d4rl-data: {line}", file=sys.stderr))
        print(json.dumps(record["datasets"], indent=2))
        return 0

    return run_tool("fdq-d4rl-data", body, "the files already written are complete")
