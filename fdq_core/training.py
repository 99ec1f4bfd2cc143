"""The training loop: forward-dynamics pretraining for `pretrain_rate` of the step budget, then the
offline-RL algorithm; metrics, evaluation, atomic checkpoints and exact resume (the run skeleton it
shares with the online trainer is fdq_core/run_loop.py's).

A run is a directory: config.yaml, checkpoint.pt (latest), metrics.csv, policy.pt2 (final export),
monitor.pt2 (the deployment monitor, fdq_core/monitor.py), policy_best.pt2 (best evaluation, when an evaluator is given), summary.json, learning_curve.png, and
checkpoints/step_<N>.pt for each step in keep_checkpoints (`fdq-export` exports any of them).
"""

from __future__ import annotations

import math
import os
import threading
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fdq_core.action_bounds import ActionBounds
from fdq_core.algos import OfflineAlgorithm, algorithm_class, make_algo_config
from fdq_core.allocator import keep_freed_memory
from fdq_core.batch import TensorBatchSampler, as_tensor
from fdq_core.checkpoints import CheckpointError, read_checkpoint, write_checkpoint
from fdq_core.config_cli import check_finite
from fdq_core.data.dataset import DatasetError, Normalizer, TransitionDataset
from fdq_core.data_contract import contract_action_bounds, dataset_contract, dataset_source
from fdq_core.errors import FdqError
from fdq_core.export import export_policy
from fdq_core.graphs import CudaGraphReplayer, graph_refusal
from fdq_core.metrics import MetricsLogger
from fdq_core.precision import check_bf16, check_device
from fdq_core.progress import progress_bar
from fdq_core.run_loop import RunLoop, TrainResult
from fdq_core.run_loop import finished_run as finished_run  # re-exported: imported from here
from fdq_core.run_loop import seed_everything as seed_everything
from fdq_core.run_loop import with_added_defaults as with_added_defaults

CHECKPOINT_FORMAT = 1
ACTOR_LR_SCHEDULES = ("constant", "cosine")
EPISODE_FILTERS = ("", "all", "success")
# Settings that do not change what is learned, so a resumed run may differ in them.
RESUMABLE_DIFFERENCES = ("log_interval", "checkpoint_interval", "eval_interval", "eval_at_end", "num_threads",
                         "progress", "keep_checkpoints", "monitor", "cuda_graphs")

PolicyFn = Callable[[np.ndarray], np.ndarray]
Evaluator = Callable[[PolicyFn], dict[str, float]]


class DivergenceError(FdqError, RuntimeError):
    """Training produced a NaN or infinite loss or weight: the run stops, its last finite checkpoint
    is kept, and nothing non-finite is checkpointed or exported."""


@dataclass
class TrainConfig:
    """One training run. Dumped as config.yaml beside every checkpoint."""

    algo: str = "td3_bc"  # algorithm name (fdq_core.algos.ALGORITHMS)
    total_steps: int = 100_000  # gradient-step budget, pretraining included
    pretrain_rate: float = 0.1  # share of total_steps spent on forward-dynamics pretraining; 0 = vanilla
    # (fdq-train: 0 when not given for bc, which has no Q-network to pretrain)
    batch_size: int = 256  # transitions per gradient step (both phases)
    seed: int = 0  # seeds weights, batch sampling, noise, the dataset fraction and the held-out split
    dataset_fraction: float = 1.0  # share of the dataset's transitions to train on
    # which share: "random", a uniform draw by seed (the paper's D4RL and Robomimic protocol), or "front",
    # the first transitions in the dataset's order (ExoRL's: what an exploration agent collected first)
    fraction_order: str = "random"
    # rows dropped from the dataset's front before the episode filter and the fraction: an exploration
    # run's uniformly random seed steps, which are 0.04% of an ExoRL 10M-step file but 4% of a 100k one
    dataset_skip: int = 0
    # "all" episodes, or "success": only those ending in a terminal (a task end; success in the Lift/Can
    # specs), before the fraction is drawn (bc on them: filtered BC, robomimic's "BC on the good data");
    # "": the algorithm's own (success for filtered_bc, all for the others)
    episode_filter: str = ""
    heldout_fraction: float = 0.05  # share kept out of pretraining to measure held-out dynamics MSE
    # standardise states with dataset statistics (TD3+BC's recipe); not given (None): the algorithm's own,
    # which is yes for all but bcq (raw states, as robomimic's; measured in benchmarks/robomimic/)
    normalize_states: bool | None = None
    reward_scale: float = 1.0  # rewards are multiplied by this before training
    log_interval: int = 1000  # steps between metric rows (losses averaged over the interval)
    eval_interval: int = 0  # steps between evaluations (0: only at the end); needs an evaluator
    eval_metric: str = "eval/return_mean"  # what "best" means for policy_best.pt2 (fdq-train: the --eval
    # environment's own metric unless given, eval/success_rate for a sim task)
    eval_at_end: bool = True  # also evaluate the final policy; False when the caller evaluates it itself
    # (the main job measures the final policy over ROS topics, so an in-process copy would be wasted time)
    checkpoint_interval: int = 10_000  # steps between checkpoints (also written at the end and on stop)
    keep_checkpoints: list[int] = field(default_factory=list)  # steps whose checkpoint is also kept, as
    # checkpoints/step_<N>.pt (checkpoint.pt is overwritten), e.g. to export an intermediate policy with fdq-export
    num_threads: int = 1  # torch intra-op threads (0: torch's default). 1: these small nets gain little from
    # more, and 2 threads collapse on shared cores (measured under load 9: 0.7 steps/s vs 159 with 1)
    device: str = "cpu"  # torch device
    # Replay each update as one captured CUDA graph (fdq_core/graphs.py; device cuda only): on a GPU these
    # small updates are bound by kernel launches. Same maths; needs a constant learning rate and float32.
    cuda_graphs: bool = False
    # Actor learning rate over the RL phase: "constant", or "cosine" (decayed to 0 at the end, as the
    # IQL authors' implementation does: the exported final policy is then a settled one, not a snapshot
    # of an actor still moving with the critic).
    actor_lr_schedule: str = "constant"
    progress: bool = True  # show progress (a bar on a terminal, a line every few seconds otherwise)
    algo_params: dict[str, Any] = field(default_factory=dict)  # overrides of the algorithm's settings
    # At the end: refit the next-state head on the final trunk by least squares, calibrate its per-step
    # error on the held-out transitions and write monitor.pt2 beside policy.pt2 (docs/monitor.md).
    monitor: bool = True

    def __post_init__(self) -> None:
        check_finite(self)
        if not 0.0 <= self.pretrain_rate < 1.0:
            raise ValueError(f"pretrain_rate must be in [0, 1), got {self.pretrain_rate}")
        for name in ("total_steps", "batch_size", "log_interval", "checkpoint_interval"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} is {getattr(self, name)}: it must be 1 or more")
        if self.eval_interval < 0:
            raise ValueError(f"eval_interval is {self.eval_interval}: use 0 (only at the end) or a positive step count")
        if not 0.0 <= self.heldout_fraction < 1.0:
            raise ValueError(f"heldout_fraction is {self.heldout_fraction}: it must be in [0, 1)")
        if not 0.0 < self.dataset_fraction <= 1.0:
            raise ValueError(f"dataset_fraction is {self.dataset_fraction}: it must be in (0, 1]")
        if self.fraction_order not in ("random", "front"):
            raise ValueError(f"fraction_order is {self.fraction_order!r}: use random or front")
        if self.dataset_skip < 0:
            raise ValueError(f"dataset_skip is {self.dataset_skip}: use 0 or a number of rows to drop")
        algo = algorithm_class(self.algo)  # unknown algorithm: fail now
        if self.normalize_states is None:  # resolved here, so config.yaml records what the run did
            self.normalize_states = algo.normalize_states
        if not algo.uses_q_network and (self.pretrain_rate > 0 or self.algo_params.get("joint_loss_weight", 0)):
            raise ValueError(f"{self.algo} trains no Q-network, so forward-dynamics pretraining does not apply: "
                             "use pretrain_rate 0 (fdq-train --pretrain-rate 0) and no joint loss with it")
        if self.episode_filter not in EPISODE_FILTERS:
            raise ValueError(f"episode_filter must be one of {EPISODE_FILTERS}, got {self.episode_filter!r}")
        self.keep_checkpoints = sorted({int(s) for s in self.keep_checkpoints})  # from YAML or ROS as well
        if any(s < 1 for s in self.keep_checkpoints):
            raise ValueError(f"keep_checkpoints are steps >= 1, got {self.keep_checkpoints}")
        if self.actor_lr_schedule not in ACTOR_LR_SCHEDULES:
            raise ValueError(f"actor_lr_schedule must be one of {ACTOR_LR_SCHEDULES}, got {self.actor_lr_schedule!r}")
        if self.cuda_graphs and not str(self.device).startswith("cuda"):
            raise ValueError(f"cuda_graphs captures updates on a CUDA GPU, not on device {self.device!r}: "
                             "use device cuda, or leave cuda_graphs off")

    @property
    def pretrain_steps(self) -> int:
        return int(round(self.pretrain_rate * self.total_steps))


def batch_shortfall(total: int, filtered: int, kept: int, fraction: float, batch_size: int) -> str:
    """What is short when a dataset leaves `kept` < `batch_size` transitions to train on (after the
    episode filter left `filtered` of `total`, and `fraction` of those), else ''. A fraction that does
    is refused with FRACTION_FIX (fdq-train, fdq-study); a whole dataset that does trains with a warning."""
    if kept >= batch_size:
        return ""
    if fraction < 1.0:
        return (f"dataset_fraction {fraction:g} leaves {kept} of the dataset's {total} transitions, fewer than one "
                f"batch ({batch_size})")
    which = f"its successful episodes hold {kept} of its {total} transitions" if filtered < total \
        else f"it has {kept} transitions"
    return f"the dataset is smaller than one batch: {which}, fewer than batch_size {batch_size}"


FRACTION_FIX = ": use a larger fraction or a smaller batch_size (--batch-size)"


class Trainer(RunLoop):
    """Runs (or resumes) one training run in `out_dir`. Thread-safe stop/checkpoint requests let a
    ROS node or a signal handler drive it while it trains. The run skeleton is RunLoop's
    (fdq_core/run_loop.py); this fills in the offline loop, its checkpoint and its final files."""

    config_section = "train"
    resumable_differences = RESUMABLE_DIFFERENCES
    resume_error = CheckpointError
    checkpoint_on_stop = True  # checkpoint.pt is written at the end and on stop
    postfix_metric, postfix_format = "loss", ".3g"

    def __init__(
        self,
        config: TrainConfig,
        dataset: TransitionDataset,
        out_dir: str | os.PathLike,
        evaluator: Evaluator | None = None,
        action_bounds: ActionBounds | tuple[Any, Any] | None = None,
        metadata: dict[str, Any] | None = None,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.config = config
        self.algo_config = make_algo_config(config.algo, config.algo_params)
        check_device(config.device)
        if self.algo_config.bf16:
            check_bf16(config.device)  # emulated bf16 trains several times slower than float32
        refusal = graph_refusal(self.algo_config, config.actor_lr_schedule) if config.cuda_graphs else None
        if refusal:
            raise ValueError(f"cuda_graphs: {refusal}")
        self.evaluator = evaluator
        # Default: the bounds of the dataset's task spec, else [-1, 1]; the networks act in [-1, 1], mapped
        # to them per axis where they differ (fdq_core.action_bounds).
        bounds = action_bounds if action_bounds is not None else contract_action_bounds(dataset.attrs)
        self.action_bounds = bounds if isinstance(bounds, ActionBounds) else \
            ActionBounds.of(bounds if bounds is not None else (-1.0, 1.0), dataset.act_dim)
        # The dataset's task contract goes into every exported policy; the caller's metadata wins.
        self.metadata = {**dataset_contract(dataset.attrs), **(metadata or {})}
        self.dataset_source = dataset_source(self.metadata.get("dataset"))  # path + content hash, if a file
        self._checkpoint_now = threading.Event()
        keep_freed_memory()  # large activations (CQL) reuse the heap instead of fresh pages per update
        super().__init__(out_dir, on_progress, config.num_threads, config.seed)
        self.full_dataset = dataset
        episodes = config.episode_filter or algorithm_class(config.algo).episode_filter
        kept = dataset.without_front(config.dataset_skip)
        kept = kept.successful_episodes() if episodes == "success" else kept
        self.dataset = kept.fraction(config.dataset_fraction, seed=config.seed, order=config.fraction_order)
        if self.action_bounds.scaled:
            self.dataset = self.dataset.with_actions(self.action_bounds.to_unit(self.dataset.actions))
        # Fewer transitions than one batch train on a handful drawn over and over (0.00001 of the Lift
        # data: one): a fraction that leaves so few is refused; a file (or its successful episodes) that
        # small still trains, as tests and smoke runs do, but not silently.
        shortfall = batch_shortfall(len(dataset), len(kept), len(self.dataset), config.dataset_fraction,
                                    config.batch_size)
        if shortfall and config.dataset_fraction < 1.0:
            raise DatasetError(shortfall + FRACTION_FIX)
        if shortfall:
            warnings.warn(f"{shortfall}: each batch draws transitions more than once", stacklevel=2)
        self.normalizer = (
            Normalizer.fit(self.dataset.observations)
            if config.normalize_states
            else Normalizer.identity(self.dataset.obs_dim)
        )
        self.sampler = TensorBatchSampler(
            self.dataset, self.normalizer, seed=config.seed, device=config.device, reward_scale=config.reward_scale
        )
        n_heldout = int(round(config.heldout_fraction * len(self.dataset))) if len(self.dataset) >= 20 else 0
        order = np.random.default_rng(config.seed + 1).permutation(len(self.dataset))
        self.heldout_batch = self.sampler.take(torch.as_tensor(order[:n_heldout])) if n_heldout else None
        self.pretrain_pool = torch.as_tensor(np.sort(order[n_heldout:]), device=self.sampler.device)
        # States every export's commands are checked on (finite, or nothing is written): a seeded 256
        self.probe_states = self.dataset.observations[np.sort(order[:256])]
        self.algo: OfflineAlgorithm = algorithm_class(config.algo)(
            self.dataset.obs_dim, self.dataset.act_dim, self.algo_config, device=config.device
        )
        self.algo.attach_dataset(self.dataset, self.sampler)  # IRIS indexes its subgoals here
        self.monitor_report: dict[str, Any] | None = None  # write_monitor()'s, for summary.json
        self._bar: Any = None  # the run's progress bar, open until the run's files are written

    # --- requests from other threads ------------------------------------------------------------
    def request_checkpoint(self) -> None:
        self._checkpoint_now.set()

    # --- config and checkpoints -------------------------------------------------------------------
    def config_dict(self) -> dict[str, Any]:
        return {
            "train": asdict(self.config),
            "algo": {**asdict(self.algo_config), "hidden_sizes": list(self.algo_config.hidden_sizes)},
            "dataset": {
                "transitions": len(self.dataset),
                "obs_dim": self.dataset.obs_dim,
                "act_dim": self.dataset.act_dim,
                "feature_names": list(self.dataset.feature_names),
                **self.dataset_source,
            },
        }

    def _kept_step(self) -> str:
        """What the divergence message says is kept."""
        if not self.checkpoint_path.exists():
            return "no checkpoint was written yet"
        return f"the last finite checkpoint (step {int(read_checkpoint(self.checkpoint_path)['step'])}) is kept"

    def _check_finite(self, row: dict[str, float]) -> None:
        """Stop a diverged run at the log interval where a loss went NaN or infinite."""
        bad = sorted(k for k, v in row.items() if k.startswith(("losses/", "pretrain/")) and not math.isfinite(v))
        if bad:
            raise DivergenceError(
                f"training diverged by step {self.step}: {bad[0]} is {row[bad[0]]}; {self._kept_step()}, nothing "
                "is exported -> lower the learning rates (--set critic_lr=..., actor_lr=...) or check the dataset's "
                "rewards and --reward-scale, in a new output directory")

    def save_checkpoint(self) -> Path:
        bad = self.algo.nonfinite_weights()
        if bad:
            raise DivergenceError(f"training diverged by step {self.step}: {', '.join(bad)} hold NaN or infinite "
                                  f"weights; {self._kept_step()}, nothing is exported -> lower the learning rates "
                                  "or check the dataset's rewards, in a new output directory")
        return super().save_checkpoint()

    def _checkpoint_state(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "step": self.step,
            "config": self.config_dict(),
            "algo": self.algo.state_dict(),
            "sampler": self.sampler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "normalizer": self.normalizer.state_dict(),
            **self._best_state(),
            # What export() adds to the weights, so fdq-export reproduces the run's policy file exactly.
            "export": {"metadata": self.metadata, **self.action_bounds.state()},
            **self._interval_state(),
        }

    def _checkpoint_written(self, state: dict[str, Any]) -> None:
        if self.step in self.config.keep_checkpoints:
            kept = self.out_dir / "checkpoints" / f"step_{self.step}.pt"
            kept.parent.mkdir(exist_ok=True)
            write_checkpoint(state, kept)

    def _check_format(self, path: Path, state: dict[str, Any]) -> None:
        if state.get("format") != CHECKPOINT_FORMAT or "config" not in state:
            raise CheckpointError(f"{path}: not an offline training run's checkpoint (format {state.get('format')!r}): "
                                  "use a new output directory, or delete it to start the run over")

    def _data_differences(self, path: Path, saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
        for key in ("obs_dim", "act_dim"):
            if saved["dataset"][key] != current["dataset"][key]:
                raise CheckpointError(
                    f"{path} was trained with {key}={saved['dataset'][key]}, this dataset has "
                    f"{key}={current['dataset'][key]}: use a new output directory for this dataset"
                )
        # The file may move (path not compared); its content hash only where both runs recorded one.
        both = "content_sha256" in saved["dataset"] and "content_sha256" in current["dataset"]
        saved_data, current_data = ({k: v for k, v in d.items() if k != "path" and (k != "content_sha256" or both)}
                                    for d in (saved["dataset"], current["dataset"]))
        return ["dataset"] if saved_data != current_data else []

    def _restore(self, state: dict[str, Any]) -> None:
        saved = bool(state.get("export", {}).get("action_scaled", False))
        if saved != self.action_bounds.scaled:
            how = {True: "in [-1, 1], mapped from the command bounds", False: "as the dataset holds them"}
            raise CheckpointError(f"the checkpoint's run learnt its actions {how[saved]}, this run would learn them "
                                  f"{how[self.action_bounds.scaled]}: start a new run (another --out)")
        self.sampler.load_state_dict(state["sampler"])
        self.normalizer = Normalizer.from_state_dict(state["normalizer"])

    # --- policy ----------------------------------------------------------------------------------
    def policy_fn(self) -> PolicyFn:
        """Raw observations (numpy) -> actions, as the deployed policy computes them; its `export(path)`
        writes it as a policy file, for an evaluator that runs it in other processes."""
        bounds = self.action_bounds
        low, high = float(bounds.low.min()), float(bounds.high.max())
        if bounds.scaled:  # [-1, 1] -> each axis's [low, high]
            device = self.config.device
            mid, half, lo, hi = (torch.as_tensor(v, dtype=torch.float32, device=device)
                                 for v in (bounds.mid, bounds.half, bounds.low, bounds.high))

            def act(obs: np.ndarray) -> np.ndarray:
                x = as_tensor(self.normalizer(np.atleast_2d(obs)), device)
                a = torch.minimum(torch.maximum(self.algo.act(x) * half + mid, lo), hi)
                return a.cpu().numpy().reshape(np.shape(obs)[:-1] + (-1,))
        else:  # [-1, 1] (or a run from before the map): the clamp as it always was
            def act(obs: np.ndarray) -> np.ndarray:
                x = as_tensor(self.normalizer(np.atleast_2d(obs)), self.config.device)
                return self.algo.act(x).clamp(low, high).cpu().numpy().reshape(np.shape(obs)[:-1] + (-1,))

        act.export = self.export  # type: ignore[attr-defined]
        return act

    def export(self, path: Path) -> Path:
        return export_run_policy(self.algo, self.normalizer, self.config_dict(), self.step, self.metadata,
                                 self.action_bounds, path, self.probe_states)

    @property
    def eval_metric(self) -> str:
        return self.config.eval_metric

    def _run_evaluation(self) -> dict[str, float]:
        return {} if self.evaluator is None else self.evaluator(self.policy_fn())

    # --- the loop --------------------------------------------------------------------------------
    def _schedule_actor_lr(self) -> None:
        """Set the actor's learning rate for the coming RL step (a function of the step alone, so a
        resumed run follows the same schedule)."""
        cfg = self.config
        optimizer = self.algo.optimizers().get("actor_optimizer")
        if cfg.actor_lr_schedule == "constant" or optimizer is None:
            return
        total = max(1, cfg.total_steps - cfg.pretrain_steps)
        done = min(max(0, self.step - cfg.pretrain_steps), total)
        lr = self.algo_config.actor_lr * 0.5 * (1.0 + math.cos(math.pi * done / total))
        for group in optimizer.param_groups:
            group["lr"] = lr

    def _heldout_metrics(self) -> dict[str, float]:
        if self.heldout_batch is None or not self.algo.uses_q_network:  # BC: no dynamics head is trained
            return {}
        return {"pretrain/heldout_dynamics_mse": self.algo.dynamics_mse(self.heldout_batch)}

    def _train(self, logger: MetricsLogger, resumed: bool) -> dict[str, float]:
        cfg = self.config
        if not resumed:
            logger.log(0, self._heldout_metrics())
        pretrain_steps = cfg.pretrain_steps
        if self.step >= pretrain_steps and self.algo.phase == "pretrain":
            self.algo.start_training()
        scheduled = cfg.actor_lr_schedule != "constant"
        # What runs the updates: the algorithm itself, or its updates replayed as CUDA graphs (made here,
        # after a checkpoint has replaced the optimisers' state tensors).
        updates: OfflineAlgorithm | CudaGraphReplayer = CudaGraphReplayer(self.algo) if cfg.cuda_graphs else self.algo
        self._start_clock()
        final: dict[str, float] = {}
        bar = self._bar = progress_bar(cfg.total_steps, f"{cfg.algo}", "step", enabled=cfg.progress, initial=self.step)
        while self.step < cfg.total_steps and not self._stop.is_set():
            if self.step < pretrain_steps:
                metrics = updates.pretrain_update(self.sampler.sample(cfg.batch_size, self.pretrain_pool))
            else:
                if self.algo.phase == "pretrain":
                    self.algo.start_training()
                if scheduled:
                    self._schedule_actor_lr()
                metrics = updates.update(self.sampler.sample(cfg.batch_size))
            self._stepped(bar)
            self._accumulate(metrics)
            boundary = self.step == pretrain_steps or self.step == cfg.total_steps
            evaluate_now = bool(cfg.eval_interval) and self.step % cfg.eval_interval == 0 \
                and self.step > pretrain_steps and (cfg.eval_at_end or self.step < cfg.total_steps)
            if self.step % cfg.log_interval == 0 or boundary or evaluate_now:
                final = self._log_interval(logger, bar, evaluate_now)
            if self.step % cfg.checkpoint_interval == 0 or self._checkpoint_now.is_set() \
                    or self.step in cfg.keep_checkpoints:
                self._checkpoint_now.clear()
                self.save_checkpoint()
        return final

    def _interval_metrics(self, row: dict[str, float], steps_per_s: float) -> None:
        self._check_finite(row)
        row.update(self._heldout_metrics())
        row["charts/steps_per_s"] = steps_per_s
        pretrain_steps = self.config.pretrain_steps
        row["charts/phase_is_pretrain"] = float(self.step <= pretrain_steps and pretrain_steps > 0)

    def _progress_fields(self) -> dict[str, Any]:
        return {"phase": self.algo.phase}

    # --- the end of the run ------------------------------------------------------------------------
    def _before_final_evaluation(self) -> None:
        if self.algo.phase == "pretrain":
            self.algo.start_training()  # a pretraining-only budget still exports an actor

    @property
    def _evaluates_at_end(self) -> bool:
        return self.config.eval_at_end

    def _write_final_files(self, logger: MetricsLogger) -> None:
        if self.config.monitor and self.algo.uses_q_network:  # BC has no trained trunk to monitor with
            logger.log(self.step, self.write_monitor())

    def _close(self, logger: MetricsLogger) -> None:
        if self._bar is not None:
            self._bar.close()
        super()._close(logger)

    def write_monitor(self) -> dict[str, float]:
        """Refit the next-state head on the current trunk, write monitor.pt2 and return its metrics.
        Fit on the transitions pretraining used (a seeded subsample when large), calibrated on the
        held-out ones. Also for a finished run: `write_run_monitor`."""
        from fdq_core.monitor import MAX_FIT_ROWS, export_monitor, fit_monitor

        pool = self.pretrain_pool
        if len(pool) > MAX_FIT_ROWS:
            pick = np.random.default_rng(self.config.seed + 2).choice(len(pool), MAX_FIT_ROWS, replace=False)
            pool = pool[torch.as_tensor(np.sort(pick))]
        module, report = fit_monitor(self.algo.critic, self.normalizer, self.sampler.take(pool.to(self.sampler.device)),
                                     self.heldout_batch, self.algo_config.dynamics_target == "delta")
        trained = self.algo_config.joint_loss_weight > 0
        report["network_head"] = "joint-trained" if trained else "pretrained (stale after RL)" \
            if self.config.pretrain_steps > 0 else "untrained"
        path = export_monitor(module, self.out_dir / "monitor.pt2",
                              policy_metadata(self.metadata, self.config_dict(), self.step), report["calibration"])
        self.monitor_report = {**report, "path": path.name}
        return {"monitor/network_head_heldout_mse": report["network_head_heldout_mse"],
                "monitor/refit_head_heldout_mse": report["refit_head_heldout_mse"],
                **{f"monitor/score_q{q}": v for q, v in report["calibration"]["quantiles"].items()}}

    @property
    def dynamics_trained(self) -> bool:
        """Whether the dynamics head learned in this run (pretraining, or the joint-loss variant); if
        not, its held-out MSE measures an untrained head and is not plotted."""
        return self.config.pretrain_steps > 0 or self.algo_config.joint_loss_weight > 0

    def _summary(self, result: TrainResult) -> dict[str, Any]:
        return {
            "algo": self.config.algo,
            "seed": self.config.seed,
            "pretrain_rate": self.config.pretrain_rate,
            "pretrain_steps": self.config.pretrain_steps,
            "total_steps": self.config.total_steps,
            "dataset_fraction": self.config.dataset_fraction,
            "fraction_order": self.config.fraction_order,
            "dataset_skip": self.config.dataset_skip,
            "episode_filter": self.dataset.attrs.get("episode_filter", "all"),
            "transitions": len(self.dataset),
            "dataset": {"transitions": len(self.full_dataset), **self.dataset_source},
            "final_metrics": result.final_metrics,
            "best_eval": result.best_eval,
            "best_eval_step": self.best_eval_step,
            # the final policy's score (policy.pt2), beside the best one's (policy_best.pt2)
            "final_eval": result.final_metrics.get(self.config.eval_metric) if self.evaluator else None,
            "eval_metric": self.config.eval_metric,
            "monitor": self.monitor_report,  # held-out errors of the stale and refit heads, calibration
        }

    def _plot_learning_curve(self) -> None:
        try:
            from fdq_core.plots import plot_learning_curve

            plot_learning_curve(self.out_dir / "metrics.csv", self.out_dir / "learning_curve.png", self.config.pretrain_steps,
                                dynamics_trained=self.dynamics_trained)
        except ImportError:  # matplotlib is optional for training itself
            pass


def policy_metadata(contract: dict[str, Any], config: dict[str, Any], step: int) -> dict[str, Any]:
    """The metadata of a run's exported policy: the run's task contract, then what the weights came
    from (one place, so the run's own export and fdq-export write the same file)."""
    return {
        **contract,
        "algo": config["train"]["algo"],
        "step": step,
        "feature_names": list(config["dataset"]["feature_names"]),
        "act_dim": config["dataset"]["act_dim"],
        "config": config,
    }


def export_run_policy(algo: OfflineAlgorithm, normalizer: Normalizer, config: dict[str, Any], step: int,
                      contract: dict[str, Any], action_bounds: ActionBounds,
                      path: str | os.PathLike, probe: np.ndarray | None = None) -> Path:
    """Export a run's actor at `step` to `path` (.pt2); its commands on `probe` (dataset states) must be
    finite (fdq_core.export.check_finite_policy)."""
    return export_policy(algo.actor, normalizer, path, policy_metadata(contract, config, step),
                         bounds=action_bounds, probe=probe)


def export_checkpoint(checkpoint: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Export the policy of one checkpoint (checkpoint.pt or checkpoints/step_<N>.pt) exactly as its
    run exported at that step."""
    path = Path(checkpoint)
    state = read_checkpoint(path)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an fdq training checkpoint (format {state.get('format')!r})")
    if "export" not in state:
        raise CheckpointError(f"{path} was written before checkpoints recorded their export settings: "
                              "use the run's policy.pt2, or resume the run with this version to write a new one")
    algo = _algo_of(state, "cpu")
    export = state["export"]
    return export_run_policy(algo, Normalizer.from_state_dict(state["normalizer"]), state["config"], int(state["step"]),
                             export["metadata"], ActionBounds.from_state(export, algo.act_dim), out)


def _algo_of(state: dict[str, Any], device: str) -> OfflineAlgorithm:
    config = state["config"]
    algo_name = config["train"]["algo"]
    algo_config = make_algo_config(algo_name, config["algo"])
    dims = config["dataset"]
    algo = algorithm_class(algo_name)(dims["obs_dim"], dims["act_dim"], algo_config, device=device)
    algo.load_state_dict(state["algo"])
    return algo


def load_run(out_dir: str | os.PathLike, device: str = "cpu") -> tuple[OfflineAlgorithm, Normalizer, dict[str, Any]]:
    """The algorithm (weights of the latest checkpoint), normaliser and config of a run directory."""
    path = Path(out_dir) / "checkpoint.pt"
    if not path.exists():
        raise CheckpointError(f"no checkpoint.pt in {out_dir}: is it a training run's output directory?")
    state = read_checkpoint(path, device)
    if state.get("format") != CHECKPOINT_FORMAT or "config" not in state:
        raise CheckpointError(f"{path}: not an offline training run's checkpoint")
    algo = _algo_of(state, device)
    return algo, Normalizer.from_state_dict(state["normalizer"]), {**state["config"], "step": state["step"]}


def write_run_monitor(out_dir: str | os.PathLike, dataset: TransitionDataset) -> dict[str, Any]:
    """Write monitor.pt2 for a run directory from its latest checkpoint and the dataset it trained on
    (the same split, fit and calibration as at the end of its run); returns the monitor's report."""
    path = Path(out_dir) / "checkpoint.pt"
    if not path.exists():
        raise CheckpointError(f"no checkpoint.pt in {out_dir}: is it a training run's output directory?")
    state = read_checkpoint(path)
    train = {**state["config"]["train"], "progress": False}
    export = state.get("export", {})
    trainer = Trainer(TrainConfig(**train), dataset, out_dir, metadata=export.get("metadata"),
                      action_bounds=ActionBounds.from_state(export, dataset.act_dim) if "action_bounds" in export else None)
    trainer.load_checkpoint(path)
    trainer.write_monitor()
    return trainer.monitor_report or {}
