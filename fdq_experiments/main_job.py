"""The main job: the paper's claim on the default bag, in one command.

bags/lift_mg_{a,b} -> converter -> dataset -> two training runs from the same data, seed and budget,
side by side (one process each): vanilla (no pretraining) and forward-dynamics pretrained -> each
exported policy drives the sim arm through the policy node over ROS topics on the same seeded
episodes -> a two-row table (success with a 95% Wilson interval, return, episode length, wall
times), runs/main/main_job.json and one comparison figure (success vs gradient step, the
pretraining phase shaded, the final over-topics success marked).

    make main                                   # what the README runs
    python -m fdq_experiments.main_job --seed 1 --out runs/main_seed1
    python -m fdq_experiments.main_job --algo td3_bc --steps 40000 --out runs/main_td3bc

Each run resumes from its checkpoint when the job is run again with the same settings.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import queue
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py

from fdq_core.algos import ALGORITHMS, algorithm_class, make_algo_config
from fdq_core.atomic import atomic_write_text
from fdq_core.cli import parse_overrides
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.data.hdf5 import read_hdf5
from fdq_core.errors import run_tool
from fdq_core.metrics import read_metrics, wilson_interval
from fdq_core.plots import save_figure
from fdq_core.progress import LINE_INTERVAL_S, is_terminal
from fdq_core.training import TrainConfig, Trainer
from fdq_ros.convert.converter import convert_bags
from fdq_ros.nodes.runtime import interrupt_on_signals
from fdq_ros.sim.rollout import make_sim_evaluator
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec, with_reward_signal
from fdq_ros.tools.evaluate import EvalConfig, evaluate_policy

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAGS = [str(REPO_ROOT / "bags" / "lift_mg_a"), str(REPO_ROOT / "bags" / "lift_mg_b")]
REWARDS = ("spec", "shaped")
RUN_NAMES = ("vanilla", "pretrained")
# Settings the main job uses over an algorithm's defaults, chosen by measurement (README, "What it
# reaches"): with the sparse 0/1 reward IQL's advantages are small, and temperature 3 weights the noisy
# behaviour's actions almost uniformly; 10 makes the advantage-weighted actor prefer the good ones.
RECIPES: dict[str, dict[str, Any]] = {"iql": {"temperature": 10.0}}


@dataclass
class MainConfig:
    """The main job's settings; each is a flag of `fdq-main` (`pretrain_rate` -> `--pretrain-rate`)."""

    bags: list[str] = field(default_factory=lambda: list(DEFAULT_BAGS), metadata={
        "help": "rosbag2 directories (or .mcap files) to convert; default: the bags in bags/"})
    task: str = field(default="lift", metadata={"help": "task spec name or YAML path"})
    reward: str = field(default="spec", metadata={
        "choices": REWARDS, "help": "spec: the spec's reward (sparse success for Lift, as robomimic); "
                                    "shaped: the simulator's dense reward"})
    algo: str = field(default="iql", metadata={"choices": sorted(ALGORITHMS), "help": "offline-RL algorithm"})
    algo_settings: list[str] = field(default_factory=list, metadata={
        "flag": "--set", "help": "algorithm settings KEY=VALUE (see fdq-train --set), applied over the main "
                                "job's recipe for the algorithm (IQL: temperature=10)"})
    pretrain_rate: float = field(default=0.1, metadata={
        "help": "share of the budget the pretrained run spends on forward-dynamics pretraining (the paper's 10%%)"})
    steps: int = field(default=20_000, metadata={"help": "gradient steps per run, pretraining included"})
    actor_lr_schedule: str = field(default="cosine", metadata={
        "choices": ["constant", "cosine"], "help": "actor learning rate over the RL phase (fdq_core.training)"})

    seed: int = field(default=0, metadata={"help": "training seed of both runs (weights, batches)"})
    episodes: int = field(default=50, metadata={"help": "closed-loop evaluation episodes over topics, per run"})
    eval_seed: int = field(default=1000, metadata={
        "help": "evaluation seed (never a training seed): both runs see the same episodes"})
    curve_points: int = field(default=4, metadata={
        "help": "learning-curve points: in-process evaluations every steps/N during training, the last "
                "one being the final evaluation over topics; 0: none"})
    curve_episodes: int = field(default=10, metadata={"help": "episodes per learning-curve evaluation"})
    horizon: int = field(default=0, metadata={"help": "evaluation episode length (0: the spec's horizon)"})
    domain_id: int = field(default=-1, metadata={
        "help": "ROS domain of the first run's evaluation, the second takes the next one "
                "(-1: ROS_DOMAIN_ID, else 0)"})
    out: str = field(default="runs/main", metadata={"help": "output directory (an unfinished run is resumed)"})
    progress: bool = field(default=True, metadata={
        "help": "show progress (bars on a terminal, a line every few seconds otherwise)"})

    def __post_init__(self) -> None:
        for name in ("steps", "episodes", "curve_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.curve_points < 0 or self.horizon < 0:
            raise ValueError("--curve-points and --horizon must be >= 0")
        if not 0.0 < self.pretrain_rate < 1.0:
            raise ValueError(f"--pretrain-rate must be in (0, 1) (the vanilla run has 0), got {self.pretrain_rate}")
        for item in self.algo_settings:
            if "=" not in item or item.startswith("="):
                raise ValueError(f"--set expects KEY=VALUE, got {item!r}")

        make_algo_config(self.algo, self.algo_params())  # an unknown setting fails here, not in a run
        if not algorithm_class(self.algo).uses_q_network:
            raise ValueError(f"--algo {self.algo} trains no Q-network: the main job compares vanilla with "
                             "pretrained, which needs one (train baselines with fdq-train or fdq-study)")

    def first_domain(self) -> int:
        return self.domain_id if self.domain_id >= 0 else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)

    def algo_params(self) -> dict[str, Any]:
        return {**RECIPES.get(self.algo, {}), **parse_overrides(self.algo_settings)}

    def pretrain_rate_of(self, run: str) -> float:
        return 0.0 if run == "vanilla" else self.pretrain_rate


# --------------------------------------------------------------------------------------------
# One run (in its own process): train with learning-curve evaluations, then evaluate over topics
# --------------------------------------------------------------------------------------------


def _run_one(config: MainConfig, run: str, index: int, dataset_path: str, events: Any) -> None:
    """Child process body: reports ("progress" | "done" | "error", run, payload) on `events`."""
    import torch

    torch.set_num_threads(1)  # one process per core
    # The parent stops a run with SIGTERM (Process.terminate): cleanly too, its temp files removed.
    try:
        with interrupt_on_signals():
            events.put(("done", run, train_and_evaluate(config, run, index, dataset_path, events)))
    except KeyboardInterrupt:
        events.put(("error", run, "interrupted"))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which prints it and fails
        events.put(("error", run, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}"))
        raise SystemExit(1) from None


def train_and_evaluate(config: MainConfig, run: str, index: int, dataset_path: str, events: Any = None) -> dict:
    """Train one of the two runs and evaluate its final policy over topics; the run's row."""

    def report(kind: str, done: int, total: int, **extra: Any) -> None:
        if events is not None:
            events.put(("progress", run, {"stage": kind, "done": done, "total": total, **extra}))

    spec = load_task_spec(config.task)
    if config.reward == "shaped":
        spec = with_reward_signal(spec, "shaped_reward")
    dataset = read_hdf5(dataset_path)
    run_dir = Path(config.out) / run
    interval = max(1, config.steps // config.curve_points) if config.curve_points else 0
    train_config = TrainConfig(
        algo=config.algo, total_steps=config.steps, pretrain_rate=config.pretrain_rate_of(run), seed=config.seed,
        eval_interval=interval, eval_metric="eval/success_rate", log_interval=min(500, config.steps),
        checkpoint_interval=max(1000, config.steps // 4), progress=False, num_threads=1,
        actor_lr_schedule=config.actor_lr_schedule, algo_params=config.algo_params(),
        eval_at_end=False,  # the final policy is measured over topics below
    )
    evaluator = (make_sim_evaluator(spec, episodes=config.curve_episodes, seed=config.eval_seed,
                                    horizon=config.horizon) if interval else None)
    trainer = Trainer(
        train_config, dataset, run_dir / "train", evaluator=evaluator,
        action_bounds=(spec.command.low, spec.command.high),
        metadata={"task": spec.name, "task_spec": spec.to_yaml(), "task_spec_fingerprint": spec.fingerprint(),
                  "dataset": str(dataset_path), "reward": config.reward, "main_job_run": run},
        on_progress=lambda row: report("train", int(row["step"]), config.steps, phase=row["phase"]),
    )
    t0 = time.perf_counter()
    result = trainer.run()
    train_s = time.perf_counter() - t0
    if not result.finished:
        raise RuntimeError(f"training stopped at step {result.step}; run the job again to resume")

    report("evaluate", 0, config.episodes)
    t0 = time.perf_counter()
    info = evaluate_policy(
        EvalConfig(policy=str(result.policy_path), episodes=config.episodes, seed=config.eval_seed,
                   out=str(run_dir / "eval"), horizon=config.horizon, quiet=True),
        spec, domain_id=config.first_domain() + index,
        on_episode=lambda done, ok: report("evaluate", done, config.episodes, successes=ok),
    )
    evaluate_s = time.perf_counter() - t0
    agg = info["aggregated"]
    lo, hi = wilson_interval(int(agg["successes"]), int(agg["episodes"]))
    steps, success = read_metrics(run_dir / "train" / "metrics.csv").get("eval/success_rate", ([], []))
    curve: dict[str, list[Any]] = {"step": [int(s) for s in steps], "success_rate": [float(v) for v in success]}
    return {
        "run": run, "algo": config.algo, "pretrain_rate": train_config.pretrain_rate,
        "pretrain_steps": train_config.pretrain_steps, "total_steps": config.steps, "seed": config.seed,
        "transitions": len(trainer.dataset),
        "episodes": int(agg["episodes"]), "successes": int(agg["successes"]),
        "success_rate": float(agg["success_rate"]), "success_ci95": [lo, hi],
        "return_mean": float(agg["return_mean"]), "return_std": float(agg["return_std"]),
        "length_mean": float(agg["length_mean"]), "length_std": float(agg["length_std"]),
        "train_s": train_s, "evaluate_s": evaluate_s,
        "curve": curve, "curve_episodes": config.curve_episodes if interval else 0,
        "best_curve_success_rate": max(curve["success_rate"]) if curve["success_rate"] else None,
        "policy": str(result.policy_path), "eval_info": str(run_dir / "eval" / "eval_info.json"),
    }


# --------------------------------------------------------------------------------------------
# The parent: convert, start both runs, show their progress, tabulate
# --------------------------------------------------------------------------------------------


class RunDisplay:
    """Progress of the runs: one tqdm bar each on a terminal, else one line per run every few seconds."""

    def __init__(self, runs: Sequence[str], enabled: bool) -> None:
        self.enabled = enabled
        self.tty = enabled and is_terminal(sys.stderr)
        self.bars: dict[str, Any] = {}
        self.stage: dict[str, str] = {}
        self.runs = list(runs)
        self._last_line = 0.0
        self.latest: dict[str, dict[str, Any]] = {}

    def update(self, run: str, event: dict[str, Any]) -> None:
        if not self.enabled:
            return
        self.latest[run] = event
        if self.tty:
            from tqdm import tqdm

            if self.stage.get(run) != event["stage"]:
                if run in self.bars:
                    self.bars[run].close()
                unit = "step" if event["stage"] == "train" else "ep"
                self.bars[run] = tqdm(total=event["total"], desc=f"{run:>10} {event['stage']}", unit=unit,
                                      position=self.runs.index(run), leave=True, file=sys.stderr)
                self.stage[run] = event["stage"]
            bar = self.bars[run]
            bar.update(event["done"] - bar.n)
            if "successes" in event:
                bar.set_postfix(success=f"{event['successes']}/{event['done']}")
            return
        now = time.monotonic()
        if now - self._last_line >= LINE_INTERVAL_S or event["done"] == event["total"]:
            self._last_line = now
            parts = []
            for r in self.runs:
                e = self.latest.get(r)
                if e is None:
                    parts.append(f"{r}: starting")
                    continue
                ok = f", {e['successes']} successes" if "successes" in e else ""
                parts.append(f"{r}: {e['stage']} {e['done']}/{e['total']}{ok}")
            print("fdq-main | " + " | ".join(parts), file=sys.stderr, flush=True)

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()
        self.bars.clear()


def run_both(config: MainConfig, dataset_path: Path, target: Callable[..., None] | None = None,
             prefix: str = "fdq") -> tuple[dict[str, dict], dict[str, str]]:
    """Both runs at once, one process each; (rows by run, errors by run). `target(config, run, index,
    dataset, events)` is each child's body (default: this job's `_run_one`; the cell job passes its own)."""
    ctx = multiprocessing.get_context("spawn")
    events = ctx.Queue()
    body = target if target is not None else _run_one
    procs = {run: ctx.Process(target=body, args=(config, run, i, str(dataset_path), events), name=f"{prefix}-{run}")
             for i, run in enumerate(RUN_NAMES)}
    display = RunDisplay(RUN_NAMES, config.progress)
    rows: dict[str, dict] = {}
    errors: dict[str, str] = {}
    try:
        for p in procs.values():
            p.start()
        while len(rows) + len(errors) < len(procs):
            try:
                kind, run, payload = events.get(timeout=1.0)
            except queue.Empty:
                for run, p in procs.items():  # a child that died without a word (killed, out of memory)
                    if not p.is_alive() and run not in rows and run not in errors:
                        try:  # its last words may still be in the queue
                            kind, r, payload = events.get(timeout=2.0)
                        except queue.Empty:
                            errors[run] = f"the process exited with code {p.exitcode} without a result"
                            continue
                        _take(kind, r, payload, rows, errors, display)
                continue
            _take(kind, run, payload, rows, errors, display)
    finally:
        display.close()
        for p in procs.values():
            if p.is_alive():
                p.terminate()
            p.join(timeout=30)
    return rows, errors


def _take(kind: str, run: str, payload: Any, rows: dict, errors: dict, display: RunDisplay) -> None:
    if kind == "progress":
        display.update(run, payload)
    elif kind == "done":
        rows[run] = payload
    else:
        errors[run] = str(payload)


def format_table(rows: dict[str, dict]) -> str:
    """The two-row table the job prints (markdown, so it pastes into a README)."""
    head = ("| run | pretraining | success % [95% CI] | best of training (in-process) | return | "
            "episode length | train s | evaluate s |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for run in RUN_NAMES:
        r = rows.get(run)
        if r is None:
            lines.append(f"| {run} | failed (see above) | | | | | | |")
            continue
        lo, hi = r["success_ci95"]
        pre = f"{r['pretrain_steps']} steps ({100 * r['pretrain_rate']:g}%)" if r["pretrain_steps"] else "none"
        best = (f"{100 * r['best_curve_success_rate']:.0f}% ({r['curve_episodes']} eps)"
                if r["best_curve_success_rate"] is not None else "-")
        lines.append(
            f"| {run} | {pre} | {100 * r['success_rate']:.0f}% ({r['successes']}/{r['episodes']}) "
            f"[{100 * lo:.0f}, {100 * hi:.0f}] | {best} | {r['return_mean']:.3f} | "
            f"{r['length_mean']:.0f} ± {r['length_std']:.0f} | {r['train_s']:.0f} | {r['evaluate_s']:.0f} |")
    return "\n".join(lines)


def plot_comparison(rows: dict[str, dict], out_png: Path, title: str) -> Path:
    """Success vs gradient step of both runs: learning-curve points (in-process), the pretraining phase
    shaded, the final over-topics success (with its 95% interval) marked at the last step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    colors = {"vanilla": "tab:blue", "pretrained": "tab:red"}
    for run in RUN_NAMES:
        r = rows.get(run)
        if r is None:
            continue
        c = colors[run]
        steps, success = r["curve"]["step"], [100 * v for v in r["curve"]["success_rate"]]
        if steps:
            ax.plot(steps, success, marker="o", color=c,
                    label=f"{run}: in-process, {r['curve_episodes']} episodes per point")
        if r["pretrain_steps"]:
            ax.axvspan(0, r["pretrain_steps"], color=c, alpha=0.12, label=f"{run}: pretraining phase")
        lo, hi = r["success_ci95"]
        y = 100 * r["success_rate"]
        x = r["total_steps"] * (1.0 + 0.012 * (RUN_NAMES.index(run) - 0.5))  # side by side, both bars visible
        if steps:
            ax.plot([steps[-1], x], [success[-1], y], color=c, linestyle=":", linewidth=1)
        ax.errorbar([x], [y], yerr=[[y - 100 * lo], [100 * hi - y]], marker="*", markersize=14,
                    color=c, capsize=4, linestyle="none",
                    label=f"{run}: final over topics, {r['episodes']} episodes ({y:.0f}%)")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()

    return save_figure(fig, out_png)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fdq-main", description=__doc__.split("\n\n")[0])
    add_config_arguments(p, MainConfig)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    removed: list[bool] = []  # set when a run that stopped early took its empty output folder with it

    def body() -> int:
        config = config_from_args(MainConfig, args)
        out = Path(config.out)
        created = not out.exists()
        t_job = time.perf_counter()
        try:
            with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown): exit 130 / 143
                spec = load_task_spec(config.task)
                if config.reward == "shaped":
                    spec = with_reward_signal(spec, "shaped_reward")
                out.mkdir(parents=True, exist_ok=True)
                t0 = time.perf_counter()
                dataset_path = out / "dataset.hdf5"
                report = convert_bags(config.bags, spec, dataset_path, progress=config.progress)
                convert_s = time.perf_counter() - t0
                print(report.format(), flush=True)
                print(f"fdq-main: training vanilla and pretrained ({config.algo}, {config.steps} steps, "
                      f"seed {config.seed}) side by side, then evaluating both over topics", flush=True)
                rows, errors = run_both(config, dataset_path)
                return _summarise(config, spec, out, dataset_path, rows, errors, convert_s,
                                  time.perf_counter() - t_job)
        except BaseException:
            removed.append(_remove_if_empty(out, created))
            raise

    def kept() -> str:
        return ("nothing written" if not removed or removed[0] else
                f"what is in {args.out} kept: run the same command again to resume from its checkpoints")

    return run_tool("fdq-main", body, kept)


def _summarise(config: MainConfig, spec: TaskSpec, out: Path, dataset_path: Path, rows: dict[str, dict],
               errors: dict[str, str], convert_s: float, wall_s: float) -> int:
    """The table, main_job.json and the figure of both runs; 0, or 1 if a run failed."""
    for run, why in errors.items():
        print(f"fdq-main: the {run} run failed: {why}", file=sys.stderr)
    transitions = _transitions(dataset_path)
    title = (f"{spec.name}, {config.algo}, {config.steps} steps, seed {config.seed}, {transitions} transitions "
             f"({config.reward} reward)")
    plot = plot_comparison(rows, out / "comparison.png", title) if rows else None
    summary = {
        "config": asdict(config), "task": spec.name, "transitions": transitions,
        "rows": [rows[r] for r in RUN_NAMES if r in rows], "errors": errors,
        "timings": {"convert_s": convert_s, "wall_s": wall_s}, "plot": str(plot) if plot else None,
        "eval_episodes_seed": config.eval_seed, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if "vanilla" in rows and "pretrained" in rows:
        summary["pretrained_minus_vanilla_points"] = 100 * (rows["pretrained"]["success_rate"]
                                                            - rows["vanilla"]["success_rate"])
    atomic_write_text(out / "main_job.json", json.dumps(summary, indent=2, default=_json_default) + "\n")

    print()
    print(f"task {spec.name} | {config.algo} | {config.steps} gradient steps per run | seed {config.seed} | "
          f"{summary['transitions']} transitions ({config.reward} reward) | evaluation: policy node -> sim arm "
          f"over topics, {config.episodes} episodes of seed {config.eval_seed}")
    print(format_table(rows))
    print(f"wall time {wall_s:.0f} s (convert {convert_s:.0f} s; both runs side by side)")
    if plot:
        print(f"figure: {plot}")
    print(f"summary: {out / 'main_job.json'}")
    return 1 if errors else 0


def _remove_if_empty(out: Path, created: bool) -> bool:
    """True when `out` holds nothing; then it is removed if this job created it (no empty output
    folder is left behind)."""
    if not out.exists():
        return True
    if any(out.iterdir()):
        return False
    if created:
        out.rmdir()
    return True


def _transitions(dataset_path: Path) -> int:
    with h5py.File(dataset_path, "r") as f:
        return int(f["actions"].shape[0])


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and math.isnan(o):
        return None
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


if __name__ == "__main__":
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
