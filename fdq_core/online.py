"""Online off-policy training on the shared Q-network (the paper's App. A): SAC or TD3 collect their own
data in a gymnasium or DeepMind Control task (fdq_core/envs/online_tasks.py), with or without
forward-dynamics pretraining of the critics' trunks, or reward-free on an intrinsic reward (`intrinsic`:
ExoRL's exploration datasets, fdq_core/algos/explorers.py). Every variant takes the same environment steps; they differ only in the switch:

- "none" (vanilla): `start_steps` uniformly random actions fill the buffer, no gradient step yet
  (TD3's reference recipe), then RL with `updates_per_step` updates per environment step;
- "random" (Algorithm 2): the same random steps, each followed by one dynamics step on the buffer;
- "dataset" (Algorithm 3): `pretrain_steps` dynamics steps on a given dataset before the first
  environment step (the dataset is used for nothing else), then as vanilla;
- the joint loss (Table 5): `algo_params: {joint_loss_weight: W}`, with any of the above.

A run is a directory like an offline run's: config.yaml, checkpoint.pt, metrics.csv, policy.pt2 (the
final actor), policy_best.pt2, policy_step_<N>.pt2 (every evaluation's actor, `keep_policies`: D4RL's
"medium" policy is one of them), replay.hdf5 (the buffer in collection order: "medium-replay" is a
prefix of it; on a DeepMind Control task with each transition's simulator state, `next_physics`, for
relabelling), summary.json and learning_curve.png. The x axis of every metric is the environment step.

Exact resume: checkpoints are taken at episode ends, where the environment's whole state is the next
episode's reset seed, so a resumed run equals an uninterrupted one. A stop keeps the last checkpoint
(at most `checkpoint_interval` steps plus one episode are redone).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fdq_core.algos import AlgoConfig, OfflineAlgorithm
from fdq_core.algos.explorers import EXPLORERS, SKILL_EXPLORERS, Explorer, ExplorerConfig
from fdq_core.algos.sac import OnlineSAC
from fdq_core.algos.td3 import TD3
from fdq_core.batch import Batch, TensorBatchSampler, as_tensor
from fdq_core.data.dataset import DatasetError, Normalizer, TransitionDataset
from fdq_core.envs import online_tasks
from fdq_core.errors import FdqError
from fdq_core.export import export_policy
from fdq_core.metrics import MetricsLogger
from fdq_core.precision import check_device
from fdq_core.progress import progress_bar
from fdq_core.run_loop import RunLoop, TrainResult

ONLINE_ALGORITHMS: dict[str, type[OfflineAlgorithm]] = {"sac": OnlineSAC, "td3": TD3}
PRETRAIN_MODES = ("none", "random", "dataset")
CHECKPOINT_FORMAT = 1
# Settings that do not change what is learned, so a resumed run may differ in them.
RESUMABLE_DIFFERENCES = ("log_interval", "checkpoint_interval", "num_threads", "progress", "keep_policies")
# Training episode k of seed s resets with (s + 1) * TRAIN_SEED_BASE + k: never an evaluation seed (those
# count up from eval_seed, 1000 by default).
TRAIN_SEED_BASE = 1_000_003


def train_episode_seed(seed: int, episode: int) -> int:
    return (seed + 1) * TRAIN_SEED_BASE + episode


class OnlineError(FdqError, ValueError):
    """A run that cannot start or resume as asked (settings, pretraining dataset, checkpoint)."""


@dataclass
class OnlineConfig:
    """One online run. Dumped as config.yaml beside every checkpoint."""

    algo: str = "sac"  # online algorithm: sac or td3
    env: str = "halfcheetah"  # gymnasium task (fdq_core.envs.gym_tasks.TASKS) or DeepMind Control domain_task (walker_walk)
    total_steps: int = 100_000  # environment steps, the random-action ones included
    start_steps: int = 10_000  # first steps with uniformly random actions, before any RL update
    # forward-dynamics pretraining of the critics' trunks: "none"; "random": one dynamics step on the buffer
    # after each of the start_steps random-action steps (Algorithm 2); "dataset": pretrain_steps dynamics
    # steps on pretrain_dataset before the first environment step (Algorithm 3)
    pretrain: str = "none"
    pretrain_steps: int = 10_000  # "dataset": gradient steps on pretrain_dataset
    pretrain_dataset: str = ""  # "dataset": HDF5 file of transitions of this task (D4RL keys)
    batch_size: int = 256  # transitions per gradient step (both phases)
    updates_per_step: int = 1  # RL updates per environment step after start_steps
    buffer_size: int = 0  # replay capacity in transitions (0: total_steps, so nothing is ever evicted)
    seed: int = 0  # seeds weights, actions, batches and the training episodes' resets
    eval_interval: int = 10_000  # environment steps between evaluations (0: only at the end)
    eval_episodes: int = 10  # deterministic episodes per evaluation
    eval_seed: int = 1000  # reset seed of the first evaluation episode (training episodes use others)
    log_interval: int = 1000  # environment steps between metric rows (losses averaged over the interval)
    checkpoint_interval: int = 10_000  # environment steps between checkpoints (taken at the next episode end)
    keep_policies: bool = True  # export every evaluation's actor as policy_step_<N>.pt2
    save_buffer: bool = True  # write the replay buffer as replay.hdf5 at the end
    num_threads: int = 1  # torch intra-op threads (0: torch's default)
    device: str = "cpu"  # torch device of the networks and the buffer
    progress: bool = True  # show progress (a bar on a terminal, a line every few seconds otherwise)
    algo_params: dict[str, Any] = field(default_factory=dict)  # overrides of the algorithm's settings
    # reward-free exploration, as ExoRL made its datasets (fdq_core/algos/explorers.py): "rnd", "icm", "smm",
    # "diayn" or "proto" trains the agent on that intrinsic reward alone; the buffer (replay.hdf5) keeps the task's own reward
    intrinsic: str = "none"  # none, rnd, icm, smm, diayn or proto

    def __post_init__(self) -> None:
        if self.algo not in ONLINE_ALGORITHMS:
            raise OnlineError(f"algo {self.algo!r} is not an online algorithm: use one of {sorted(ONLINE_ALGORITHMS)}")
        online_tasks.find(self.env)
        if self.intrinsic != "none" and self.intrinsic not in EXPLORERS:
            raise OnlineError(f"intrinsic must be none or one of {sorted(EXPLORERS)}, got {self.intrinsic!r}")
        if self.intrinsic in SKILL_EXPLORERS and self.pretrain == "dataset":
            raise OnlineError(f"intrinsic {self.intrinsic!r} conditions the agent on a skill, which a dataset's states lack: "
                              "pretrain 'none' or 'random' with it")
        if self.pretrain not in PRETRAIN_MODES:
            raise OnlineError(f"pretrain must be one of {PRETRAIN_MODES}, got {self.pretrain!r}")
        if self.pretrain == "dataset" and not self.pretrain_dataset:
            raise OnlineError("pretrain 'dataset' needs pretrain_dataset: an HDF5 file of this task's transitions")
        if self.pretrain != "dataset" and self.pretrain_dataset:
            raise OnlineError(f"pretrain_dataset is only read with pretrain 'dataset' (pretrain is {self.pretrain!r})")
        if self.total_steps < 1 or self.batch_size < 1 or self.updates_per_step < 1:
            raise OnlineError("total_steps, batch_size and updates_per_step must be positive")
        if not 0 <= self.start_steps < self.total_steps:
            raise OnlineError(f"start_steps must be in [0, total_steps), got {self.start_steps}")
        if self.pretrain == "random" and self.start_steps < self.batch_size:
            raise OnlineError(f"pretrain 'random' pretrains during the {self.start_steps} random steps, fewer than "
                              f"one batch ({self.batch_size}): raise start_steps (fdq-train-online --start-steps)")
        if self.eval_seed == self.seed or self.eval_seed + self.eval_episodes > TRAIN_SEED_BASE:
            raise OnlineError(f"eval_seed {self.eval_seed}: evaluate on other episodes than training's (the "
                              f"training seed, and reset seeds from {TRAIN_SEED_BASE} on), e.g. 1000")

    @property
    def capacity(self) -> int:
        return self.buffer_size or self.total_steps


def make_online_algo_config(name: str, overrides: dict[str, Any]) -> AlgoConfig:
    cls = ONLINE_ALGORITHMS[name].config_class
    unknown = sorted(set(overrides) - set(cls.__dataclass_fields__))
    if unknown:
        raise OnlineError(f"{name} has no setting(s) {unknown}; its settings are {sorted(cls.__dataclass_fields__)}")
    return cls(**overrides)


class ReplayBuffer:
    """Transitions in collection order (a ring once full), as tensors on the device; minibatches drawn
    uniformly with a checkpointed generator."""

    COLUMNS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
    PHYSICS = "next_physics"  # the simulator state each reward was taken in (float64), for relabelling

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int, device: str = "cpu",
                 physics_dim: int = 0) -> None:
        self.capacity, self.device = capacity, torch.device(device)
        widths = {"observations": obs_dim, "actions": act_dim, "next_observations": obs_dim}
        self.data = {k: torch.zeros((capacity, widths[k]) if k in widths else (capacity,), device=self.device)
                     for k in self.COLUMNS}
        if physics_dim:
            self.data[self.PHYSICS] = torch.zeros((capacity, physics_dim), dtype=torch.float64, device=self.device)
        self.size = self.ptr = 0
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
            terminal: bool, timeout: bool, physics: np.ndarray | None = None) -> None:
        i, d = self.ptr, self.data
        if self.PHYSICS in d:
            d[self.PHYSICS][i] = torch.as_tensor(physics)
        d["observations"][i] = torch.as_tensor(obs)
        d["actions"][i] = torch.as_tensor(action)
        d["rewards"][i] = reward
        d["next_observations"][i] = torch.as_tensor(next_obs)
        d["terminals"][i] = float(terminal)
        d["timeouts"][i] = float(timeout)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        index = torch.randint(self.size, (batch_size,), generator=self.generator).to(self.device)
        d = self.data
        return Batch(d["observations"][index], d["actions"][index], d["rewards"][index],
                     d["next_observations"][index], d["terminals"][index])

    def ordered(self) -> dict[str, np.ndarray]:
        """The stored transitions as numpy, oldest first."""
        start = self.ptr if self.size == self.capacity else 0
        order = (torch.arange(self.size) + start) % self.capacity
        return {k: v[order.to(self.device)].cpu().numpy() for k, v in self.data.items()}

    def state_dict(self) -> dict[str, Any]:
        return {"size": self.size, "ptr": self.ptr, "generator": self.generator.get_state(),
                **{k: v[: self.size].cpu().clone() for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Also into a larger buffer (an extended run): a full one's ring is laid out oldest first, so the
        next transition goes after the newest instead of over the oldest."""
        self.size, self.ptr = int(state["size"]), int(state["ptr"])
        grown = self.capacity > self.size and self.ptr != self.size
        order = (torch.arange(self.size) + self.ptr) % self.size if grown else slice(None)
        if self.PHYSICS not in state:  # a run begun before states were stored: its replay has none
            self.data.pop(self.PHYSICS, None)
        for k in self.data:
            self.data[k][: self.size] = state[k][order].to(self.device)
        if grown:
            self.ptr = self.size
        self.generator.set_state(state["generator"])


class WithSkill(torch.nn.Module):
    """An actor of s and a skill, exported as a policy of s alone with the skill fixed."""

    skill: torch.Tensor

    def __init__(self, actor: torch.nn.Module, skill: torch.Tensor) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("skill", skill.clone())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(torch.cat([obs, self.skill.to(obs).expand(*obs.shape[:-1], -1)], dim=-1))


class OnlineTrainer(RunLoop):
    """Runs (or resumes) one online run in `out_dir`; `request_stop` (thread-safe) ends it at the next step.
    The run skeleton is RunLoop's (fdq_core/run_loop.py); this fills in collection, its checkpoint
    and its final files."""

    config_section = "online"
    resumable_differences = (*RESUMABLE_DIFFERENCES, "total_steps")  # total_steps: _budget_differences
    resume_error = OnlineError
    checkpoint_on_stop = False  # a stop keeps the last checkpoint, taken at an episode end
    postfix_metric, postfix_format = "return", ".4g"

    def __init__(self, config: OnlineConfig, out_dir: str | os.PathLike,
                 on_progress: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.config = config
        self.algo_config = make_online_algo_config(config.algo, config.algo_params)
        check_device(config.device)  # before the environment and the buffer are built
        super().__init__(out_dir, on_progress, config.num_threads, config.seed)
        self.task = online_tasks.find(config.env)
        self.env = online_tasks.make_env(self.task)
        self.obs_dim, self.act_dim = self.env.obs_dim, self.env.act_dim
        self.pretrain_data = self._pretrain_sampler() if config.pretrain == "dataset" else None
        self.explorer: Explorer | None = None if config.intrinsic == "none" else \
            EXPLORERS[config.intrinsic](self.obs_dim, self.act_dim, ExplorerConfig(), config.device)
        self.skill_dim = self.explorer.skill_dim if self.explorer else 0  # SMM, DIAYN: the agent sees s and its skill
        agent_dim = self.obs_dim + self.skill_dim
        self.algo = ONLINE_ALGORITHMS[config.algo](agent_dim, self.act_dim, self.algo_config, device=config.device)
        physics = getattr(self.env, "physics_state", None)  # DeepMind Control: states kept for relabelling
        self.buffer = ReplayBuffer(agent_dim, self.act_dim, config.capacity, config.seed, config.device,
                                   physics_dim=len(physics()) if physics else 0)
        self.rng = np.random.default_rng(config.seed)  # the random-action phase's actions
        self.normalizer = Normalizer.identity(self.obs_dim)  # online: raw states, as SAC and TD3 are run
        self.pretrain_done = 0  # dynamics steps taken (Algorithm 2 or 3); self.step: environment steps taken
        self.episode = 0  # training episodes started
        self._episode_returns: list[float] = []  # returns of the episodes that ended in the open log interval

    def _pretrain_sampler(self) -> TensorBatchSampler:
        from fdq_core.data.formats import read_dataset

        cfg = self.config
        try:
            dataset = read_dataset(cfg.pretrain_dataset)[0]  # any format fdq-train reads (a Minari dataset too)
        except DatasetError as exc:
            raise OnlineError(f"pretrain_dataset: {exc}") from None
        if (dataset.obs_dim, dataset.act_dim) != (self.obs_dim, self.act_dim):
            raise OnlineError(f"pretrain_dataset {cfg.pretrain_dataset} has {dataset.obs_dim} observations and "
                              f"{dataset.act_dim} actions, {self.task.env_id} {self.obs_dim} and {self.act_dim}: "
                              "give a dataset of this task")
        self.pretrain_source = {"path": cfg.pretrain_dataset, "transitions": len(dataset)}
        return TensorBatchSampler(dataset, Normalizer.identity(self.obs_dim), seed=cfg.seed + 7, device=cfg.device)

    # --- config and checkpoints ---------------------------------------------------------------------
    def config_dict(self) -> dict[str, Any]:
        return {
            "online": asdict(self.config),
            "algo": {**asdict(self.algo_config), "hidden_sizes": list(self.algo_config.hidden_sizes)},
            "env": {"task": self.task.name, "env_id": self.task.env_id, "obs_dim": self.obs_dim,
                    "act_dim": self.act_dim, "horizon": self.env.horizon},
        }

    def _checkpoint_state(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT, "kind": "online", "step": self.step, "episode": self.episode,
            "pretrain_done": self.pretrain_done, "config": self.config_dict(), "algo": self.algo.state_dict(),
            "explorer": self.explorer.checkpoint() if self.explorer else None,
            "buffer": self.buffer.state_dict(), "torch_rng": torch.get_rng_state(),
            "action_rng": self.rng.bit_generator.state,
            "pretrain_sampler": self.pretrain_data.state_dict() if self.pretrain_data else None,
            **self._best_state(), **self._interval_state(),
            "episode_returns": list(self._episode_returns),
        }

    def _check_format(self, path: Path, state: dict[str, Any]) -> None:
        if state.get("format") != CHECKPOINT_FORMAT or state.get("kind") != "online":
            raise OnlineError(f"{path} is not an online run's checkpoint: use a new output directory")

    def _budget_differences(self, saved: dict[str, Any]) -> list[str]:
        saved_total = int(saved["online"]["total_steps"])  # a run never steps past its own total
        if self.config.total_steps < saved_total:
            return [f"total_steps (it ran to {saved_total}; a run can be extended, not shortened)"]
        return []

    def _data_differences(self, path: Path, saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
        return ["environment"] if saved["env"] != current["env"] else []

    def _restore(self, state: dict[str, Any]) -> None:
        self.buffer.load_state_dict(state["buffer"])
        if self.explorer is not None:
            self.explorer.restore(state["explorer"])
        self.rng.bit_generator.state = state["action_rng"]
        if self.pretrain_data is not None:
            self.pretrain_data.load_state_dict(state["pretrain_sampler"])
        self.episode = int(state["episode"])
        self.pretrain_done = int(state["pretrain_done"])
        # checkpoints written before this key: the open interval's episode returns start empty
        self._episode_returns = [float(r) for r in state.get("episode_returns", [])]
        saved_total = int(state["config"]["online"]["total_steps"])
        if self.config.total_steps > saved_total and self.step == saved_total:
            self._extend_finished_run()

    def _extend_finished_run(self) -> None:
        """A finished run given more steps goes on from its last step. Its final checkpoint may sit inside
        an episode, which cannot be resumed (a reset seed is the environment's whole state at episode
        starts only): that episode ends there as a timeout, and the next one starts. So an extended run
        equals one trained with the longer budget up to that cut, not after it."""
        last = (self.buffer.ptr - 1) % self.buffer.capacity
        if len(self.buffer) and not (self.buffer.data["terminals"][last] or self.buffer.data["timeouts"][last]):
            self.buffer.data["timeouts"][last] = 1.0
            self.episode += 1

    # --- policy -------------------------------------------------------------------------------------
    def _agent_obs(self, obs: np.ndarray, episode: int | None = None) -> np.ndarray:
        """What the agent sees: the observation, and with a skill-conditioned explorer (SMM) the one-hot
        skill of training episode `episode` (None: skill 0, the one evaluations and exports use)."""
        if self.explorer is None or not self.skill_dim:
            return obs
        skill = self.explorer.skill(self.config.seed, episode) if episode is not None else self._fixed_skill()
        return np.concatenate([obs, skill.numpy().astype(obs.dtype)], axis=-1)

    def _fixed_skill(self) -> torch.Tensor:
        skill = torch.zeros(self.skill_dim)
        skill[0] = 1.0
        return skill

    def policy_fn(self) -> Callable[[np.ndarray], np.ndarray]:
        def act(obs: np.ndarray) -> np.ndarray:
            x = as_tensor(np.atleast_2d(self._agent_obs(np.asarray(obs, np.float32))), self.config.device)
            return self.algo.act(x).cpu().numpy().reshape(np.shape(obs)[:-1] + (-1,))

        return act

    def export(self, path: Path) -> Path:
        metadata = {"task": self.task.name, "env_id": self.task.env_id, "algo": self.config.algo,
                    "step": self.step, "feature_names": [f"obs[{i}]" for i in range(self.obs_dim)],
                    "act_dim": self.act_dim, "config": self.config_dict()}
        actor = self.algo.actor if not self.skill_dim else WithSkill(self.algo.actor, self._fixed_skill())
        return export_policy(actor, self.normalizer, path, metadata, -1.0, 1.0)

    def _run_evaluation(self) -> dict[str, float]:
        cfg = self.config
        return online_tasks.evaluate(self.task, self.policy_fn(), episodes=cfg.eval_episodes, seed=cfg.eval_seed)

    def _evaluated(self, metrics: dict[str, float]) -> None:
        if self.config.keep_policies:
            self.export(self.out_dir / f"policy_step_{self.step}.pt2")

    # --- the loop -----------------------------------------------------------------------------------
    def _pretrain_on_dataset(self, logger: MetricsLogger) -> None:
        """Algorithm 3, before the first environment step; checkpointed when done, redone if stopped."""
        cfg = self.config
        assert self.pretrain_data is not None
        losses = []
        bar = progress_bar(cfg.pretrain_steps, "pretrain", "step", enabled=cfg.progress)
        while self.pretrain_done < cfg.pretrain_steps and not self._stop.is_set():
            losses.append(self.algo.pretrain_update(self.pretrain_data.sample(cfg.batch_size))["pretrain/dynamics_loss"])
            self.pretrain_done += 1
            bar.update(1)
        bar.close()
        if self.pretrain_done >= cfg.pretrain_steps:
            logger.log(0, {"pretrain/dynamics_loss": float(torch.stack(losses[-1000:]).double().mean()) if losses else float("nan"),
                           "pretrain/dataset_steps": float(self.pretrain_done)})

    def _train(self, logger: MetricsLogger, resumed: bool) -> dict[str, float]:
        cfg = self.config
        if self.pretrain_data is not None and self.pretrain_done < cfg.pretrain_steps:
            self._pretrain_on_dataset(logger)  # a stop during it left no checkpoint: it starts again
            if self.pretrain_done < cfg.pretrain_steps:
                return {}
            self.save_checkpoint()
        if self.step >= cfg.start_steps and self.algo.phase == "pretrain":
            self.algo.start_training()
        return self._collect_and_train(logger)

    def _collect_and_train(self, logger: MetricsLogger) -> dict[str, float]:
        cfg = self.config
        final: dict[str, float] = {}
        bar = progress_bar(cfg.total_steps, f"{cfg.algo} {cfg.env}", "step", enabled=cfg.progress, initial=self.step)
        obs = self._agent_obs(self.env.reset(seed=train_episode_seed(cfg.seed, self.episode)), self.episode)
        episode_return, last_checkpoint = 0.0, self.step
        self._start_clock()
        try:
            while self.step < cfg.total_steps and not self._stop.is_set():
                random_phase = self.step < cfg.start_steps
                if random_phase:
                    action = self.rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
                else:
                    x = as_tensor(obs[None], cfg.device)
                    action = self.algo.explore(x)[0].cpu().numpy()
                next_env_obs, reward, terminated, truncated = self.env.step(action)
                next_obs = self._agent_obs(next_env_obs, self.episode)
                self.buffer.add(obs, action, reward, next_obs, terminated, truncated, self._physics())
                self._stepped(bar)
                episode_return += reward
                if random_phase:
                    if cfg.pretrain == "random" and len(self.buffer) >= cfg.batch_size:
                        self._accumulate(self.algo.pretrain_update(self.buffer.sample(cfg.batch_size)))
                        self.pretrain_done += 1
                    if self.step == cfg.start_steps:
                        self.algo.start_training()  # targets start from the (pretrained) critics
                else:
                    for _ in range(cfg.updates_per_step):
                        self._accumulate(self.algo.update(self._rl_batch()))
                ended = terminated or truncated
                if ended:
                    self._episode_returns.append(episode_return)
                    self.episode += 1
                    obs = self._agent_obs(self.env.reset(seed=train_episode_seed(cfg.seed, self.episode)), self.episode)
                    episode_return = 0.0
                else:
                    obs = next_obs
                evaluate_now = bool(cfg.eval_interval) and self.step % cfg.eval_interval == 0
                if self.step % cfg.log_interval == 0 or evaluate_now or self.step == cfg.total_steps:
                    final = self._log_interval(logger, bar, evaluate_now)
                if ended and self.step - last_checkpoint >= cfg.checkpoint_interval and self.step < cfg.total_steps:
                    self.save_checkpoint()
                    last_checkpoint = self.step
        finally:
            bar.close()
        if self._stop.is_set() and self.step < cfg.total_steps:
            self.step = last_checkpoint  # what the kept checkpoint holds: the step a rerun resumes from
        return final

    def _physics(self) -> np.ndarray | None:
        state = getattr(self.env, "physics_state", None)
        return state() if state and ReplayBuffer.PHYSICS in self.buffer.data else None

    def _rl_batch(self) -> Batch:
        """A batch for the RL update: the buffer's, its rewards the explorer's intrinsic ones if there is one."""
        batch = self.buffer.sample(self.config.batch_size)
        if self.explorer is None:
            return batch
        self._accumulate(self.explorer.update(batch))
        return dataclasses.replace(batch, rewards=self.explorer.reward(batch))

    def _interval_metrics(self, row: dict[str, float], steps_per_s: float) -> None:
        row["charts/steps_per_s"] = steps_per_s
        row["charts/phase_is_random"] = float(self.step <= self.config.start_steps)  # the step just taken's
        if self._episode_returns:
            row["train/episode_return"] = float(np.mean(self._episode_returns))

    def _new_interval(self) -> None:
        super()._new_interval()
        self._episode_returns.clear()

    # --- the end of the run -------------------------------------------------------------------------
    def _write_final_files(self, logger: MetricsLogger) -> None:
        if self.config.save_buffer:
            self.write_buffer(self.out_dir / "replay.hdf5")

    def _close(self, logger: MetricsLogger) -> None:
        super()._close(logger)
        self.env.close()

    def write_buffer(self, path: Path) -> Path:
        """The replay buffer as an HDF5 dataset (D4RL keys), oldest transition first; the open last
        episode ends in a timeout."""
        from fdq_core.data.hdf5 import write_hdf5

        columns = self.buffer.ordered()
        for key in ("observations", "next_observations"):  # the environment's observation, without a skill
            columns[key] = columns[key][:, : self.obs_dim]
        columns["timeouts"][-1] = columns["timeouts"][-1] or not columns["terminals"][-1]
        dataset = TransitionDataset.from_columns(columns, attrs={"source": f"fdq online {self.config.algo} replay buffer",
                                           "task": self.task.name, "env_id": self.task.env_id,
                                           "seed": self.config.seed, "steps": self.step,
                                           "intrinsic": self.config.intrinsic})
        physics = {k: columns[k] for k in (ReplayBuffer.PHYSICS,) if k in columns}  # fdq-train --reward-task's
        return write_hdf5(path, dataset, extra=physics)

    def _summary(self, result: TrainResult) -> dict[str, Any]:
        cfg = self.config
        return {
            "algo": cfg.algo, "env": cfg.env, "env_id": self.task.env_id, "seed": cfg.seed,
            "pretrain": cfg.pretrain, "pretrain_steps": self.pretrain_done, "intrinsic": cfg.intrinsic,
            "joint_loss_weight": self.algo_config.joint_loss_weight, "total_steps": cfg.total_steps,
            "episodes": self.episode, "final_metrics": result.final_metrics,
            "final_eval": result.final_metrics.get("eval/return_mean"),
            "best_eval": result.best_eval, "best_eval_step": self.best_eval_step,
            "eval_metric": "eval/return_mean",
        }

    def _plot_learning_curve(self) -> None:
        from fdq_core.plots import plot_learning_curve

        cfg = self.config
        shaded = cfg.start_steps if cfg.pretrain == "random" else 0
        plot_learning_curve(self.out_dir / "metrics.csv", self.out_dir / "learning_curve.png", shaded,
                            dynamics_trained=cfg.pretrain != "none" or self.algo_config.joint_loss_weight > 0,
                            x_label="environment step")
