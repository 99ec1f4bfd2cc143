"""Plain command-line tools (no ROS needed): `fdq-train`, `fdq-export` and `fdq-rank`."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import re
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import torch
import yaml

from fdq_core.algos import ALGORITHMS, algorithm_class
from fdq_core.algos.base import DYNAMICS_TARGETS, AlgoConfig
from fdq_core.atomic import atomic_write_text
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.data.dataset import Normalizer
from fdq_core.data.formats import read_dataset
from fdq_core.errors import FdqError, run_tool
from fdq_core.evaluators import EvaluatorError, find_evaluator
from fdq_core.metrics import feature_rank
from fdq_core.safe_yaml import load_yaml
from fdq_core.shutdown import exit_status, interrupt_on_signals, raise_interrupt
from fdq_core.training import (
    ACTOR_LR_SCHEDULES,
    EPISODE_FILTERS,
    CheckpointError,
    TrainConfig,
    Trainer,
    export_checkpoint,
    load_run,
)

# fdq-train's flags are TrainConfig's fields (fdq_core.config_cli); these add choices and keep the
# short spellings of earlier releases working.
TRAIN_CHOICES = {"algo": sorted(ALGORITHMS), "actor_lr_schedule": list(ACTOR_LR_SCHEDULES),
                 "episode_filter": [f for f in EPISODE_FILTERS if f], "fraction_order": ["random", "front"]}
TRAIN_ALIASES = {"total_steps": ["--steps"], "dataset_fraction": ["--fraction"], "num_threads": ["--threads"],
                 "episode_filter": ["--filter"]}


EXPONENT_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`key=value` pairs, values parsed as YAML (so 3e-4, true, [256, 256] work)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects key=value, got {item!r}")
        parsed = yaml.safe_load(value)
        if isinstance(parsed, str) and EXPONENT_NUMBER.fullmatch(parsed.strip()):
            parsed = float(parsed)  # PyYAML (YAML 1.1) reads 3e-4, without a dot, as a string
        out[key.strip()] = parsed
    return out


VARIANTS = ("joint_loss_weight", "freeze_trunk", "dynamics_target")  # the method's variants: AlgoConfig fields


def add_variant_arguments(parser: argparse.ArgumentParser, names: Sequence[str] = VARIANTS) -> None:
    """Flags for the method's variants (the joint loss, App. B; the frozen trunk, App. G; the dynamics
    target), derived from their AlgoConfig fields like every other setting."""
    skip = tuple(f.name for f in dataclasses.fields(AlgoConfig) if f.name not in names)
    add_config_arguments(parser, AlgoConfig, skip=skip, choices={"dynamics_target": list(DYNAMICS_TARGETS)})


def variant_overrides(args: argparse.Namespace, names: Sequence[str] = VARIANTS) -> dict[str, Any]:
    """The method's variant flags as algorithm settings: only those set to other than AlgoConfig's
    default, so that an algorithm's own settings (--set, a config file) are not overridden by a default."""
    defaults = {f.name: f.default for f in dataclasses.fields(AlgoConfig)}
    return {name: getattr(args, name) for name in names
            if hasattr(args, name) and getattr(args, name) != defaults[name]}


@dataclasses.dataclass
class EvalOptions:
    """fdq-train's evaluation during training (in-process; fdq_core.evaluators names the environments)."""

    # evaluation environment: none, pendulum, a locomotion task, a task spec with a sim (lift, can), or
    # dataset (the env the dataset records: a Minari dataset's env spec)
    eval: str = "none"
    eval_episodes: int = 10  # episodes per evaluation (the same seeded episodes every time)
    eval_seed: int = 1000  # seed of the evaluation episodes (never the training seed)
    eval_horizon: int = 0  # control steps per evaluation episode (0: the task spec's horizon, or the env's time limit)
    # processes the episodes of a sim task's evaluation are spread over (1: this process); each runs the
    # exported policy, and the numbers are those of one process
    eval_workers: int = 1
    # after training, film the final policy on this many of the evaluation's episodes (MP4s in the run's
    # videos/; a sim task, and a machine that renders offscreen: checked before training)
    video: int = 0


def make_evaluator(options: EvalOptions, config: TrainConfig, obs_dim: int, act_dim: int,
                   dataset_attrs: dict | None = None):
    """The evaluator `options` name, and the config with its metric as eval_metric unless one was
    given (a sim task's "best" is its success rate); (None, config) for --eval none. `dataset_attrs`:
    where `--eval dataset` finds the env the dataset records."""
    from fdq_core.envs.gym_tasks import dataset_evaluator

    found = dataset_evaluator(dict(dataset_attrs or {})) if options.eval == "dataset" else find_evaluator(options.eval)
    if found is None:
        return None, config
    if options.eval_seed == config.seed:
        raise EvaluatorError(f"--eval-seed {options.eval_seed} equals the training --seed: evaluate on other "
                             "episodes than the ones that seeded training (e.g. --eval-seed 1000)")
    if options.eval_workers < 1:
        raise EvaluatorError(f"--eval-workers {options.eval_workers}: use 1 (this process) or more")
    if options.video < 0:
        raise EvaluatorError(f"--video {options.video}: the number of episodes to film, >= 0")
    if options.video and found.film is None:
        raise EvaluatorError(f"--video: --eval {options.eval} cannot film; a sim task can (lift, can)")
    if options.video and found.film is not None:
        found.film(check=True)  # a machine that cannot render says so now, not after training
    extra = {"workers": options.eval_workers} if options.eval_workers > 1 else {}
    evaluator = found.make(episodes=options.eval_episodes, seed=options.eval_seed, horizon=options.eval_horizon,
                           obs_dim=obs_dim, act_dim=act_dim, **extra)
    if not config.eval_metric:
        config = dataclasses.replace(config, eval_metric=found.metric)
    return evaluator, config


class DiskFullError(FdqError, OSError):
    """Training stopped because the disk (or a file size limit) is full; the last checkpoint is whole."""


def disk_full(exc: OSError) -> str:
    """The one line for an OSError that says the disk (or a file size limit) is full, else ''. The
    checkpoint being written was a temp file, so the previous one is still whole."""
    import errno

    if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return ""
    where = f" writing {exc.filename}" if exc.filename else ""
    return (f"{os.strerror(exc.errno)}{where}: the last complete checkpoint is kept; free some space and run the "
            "same command again to resume")


def run_config_file(path: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(fdq-train settings, algorithm settings) of a run config file: a flat YAML mapping of fdq-train's
    settings (flag names with underscores; `algo_params`: a mapping of algorithm settings), or a run
    directory's own config.yaml (its `train` and `algo` sections and its dataset's path), so a file is
    the whole description of a run and a finished run's settings train another. ValueError if unusable."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ValueError(f"--config {path}: cannot read it ({exc.strerror or exc})") from None
    try:
        data = load_yaml(text, f"run config {path}")
    except yaml.YAMLError as exc:
        raise ValueError(f"run config {path}: not valid YAML ({str(exc).splitlines()[0]}) -> fix the syntax") from None
    if not isinstance(data, dict):
        raise ValueError(f"run config {path}: expected a mapping of settings, got {type(data).__name__}")
    if isinstance(data.get("train"), dict):  # a run directory's config.yaml
        settings = {k: v for k, v in data["train"].items() if k != "algo_params"}
        algo = dict(data.get("algo") or {})
        dataset = data.get("dataset") or {}
        if isinstance(dataset, dict) and dataset.get("path"):
            settings["dataset"] = dataset["path"]
        return settings, algo
    settings = dict(data)
    algo = settings.pop("algo_params", None) or {}
    if not isinstance(algo, dict):
        raise ValueError(f"run config {path}: algo_params must be a mapping of algorithm settings")
    return settings, algo


@contextlib.contextmanager
def settings_checked() -> Iterator[None]:
    """While a run's settings become its config, algorithm and networks, a TypeError is a setting of the
    wrong type (`--set hidden_sizes=abc`): bad input, reported as a ValueError. Later it is a bug and
    keeps its traceback."""
    try:
        yield
    except TypeError as exc:
        raise ValueError(str(exc)) from exc


def algorithm_settings(algo: str) -> str:
    """The settings of algorithm `algo` (its config class's fields: the `--set KEY=VALUE` names) with their
    defaults and meanings, as a Markdown table (what d3rlpy users look up in a config's signature)."""
    from fdq_core.config_cli import markdown_table

    cls = algorithm_class(algo).config_class
    return f"{algo} settings ({cls.__name__}; fdq-train --set KEY=VALUE):\n" + markdown_table(cls).replace(
        "| parameter |", "| setting |", 1)


def _config_flag(argv: Sequence[str] | None) -> str:
    """The --config value of a command line, read before the full parse (its file sets the defaults)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default="")
    return pre.parse_known_args(argv)[0].config


def train_main(argv: Sequence[str] | None = None) -> int:
    """Train (or resume) a run: forward-dynamics pretraining, then an offline-RL algorithm."""
    p = argparse.ArgumentParser(prog="fdq-train", description=train_main.__doc__)
    p.add_argument("--config", metavar="YAML",
                   help="the run's settings from a YAML file (fdq-train's settings by name, algo_params a mapping; "
                   "or a run directory's config.yaml); flags given as well override it")
    p.add_argument("--dataset", help="dataset: HDF5 (fdq/D4RL keys, or a robomimic file) or a Minari dataset (its folder, or its id)")
    p.add_argument("--spec", metavar="TASK|YAML",
                   help="robomimic file: the task spec to read its keys onto (default: the spec of the robosuite "
                   "env the file names, if one is known; 'none': keep robomimic's names, no spec)")
    p.add_argument("--reward-task", metavar="DOMAIN_TASK", default=None,
                   help="relabel the rewards for this DeepMind Control task from the stored simulator states, as "
                   "ExoRL does (e.g. walker_run): an ExoRL episode folder, or a DeepMind Control run's replay.hdf5; "
                   "default: the rewards in the files")
    p.add_argument("--out", help="run directory; an existing checkpoint there is resumed")
    add_config_arguments(p, TrainConfig, skip=("algo_params",), choices=TRAIN_CHOICES, aliases=TRAIN_ALIASES)
    add_config_arguments(p, EvalOptions)
    p.set_defaults(eval_metric="")  # empty: the evaluator's own metric (make_evaluator)
    p.set_defaults(pretrain_rate=None)  # not given: TrainConfig's, or 0 for an algorithm without a Q-network
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="algorithm setting (--list-settings shows them for --algo)")
    add_variant_arguments(p)
    p.add_argument("--list-settings", action="store_true",
                   help="print the settings of --algo (its --set KEY names) with their defaults and meanings, then exit")
    file_algo: dict[str, Any] = {}
    config_path = _config_flag(argv)
    if config_path:
        try:
            settings, file_algo = run_config_file(config_path)
        except ValueError as e:
            print(f"fdq-train: error: {e}", file=sys.stderr)
            return 2
        unknown = sorted(set(settings) - {a.dest for a in p._actions} - {"config", "set", "help"})
        if unknown:
            print(f"fdq-train: error: run config {config_path}: unknown setting(s) {', '.join(unknown)} -> use "
                  "fdq-train's flag names with underscores (fdq-train --help)", file=sys.stderr)
            return 2
        p.set_defaults(**settings)
    args = p.parse_args(argv)
    if args.list_settings:
        print(algorithm_settings(args.algo))
        return 0
    missing = [flag for flag, value in (("--dataset", args.dataset), ("--out", args.out)) if not value]
    if missing:
        p.error(f"the following arguments are required: {', '.join(missing)} (as flags or in --config)")
    stop = StopOnSignal("fdq-train", "saving a checkpoint and stopping")

    def body() -> int:
        with interrupt_on_signals(stop):
            dataset, spec_note = read_dataset(args.dataset, args.spec, reward_task=args.reward_task)
            if spec_note:
                print(f"fdq-train: {spec_note}", file=sys.stderr)
            if args.pretrain_rate is None:
                args.pretrain_rate = TrainConfig.pretrain_rate if algorithm_class(args.algo).uses_q_network else 0.0
            with settings_checked():
                config = config_from_args(TrainConfig, args, algo_params={
                    **file_algo, **parse_overrides(args.set), **variant_overrides(args)})
                evaluator, config = make_evaluator(config_from_args(EvalOptions, args), config,
                                                   dataset.obs_dim, dataset.act_dim, dataset.attrs)
                if not config.eval_metric:
                    config = dataclasses.replace(config, eval_metric=TrainConfig.eval_metric)
                trainer = stop.trainer = Trainer(config, dataset, args.out, evaluator=evaluator,
                                                 metadata={"dataset": str(args.dataset)})
            try:  # a damaged or foreign checkpoint, a busy run folder, a diverged run: FdqError, one line
                result = trainer.run()
            except OSError as e:
                if disk_full(e):
                    raise DiskFullError(disk_full(e)) from e
                raise
        # an interrupt raises only while loading: `stop` raises nothing once training runs
        if not result.finished:
            return stop.stopped(f"checkpoint at step {result.step} kept")
        if result.already_finished:
            print(f"fdq-train: {result.out_dir} finished at step {result.step} already: nothing trained or written "
                  "(its summary below); give another --out to train again", file=sys.stderr)
        print(json.dumps({"out": str(result.out_dir), "step": result.step, **result.final_metrics}, indent=2))
        _film_final(config_from_args(EvalOptions, args), result.policy_path, Path(result.out_dir))
        return 0

    return run_tool("fdq-train", body)


def _film_final(options: EvalOptions, policy: Path | None, out_dir: Path) -> None:
    """`--video N`: the final policy on the evaluation's first N episodes, into out_dir/videos."""
    if not options.video or policy is None:
        return
    found = find_evaluator(options.eval)
    assert found is not None and found.film is not None  # make_evaluator checked both
    for path in found.film(policy, out_dir / "videos", episodes=options.video, seed=options.eval_seed,
                           horizon=options.eval_horizon):
        print(f"fdq-train: video {path}", file=sys.stderr)


class StopOnSignal:
    """The shutdown rule (fdq_core.shutdown) for a training tool, with one difference: while a trainer
    runs, a signal asks it to stop (keeping a checkpoint) instead of raising, so a rerun of the same
    command resumes. Before there is a trainer nothing is written yet: stop at once."""

    def __init__(self, prog: str, action: str) -> None:
        self.prog, self.action = prog, action
        self.trainer: Any = None  # set once the trainer exists; anything with request_stop()
        self.received: list[int] = []

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signum)
        if self.trainer is None:
            raise_interrupt(signum, frame)
        print(f"\n{self.prog}: {signal.Signals(signum).name}: {self.action}", file=sys.stderr)
        self.trainer.request_stop()

    def stopped(self, kept: str) -> int:
        """Say that the run stopped and what it kept; the exit status of the signal."""
        signum = self.received[-1] if self.received else signal.SIGINT
        print(f"{self.prog}: interrupted ({signal.Signals(signum).name}); {kept}: run the same command again "
              "to resume", file=sys.stderr)
        return exit_status(signum)


def train_online_main(argv: Sequence[str] | None = None) -> int:
    """Train (or resume) an online SAC or TD3 run in a gymnasium or DeepMind Control task, vanilla or with
    forward-dynamics pretraining (App. A: Algorithm 2 on random-action data, Algorithm 3 on a dataset, the
    joint loss), or reward-free on an intrinsic reward (--intrinsic rnd|icm|smm|diayn|proto: ExoRL's exploration data)."""
    from fdq_core.algos.explorers import EXPLORERS
    from fdq_core.envs import online_tasks
    from fdq_core.online import ONLINE_ALGORITHMS, PRETRAIN_MODES, OnlineConfig, OnlineTrainer

    p = argparse.ArgumentParser(prog="fdq-train-online", description=train_online_main.__doc__)
    p.add_argument("--out", required=True, help="run directory; an existing checkpoint there is resumed")
    add_config_arguments(p, OnlineConfig, skip=("algo_params",),
                         choices={"algo": sorted(ONLINE_ALGORITHMS), "env": online_tasks.names(),
                                  "pretrain": list(PRETRAIN_MODES), "intrinsic": ["none", *EXPLORERS]},
                         aliases={"total_steps": ["--steps"], "num_threads": ["--threads"]})
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="algorithm setting")
    add_variant_arguments(p, ("joint_loss_weight",))
    args = p.parse_args(argv)
    stop = StopOnSignal("fdq-train-online", "stopping (the last checkpoint is kept)")

    def body() -> int:
        with interrupt_on_signals(stop):  # an interrupt raises only before the trainer exists
            with settings_checked():
                overrides = {**parse_overrides(args.set), **variant_overrides(args, ("joint_loss_weight",))}
                config = config_from_args(OnlineConfig, args, algo_params=overrides)
                trainer = stop.trainer = OnlineTrainer(config, args.out)
            result = trainer.run()
        if not result.finished:
            kept = f"checkpoint at step {result.step} kept" if (Path(args.out) / "checkpoint.pt").exists() \
                else "no checkpoint yet (the run starts over)"
            return stop.stopped(kept)
        print(json.dumps({"out": str(result.out_dir), "step": result.step, "best_eval": result.best_eval,
                          **result.final_metrics}, indent=2))
        return 0

    return run_tool("fdq-train-online", body)


def export_main(argv: Sequence[str] | None = None) -> int:
    """Export the policy of a run's checkpoint (the latest, or one kept with --keep-checkpoints),
    identical to what the run exports at that step: a torch.export .pt2, or the same program as an
    ONNX model (--format onnx) that the policy node serves on onnxruntime."""
    p = argparse.ArgumentParser(prog="fdq-export", description=export_main.__doc__)
    p.add_argument("run", metavar="RUN", help="training run directory")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--checkpoint", metavar="PATH", help="checkpoint file (default: RUN/checkpoint.pt); "
                       "a relative path not found as given is looked up in RUN")
    which.add_argument("--step", type=int, help="the checkpoint kept at this step (RUN/checkpoints/step_<N>.pt)")
    p.add_argument("--out", required=True, help="policy file to write (.pt2, or .onnx with --format onnx)")
    p.add_argument("--format", choices=("pt2", "onnx"), help="pt2: a torch.export program; onnx: an ONNX model of "
                   "the same program, normalisation, clipping and metadata inside (default: --out's suffix)")
    args = p.parse_args(argv)
    onnx_out = Path(args.out).suffix.lower() == ".onnx"  # what the export writes (fdq_core.export.is_onnx_path)
    if args.format and (args.format == "onnx") != onnx_out:
        p.error(f"--format {args.format} and --out {args.out}: name the file policy.{args.format}")
    run = Path(args.run)
    if args.step is not None:
        checkpoint = run / "checkpoints" / f"step_{args.step}.pt"
    elif args.checkpoint:
        checkpoint = Path(args.checkpoint)
        if not checkpoint.exists() and not checkpoint.is_absolute() and (run / checkpoint).exists():
            checkpoint = run / checkpoint
    else:
        checkpoint = run / "checkpoint.pt"
    def body() -> int:
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown); the policy is written atomically
            if not run.is_dir():
                raise CheckpointError(f"run directory {run} not found")
            if args.step is not None and not checkpoint.exists():
                kept = sorted(int(c.stem.split("_")[-1]) for c in (run / "checkpoints").glob("step_*.pt"))
                raise CheckpointError(f"{run} kept no checkpoint at step {args.step} (kept: {kept or 'none'}); "
                                      "train with --keep-checkpoints to keep one")
            path = export_checkpoint(checkpoint, args.out)
        print(json.dumps({"policy": str(path), "checkpoint": str(checkpoint)}))
        return 0

    return run_tool("fdq-export", body, expected=(OSError,))


def rank_table(dataset_path: str, run_dirs: Sequence[str], samples: int = 512, seed: int = 0) -> list[dict[str, Any]]:
    """Feature rank of each run's first critic over the same `samples` transitions (Table 1)."""
    dataset = read_dataset(dataset_path)[0]  # any dataset fdq-train reads (rewards play no part)
    index = np.random.default_rng(seed).choice(len(dataset), size=min(samples, len(dataset)), replace=False)
    rows = []
    for run in run_dirs:
        algo, normalizer, config = load_run(run)
        if not algo.uses_q_network:
            raise CheckpointError(f"{run} is a {algo.name} run: it trains no Q-network, so its trunk has no rank")
        if config["dataset"]["obs_dim"] != dataset.obs_dim or config["dataset"]["act_dim"] != dataset.act_dim:
            raise CheckpointError(f"{run} was trained on other observation/action sizes than {dataset_path}")
        rows.append({"run": str(run), "samples": len(index), **_rank_row(algo, normalizer, dataset, index, config)})
    return rows


def _rank_row(algo, normalizer: Normalizer, dataset, index, config) -> dict[str, Any]:
    obs = torch.as_tensor(normalizer(dataset.observations[index]))
    act = torch.as_tensor(dataset.actions[index])
    with torch.no_grad():
        ranks = feature_rank(algo.critic.features(obs, act)[0])
    train = config["train"]
    return {"algo": train["algo"], "pretrain_rate": train["pretrain_rate"], "step": config["step"], **ranks}


RANK_LEGEND = ("rank: numerical rank of the first critic's trunk features h(s, a) over {samples} dataset "
               "transitions (the paper's Table 1); srank: effective rank, the fewest singular values holding 99% of "
               "their sum; max: the largest possible rank, min(transitions, trunk width)")


def rank_main(argv: Sequence[str] | None = None) -> int:
    """Print the trunk-feature rank of runs (e.g. vanilla vs pretrained) on one dataset."""
    p = argparse.ArgumentParser(prog="fdq-rank", description=rank_main.__doc__)
    p.add_argument("--dataset", required=True, help="HDF5 dataset the features are computed on (the runs' own)")
    p.add_argument("--run", action="append", required=True, help="run directory (repeat)")
    p.add_argument("--samples", type=int, default=512,
                   help="dataset transitions in the feature matrix, drawn uniformly (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of that draw (default: %(default)s)")
    p.add_argument("--json", help="also write the table as JSON here")
    p.epilog = RANK_LEGEND.format(samples="--samples")
    args = p.parse_args(argv)
    if args.samples < 2:  # a rank over fewer than two feature rows says nothing (0 was a torch traceback)
        p.error(f"--samples must be at least 2, got {args.samples}")

    def body() -> int:
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown); --json is written atomically
            rows = rank_table(args.dataset, args.run, args.samples, args.seed)
            header = f"{'run':<40} {'algo':<8} {'pretrain':>8} {'step':>8} {'rank':>6} {'srank':>6} {'max':>5}"
            print(header)
            print("-" * len(header))
            for r in rows:
                print(f"{r['run'][-40:]:<40} {r['algo']:<8} {r['pretrain_rate']:>8} {r['step']:>8} "
                      f"{r['rank']:>6} {r['srank']:>6} {r['max_rank']:>5}")
            print(RANK_LEGEND.format(samples=rows[0]["samples"] if rows else args.samples))
            if args.json:
                atomic_write_text(args.json, json.dumps(rows, indent=2))
        return 0

    return run_tool("fdq-rank", body)


if __name__ == "__main__":
    sys.exit(train_main())
