"""The online comparison of App. A (Tables 3-5): SAC and TD3, vanilla vs Algorithm 2 (pretraining on the
random-action steps) vs Algorithm 3 (pretraining on a dataset, e.g. medium-replay) vs the joint loss,
per task and seed, at one environment-step budget; then the table and the learning curves.

    fdq-online-study run --envs halfcheetah,hopper --algos sac,td3 --variants vanilla,random,dataset \\
        --pretrain-datasets halfcheetah=DATA/halfcheetah-medium-replay.hdf5,hopper=DATA/hopper-medium-replay.hdf5 \\
        --seeds 0,1,2 --steps 100000 --out DATA/online
    fdq-online-study report --root DATA/online --out results/online

`run` is resumable (finished runs skipped, an interrupted one resumed from its last checkpoint) and
parallel (fdq_core.sweep: one process per core, or Ray). Every variant takes the same environment
steps and random-action steps; they differ only in the pretraining switch (fdq_core/online.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.atomic import atomic_write_text
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.envs.gym_tasks import find_task
from fdq_core.errors import FdqError, run_tool
from fdq_core.metrics import read_metrics
from fdq_core.online import OnlineConfig, OnlineTrainer
from fdq_core.shutdown import interrupt_on_signals
from fdq_core.sweep import BACKENDS, Cell, load_results, run_and_report

VARIANTS = ("vanilla", "random", "dataset", "joint")  # joint: the joint dynamics loss throughout (Table 5)


@dataclass
class OnlineStudyConfig:
    """The protocol of an online sweep (`fdq-online-study run`); the fields are its flags."""

    envs: str = "halfcheetah,hopper"  # comma-separated gymnasium tasks
    algos: str = "sac,td3"  # comma-separated online algorithms
    # comma-separated: vanilla, random (Alg. 2), dataset (Alg. 3), joint; empty: vanilla and random, and
    # dataset too when --pretrain-datasets names a dataset for every env
    variants: str = ""
    seeds: str = "0,1,2"  # comma-separated training seeds
    steps: int = 100_000  # environment steps of every run
    start_steps: int = 10_000  # uniformly random actions first (every variant; Alg. 2 pretrains on them)
    pretrain_steps: int = 10_000  # Alg. 3: dynamics steps on the task's pretraining dataset
    pretrain_datasets: str = ""  # Alg. 3: TASK=PATH pairs, comma-separated (e.g. medium-replay files)
    joint_loss_weight: float = 1.0  # the joint variant's weight of the dynamics loss in the critic loss
    eval_interval: int = 10_000  # environment steps between evaluations (the learning curve)
    eval_episodes: int = 10  # deterministic episodes per evaluation
    eval_seed: int = 1000  # evaluation seed (never a training seed)
    checkpoint_interval: int = 10_000  # steps between a run's checkpoints: the most a stopped sweep redoes
    workers: int = 0  # parallel runs (0: one per core)
    backend: str = field(default="local", metadata={"choices": BACKENDS})  # local processes or Ray
    address: str = ""  # Ray cluster address (backend ray); empty: a local Ray


def pretrain_datasets(text: str) -> dict[str, str]:
    out = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        task, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            raise FdqError(f"--pretrain-datasets wants TASK=PATH of existing files, got {item!r}")
        out[task] = path
    return out


def run_cell(cell: Cell, run_dir: Path, config: OnlineStudyConfig) -> dict[str, Any]:
    """Train one online run (resuming it if stopped) and summarise its evaluations."""
    started = time.perf_counter()
    variant = cell.variant
    params: dict[str, Any] = {"joint_loss_weight": config.joint_loss_weight} if variant == "joint" else {}
    extra: dict[str, Any] = {}
    if variant == "random":
        extra = {"pretrain": "random"}
    elif variant == "dataset":
        extra = {"pretrain": "dataset", "pretrain_steps": config.pretrain_steps,
                 "pretrain_dataset": pretrain_datasets(config.pretrain_datasets)[cell.condition]}
    online = OnlineConfig(algo=cell.algo, env=cell.condition, total_steps=config.steps, start_steps=config.start_steps,
                          seed=cell.seed, eval_interval=config.eval_interval, eval_episodes=config.eval_episodes,
                          eval_seed=config.eval_seed, checkpoint_interval=config.checkpoint_interval,
                          keep_policies=False, save_buffer=False, progress=False, algo_params=params, **extra)
    trainer = OnlineTrainer(online, run_dir / "train")
    result = trainer.run()
    steps, returns = read_metrics(run_dir / "train" / "metrics.csv").get("eval/return_mean", (np.array([]),) * 2)
    task = find_task(cell.condition)
    final = result.final_metrics.get("eval/return_mean")
    return {
        "task": task.name, "env_id": task.env_id, "wall_s": time.perf_counter() - started,
        "total_steps": config.steps, "start_steps": config.start_steps,
        "pretrain_steps": trainer.pretrain_done,  # Alg. 2: one per random step once the buffer holds a batch
        "pretrain_dataset": extra.get("pretrain_dataset"), "eval_episodes": config.eval_episodes,
        "final_return": final, "best_return": result.best_eval, "best_step": int(steps[np.argmax(returns)]) if len(returns) else None,
        "final_normalized": task.normalized_score(final) if final is not None else None,
        "best_normalized": task.normalized_score(result.best_eval) if result.best_eval is not None else None,
        "curve": {"step": steps.tolist(), "return": returns.tolist()},
    }


def aggregate(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and std over seeds per (task, algo, variant), and each variant minus vanilla paired by seed."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        groups[(r["cell"]["condition"], r["cell"]["algo"], r["cell"]["variant"])].append(r)
    rows = []
    for (task, algo, variant), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], VARIANTS.index(kv[0][2]))):
        final = np.array([r["final_return"] for r in rs], float)
        best = np.array([r["best_return"] for r in rs], float)
        vanilla = {r["cell"]["seed"]: r["final_return"] for r in groups.get((task, algo, "vanilla"), [])}
        diffs = [r["final_return"] - vanilla[r["cell"]["seed"]] for r in rs
                 if variant != "vanilla" and r["cell"]["seed"] in vanilla]
        # D4RL's normalised final score, where the task has reference returns (None for every run otherwise)
        known = all(r.get("final_normalized") is not None for r in rs)
        normalized = np.array([r["final_normalized"] for r in rs], float) if known else np.array([])
        rows.append({"task": task, "algo": algo, "variant": variant, "seeds": len(rs),
                     "final_mean": float(final.mean()), "final_std": float(final.std()),
                     "final_normalized_mean": float(normalized.mean()) if known else None,
                     "final_normalized_std": float(normalized.std()) if known else None,
                     "best_mean": float(best.mean()), "best_std": float(best.std()),
                     "diffs": diffs, "better": sum(d > 0 for d in diffs), "worse": sum(d < 0 for d in diffs),
                     "total_steps": rs[0]["total_steps"], "eval_episodes": rs[0]["eval_episodes"],
                     "wall_s_mean": float(np.mean([r["wall_s"] for r in rs]))})
    return rows


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    head = ["task", "algorithm", "variant", "steps", "seeds", "final return", "final normalised", "best return",
            "- vanilla per seed", "better / worse"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        pretrained = r["variant"] != "vanilla"
        paired = ", ".join(f"{d:+.0f}" for d in r["diffs"]) if pretrained else ""
        counts = f"{r['better']} / {r['worse']}" if pretrained else ""
        normalized = "-" if r.get("final_normalized_mean") is None else \
            f"{r['final_normalized_mean']:.1f} ± {r['final_normalized_std']:.1f}"
        lines.append(f"| {r['task']} | {r['algo']} | {r['variant']} | {r['total_steps']} | {r['seeds']} | "
                     f"{r['final_mean']:.0f} ± {r['final_std']:.0f} | {normalized} | "
                     f"{r['best_mean']:.0f} ± {r['best_std']:.0f} | {paired} | {counts} |")
    return "\n".join(lines)


def plot_curves(results: Sequence[dict[str, Any]], path: Path) -> Path:
    """Evaluation return against environment steps, mean ± std over seeds, per task and algorithm."""
    import matplotlib.pyplot as plt

    from fdq_core.plots import save_figure

    panels = sorted({(r["cell"]["condition"], r["cell"]["algo"]) for r in results})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.3), squeeze=False)
    for ax, (task, algo) in zip(axes[0], panels, strict=True):
        for variant in VARIANTS:
            rs = [r for r in results if (r["cell"]["condition"], r["cell"]["algo"], r["cell"]["variant"]) ==
                  (task, algo, variant)]
            if not rs:
                continue
            steps = rs[0]["curve"]["step"]
            curves = np.array([r["curve"]["return"] for r in rs if r["curve"]["step"] == steps])
            mean, std = curves.mean(0), curves.std(0)
            line = ax.plot(steps, mean, marker=".", label=f"{variant} ({len(curves)} seeds)")[0]
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=line.get_color())
        ax.set_title(f"{task}, {algo}")
        ax.set_xlabel("environment step")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def report(root: str | Path, out: str | Path) -> dict[str, Any]:
    results = [r for r in load_results(root) if r["cell"].get("variant")]
    if not results:
        raise FileNotFoundError(f"no finished online runs (result.json) under {root}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = aggregate(results)
    table = markdown_table(rows)
    atomic_write_text(out / "results.md", table + "\n")
    atomic_write_text(out / "results.json", json.dumps({"rows": rows, "runs": results}, indent=2))
    plot = plot_curves(results, out / "learning_curves.png")
    return {"rows": rows, "table": table, "plots": [str(plot)]}


def _list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def study_variants(given: str, envs: list[str], datasets: dict[str, str]) -> list[str]:
    """The variants asked for; by default vanilla and random, and dataset (Alg. 3) where every env has a
    pretraining dataset (so `fdq-online-study run --envs hopper` runs as printed, with no dataset)."""
    if given:
        return _list(given)
    return ["vanilla", "random", *(["dataset"] if datasets and not set(envs) - set(datasets) else [])]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fdq-online-study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) the sweep")
    add_config_arguments(r, OnlineStudyConfig)
    r.add_argument("--out", required=True, help="sweep directory (one folder per run; resumed)")
    g = sub.add_parser("report", help="tabulate and plot finished runs")
    g.add_argument("--root", required=True)
    g.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.command == "report":
        return run_tool("fdq-online-study", lambda: _report_command(args), f"no partial file in {args.out}")
    return run_tool("fdq-online-study", lambda: _run_command(args))


def _report_command(args: argparse.Namespace) -> int:
    with interrupt_on_signals():
        rep = report(args.root, args.out)
    print(rep["table"])
    return 0


def _run_command(args: argparse.Namespace) -> int:
    config = config_from_args(OnlineStudyConfig, args)
    envs = _list(config.envs)
    for env in envs:
        find_task(env)
    datasets = pretrain_datasets(config.pretrain_datasets)
    variants = study_variants(config.variants, envs, datasets)
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise FdqError(f"--variants: unknown {unknown}; use some of {list(VARIANTS)}")
    if "dataset" in variants and set(envs) - set(datasets):
        raise FdqError(f"--variants dataset needs --pretrain-datasets for {sorted(set(envs) - set(datasets))}")
    algos = _list(config.algos)
    for algo in algos:  # each setting checked once, before any run
        for env in envs:
            OnlineConfig(algo=algo, env=env, total_steps=config.steps, start_steps=config.start_steps,
                         eval_seed=config.eval_seed)
    cells = [Cell(algo, 0.0, 1.0, int(seed), env, variant) for seed in _list(config.seeds) for env in envs
             for algo in algos for variant in variants]

    def show(result: dict[str, Any]) -> None:
        print(f"done {Cell(**result['cell']).key}: final {result['final_return']:.1f}, best {result['best_return']:.1f}",
              flush=True)

    return run_and_report("fdq-online-study", cells, run_cell, args.out, report, show, workers=config.workers,
                          backend=config.backend, address=config.address or None, config=config)


if __name__ == "__main__":
    sys.exit(main())
