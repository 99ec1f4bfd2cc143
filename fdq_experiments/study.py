"""The data-efficiency study: algorithms x pretraining x dataset fraction x seeds, each run trained
on the same step budget and scored in closed loop, then tabulated and plotted like the paper (Table 2,
Fig. 3, Fig. 5, Fig. 6). The score is the task's: success rate for a sim task (lift, can), D4RL's
normalised score for a gymnasium locomotion task (halfcheetah, hopper, walker2d; its return where the
task has no reference returns).

    fdq-study run --dataset sparse=data/lift.hdf5 --task lift --algos td3_bc,iql \
        --rates 0,0.1 --fractions 0.1,0.3,1 --seeds 0,1,2 --steps 100000 --eval-episodes 50 --out results/study
    fdq-study report --root results/study --out results/study/report

`run` is resumable (finished runs are skipped; an interrupted one resumes from its checkpoint) and
parallel (one process per core, or `--backend ray [--address ...]`). During training, evaluation
runs the simulator in-process (the same observation assembly and seeding as the sim arm node,
without topics) for speed; the best and the final evaluation are both reported.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.algos import algorithm_class, make_algo_config
from fdq_core.cli import parse_overrides
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.data import minari
from fdq_core.data.dataset import DatasetError, fraction_size
from fdq_core.data.formats import read_dataset
from fdq_core.errors import FdqError, run_tool
from fdq_core.inference import LoadedPolicy
from fdq_core.metrics import read_metrics
from fdq_core.shutdown import interrupt_on_signals
from fdq_core.sweep import BACKENDS, Cell, load_results, run_and_report
from fdq_core.training import FRACTION_FIX, TrainConfig, Trainer, batch_shortfall
from fdq_experiments.study_report import report
from fdq_experiments.study_scores import (
    EVAL_KEYS,
    best_score,
    score_metric,
)
from fdq_ros.sim.rollout import make_sim_evaluator


def make_evaluator(task: str, episodes: int, seed: int, first_episode: int = 0, workers: int = 1,
                   horizon: int = 0) -> Any:
    """The closed-loop evaluator of `task`: the sim arm in-process, or a gymnasium or DeepMind Control
    task in this process."""
    from fdq_core.envs import dmc, gym_tasks

    if task in gym_tasks.TASKS:
        return lambda policy_fn: gym_tasks.evaluate(task, policy_fn, episodes=episodes, seed=seed + first_episode)
    if task in dmc.EVALUATORS:
        return lambda policy_fn: dmc.evaluate(task, policy_fn, episodes=episodes, seed=seed + first_episode)
    return make_sim_evaluator(task, episodes=episodes, seed=seed, first_episode=first_episode, workers=workers,
                              horizon=horizon)




def condition_dataset(path: str, config: StudyConfig) -> Any:
    """A condition's dataset as fdq-train reads it: fdq/D4RL/robomimic HDF5, a Minari dataset, an ExoRL
    folder (its rewards relabelled for config.reward_task where one is set)."""
    return read_dataset(path, reward_task=config.reward_task or None)[0]


class StudyError(FdqError, ValueError):
    """A study that cannot run as asked (a missing dataset, a setting that does not apply to its task)."""

@dataclass
class StudyConfig:
    """The protocol of a sweep (`fdq-study run`); the fields are its flags (fdq_core.config_cli)."""

    # the closed-loop evaluations' task: a task spec (name or YAML path) with a sim, a gymnasium
    # locomotion task (halfcheetah, hopper, walker2d) or a DeepMind Control task of ExoRL's (walker_walk)
    task: str = "lift"
    algos: str = "td3_bc,iql"  # comma-separated algorithms
    rates: str = "0,0.1"  # comma-separated pretraining rates (0: vanilla)
    fractions: str = "0.1,0.3,1"  # comma-separated dataset fractions
    # which share a fraction keeps: random (a uniform draw by seed) or front (the first transitions in the
    # dataset's order: ExoRL's protocol)
    fraction_order: str = field(default="random", metadata={"choices": ("random", "front")})
    # rows dropped from each dataset's front before its fraction is taken (an exploration run's random
    # seed steps: scripts/exorl_study.sh drops its runs' 4,000)
    dataset_skip: int = 0
    # relabel the rewards for this DeepMind Control task from the stored simulator states (ExoRL episode
    # folders, a DeepMind Control run's replay.hdf5), e.g. point_mass_maze_reach_bottom_right; "": as stored
    reward_task: str = ""
    seeds: str = "0,1,2"  # comma-separated training seeds
    steps: int = 100_000  # gradient-step budget of every run
    batch_size: int = 256  # transitions per gradient step of every run
    eval_episodes: int = 50  # closed-loop episodes per evaluation
    eval_interval: int = 10_000  # steps between evaluations (the learning curve)
    checkpoint_interval: int = 2000  # steps between a run's checkpoints: the most a stopped sweep loses of a run
    eval_seed: int = 1000  # evaluation seed (never a training seed)
    eval_horizon: int = 0  # control steps per sim episode (0: the task spec's horizon); sim tasks only
    # episodes of each evaluation that picks the best policy (0: every evaluation has eval_episodes);
    # they come after the final evaluation's episodes, and the policy they pick is evaluated again on
    # those, so the best is reported on the same episodes as the final and not on those that chose it
    screen_episodes: int = 0
    # processes each evaluation's episodes are spread over (1: the run's own); for cores the runs leave
    # idle (fewer runs left than workers, a machine with more cores than runs): same numbers either way
    eval_workers: int = 1
    workers: int = 0  # parallel runs (0: one per core)
    backend: str = field(default="local", metadata={"choices": BACKENDS})  # where runs execute: local processes or Ray
    address: str = ""  # Ray cluster address (backend ray); empty: a local Ray


# The settings that change what a finished run measured: a rerun into the same --out must match them.
PROTOCOL = ("task", "steps", "batch_size", "eval_episodes", "eval_interval", "eval_seed", "eval_horizon",
            "screen_episodes", "fraction_order", "dataset_skip", "reward_task")


def protocol(config: StudyConfig, algo_params: dict[str, Any]) -> dict[str, Any]:
    """What each result.json records of how it was made (PROTOCOL and --set)."""
    return {**{name: getattr(config, name) for name in PROTOCOL}, "algo_params": dict(algo_params)}


def protocol_mismatch(root: str | Path, current: dict[str, Any], datasets: dict[str, str]) -> str:
    """Why the finished runs under `root` cannot join this command's ('' if they can): a condition's
    dataset, or a setting of PROTOCOL or --set, that differs. A rerun skips finished runs, so a changed --steps would otherwise
    report the old runs as the new protocol's. Results written before runs recorded it are not checked."""
    for result in load_results(root):
        condition = result["cell"]["condition"]
        path = Path(datasets.get(condition, ""))
        if condition in datasets and path.exists() and result["dataset"] != str(path.resolve()):  # a file, not a Minari id
            return (f"{root} holds runs of --dataset {condition}={result['dataset']}, this command gives "
                    f"{datasets[condition]}: rerun with the same file, or give another --out")
        made = result.get("protocol")
        if made is None:
            continue
        for key in current:
            if key in made and made[key] != current[key]:  # a setting added later is not in earlier results
                flag = "--set" if key == "algo_params" else "--" + key.replace("_", "-")
                return (f"{root} holds runs made with {flag} {made[key]!r}, this command has {current[key]!r}: "
                        f"rerun with the same settings, or give another --out")
    return ""


def run_cell(cell: Cell, run_dir: Path, datasets: dict[str, str], config: StudyConfig,
             algo_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train one cell (resuming if its run directory holds a checkpoint) and summarise its evaluations;
    `algo_params`: the algorithm settings every run of the study overrides (--set)."""
    task, steps, eval_episodes = config.task, config.steps, config.eval_episodes
    eval_interval, eval_seed = config.eval_interval, config.eval_seed

    screen_episodes = config.screen_episodes if eval_interval and eval_interval < steps else 0

    started = time.perf_counter()
    dataset = condition_dataset(datasets[cell.condition], config)
    workers = config.eval_workers
    score = score_metric(task)
    full = make_evaluator(task, episodes=eval_episodes, seed=eval_seed, workers=workers, horizon=config.eval_horizon)
    evaluator, metric = full, score
    if screen_episodes:
        screen = make_evaluator(task, episodes=screen_episodes, seed=eval_seed, first_episode=eval_episodes,
                                workers=workers, horizon=config.eval_horizon)

        def evaluator(policy_fn: Any) -> dict[str, float]:
            """The screening episodes every time; at the last step the full set too (the final)."""
            out = {k.replace("eval/", "screen/", 1): v for k, v in screen(policy_fn).items()}
            return {**out, **full(policy_fn)} if trainer.step >= steps else out

        metric = score.replace("eval/", "screen/", 1)
    train_config = TrainConfig(
        algo=cell.algo, total_steps=steps, pretrain_rate=cell.pretrain_rate, seed=cell.seed, batch_size=config.batch_size,
        dataset_fraction=cell.fraction, fraction_order=config.fraction_order, dataset_skip=config.dataset_skip,
        eval_interval=eval_interval,
        eval_metric=metric,
        log_interval=min(1000, eval_interval or 1000), checkpoint_interval=config.checkpoint_interval,
        progress=False, num_threads=1, algo_params=dict(algo_params or {}),
    )
    trainer = Trainer(train_config, dataset, run_dir / "train", evaluator=evaluator)
    result = trainer.run()
    series = read_metrics(run_dir / "train" / "metrics.csv")
    steps_s, success = series.get(metric, (np.array([]), np.array([])))
    final = {k: result.final_metrics.get(k) for k in EVAL_KEYS}
    best: float | None = float(success.max()) if len(success) else None
    picked = {}
    if screen_episodes:  # the screened best, scored on the final's episodes
        best_step = trainer.best_eval_step
        if best_step is None or best_step >= steps:
            best = final[score]
        else:
            # the torch backend: what the workers and the trainer's own policy compute, bit for bit
            best = full(LoadedPolicy(run_dir / "train" / "policy_best.pt2", backend="torch"))[score]
        picked = {"best_step": best_step, "screen_episodes": screen_episodes}
    return {
        "task": task,
        "score": score,  # the metric of "final", "best_score" and the curve
        "dataset": str(Path(datasets[cell.condition]).resolve()),
        "wall_s": time.perf_counter() - started,  # this call only (a resumed run counts its last part)
        "transitions": len(trainer.dataset),
        "pretrain_steps": train_config.pretrain_steps,
        "total_steps": steps,
        "eval_episodes": eval_episodes,
        "protocol": protocol(config, train_config.algo_params),  # its algo_params: --set
        "final": final,
        "best_score": best,
        **picked,
        "curve": {"step": steps_s.tolist(), "score": success.tolist()},
    }


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def _protocol_refusal(datasets: dict[str, str], config: StudyConfig) -> str:
    """Why the sweep cannot run as asked ('' if it can): an unreadable dataset, a fraction outside (0, 1]
    or one that leaves less than one batch. Checked before any run starts, so it is one line, not a
    traceback from a worker."""
    for condition, path in datasets.items():
        try:
            n = len(condition_dataset(path, config).without_front(config.dataset_skip))
        except DatasetError as e:
            return f"{condition}={path}: {e}"
        for fraction in _floats(config.fractions):
            if not 0.0 < fraction <= 1.0:
                return f"--fractions: {fraction:g} is not in (0, 1]"
            shortfall = batch_shortfall(n, n, fraction_size(n, fraction), fraction, config.batch_size)
            if shortfall and fraction < 1.0:
                return f"{condition}={path}: {shortfall}{FRACTION_FIX}"
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fdq-study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) the sweep")
    r.add_argument("--dataset", action="append", required=True, metavar="CONDITION=PATH",
                   help="an HDF5 dataset per reward condition, e.g. sparse=data/lift.hdf5 (repeat)")
    add_config_arguments(r, StudyConfig)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="an algorithm setting for every run, as fdq-train's --set, e.g. cql_alpha=0.01 (repeat)")
    r.add_argument("--out", required=True, help="sweep directory (one folder per run; resumed)")
    g = sub.add_parser("report", help="tabulate and plot finished runs")
    g.add_argument("--root", required=True)
    g.add_argument("--out", required=True)
    g.add_argument("--include", action="append", default=[], metavar="RESULTS_JSON",
                   help="also an earlier report's runs (its results.json), e.g. to add algorithms to a study")
    args = p.parse_args(argv)
    if args.command == "report":
        return run_tool("fdq-study", lambda: _report_command(args), f"no partial file in {args.out}")
    return run_tool("fdq-study", lambda: _run_command(args))


def _report_command(args: argparse.Namespace) -> int:
    with interrupt_on_signals():  # its files are written atomically
        rep = report(args.root, args.out, args.include)
    print(rep["table"])
    print("plots: " + ", ".join(rep["plots"]))
    return 0


def _run_command(args: argparse.Namespace) -> int:
    datasets = {}
    for item in args.dataset:
        condition, sep, path = item.partition("=")
        if not sep or not (Path(path).exists() or minari.is_minari(path)):
            raise StudyError(f"--dataset wants CONDITION=PATH of an existing file or folder (or a Minari dataset "
                             f"id), got {item!r}")
        datasets[condition] = path
    config = config_from_args(StudyConfig, args)
    from fdq_core.envs import dmc, gym_tasks

    in_process = set(gym_tasks.TASKS) | set(dmc.EVALUATORS)  # the tasks evaluated in each run's own process
    if config.task in in_process and config.eval_horizon:
        raise StudyError(f"--eval-horizon {config.eval_horizon}: {config.task}'s episodes have the environment's "
                         "own length; it applies to sim tasks (lift, can)")
    if config.task in in_process and config.eval_workers != 1:
        raise StudyError(f"--eval-workers {config.eval_workers}: {config.task} evaluates in each run's own process; "
                         "leave --eval-workers at 1 and use --workers for parallel runs")
    # Seed-major: a sweep stopped part-way has whole replicates of the protocol, not some cells x all seeds.
    # An algorithm without a Q-network (bc, filtered_bc: the baselines) runs at rate 0 only.
    try:
        algos = {a: algorithm_class(a) for a in config.algos.split(",")}
    except ValueError as e:
        raise StudyError(f"--algos: {e}") from None
    algo_params = parse_overrides(args.set)
    for name in algos:
        try:
            make_algo_config(name, algo_params)
        except ValueError as e:
            raise StudyError(f"--set: {e}") from None
    with interrupt_on_signals():  # reading a dataset can take a while: the shutdown rule holds here too
        refusal = _protocol_refusal(datasets, config)
    refusal = refusal or protocol_mismatch(args.out, protocol(config, algo_params), datasets)
    if refusal:
        raise StudyError(refusal)
    cells = [
        Cell(algo, rate, fraction, seed, condition)
        for seed in (int(s) for s in config.seeds.split(",")) for condition in datasets
        for algo, cls in algos.items() for rate in _floats(config.rates) for fraction in _floats(config.fractions)
        if cls.uses_q_network or rate == 0
    ]

    def show(result: dict[str, Any]) -> None:
        c = result["cell"]
        print(f"done {Cell(**c).key}: best {best_score(result)}, final {result['final']}", flush=True)

    return run_and_report("fdq-study", cells, run_cell, args.out, report, show, workers=config.workers,
                          backend=config.backend, address=config.address or None, datasets=datasets, config=config,
                          algo_params=algo_params)


if __name__ == "__main__":
    sys.exit(main())
