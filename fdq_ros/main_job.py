"""The main job: the whole loop on the default bag, offline.

bag (bags/lift_mg_small) -> converter -> dataset -> forward-dynamics pretraining + offline RL ->
exported policy -> the policy node drives the sim arm over ROS topics for N seeded episodes ->
success rate, returns, and plots (learning curve with the pretraining phase marked, evaluation).

    make main                      # what the README runs
    python -m fdq_ros.main_job --algo iql --steps 50000 --out runs/main_iql
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from fdq_core.algos import ALGORITHMS
from fdq_core.data.hdf5 import read_hdf5
from fdq_core.training import CheckpointError, TrainConfig, Trainer
from fdq_ros.converter import ConvertError, convert_bags
from fdq_ros.evaluate import EvaluationError, evaluate_policy
from fdq_ros.node_main import interrupt_on_signals
from fdq_ros.task_spec import TaskSpecError, load_task_spec, with_reward_signal

REPO_ROOT = Path(__file__).resolve().parent.parent
REWARDS = ("spec", "shaped")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fdq-main", description=__doc__.split("\n\n")[0])
    p.add_argument("--bags", nargs="+", default=[str(REPO_ROOT / "bags" / "lift_mg_small")])
    p.add_argument("--task", default="lift", help="task spec name or YAML path")
    p.add_argument("--reward", choices=REWARDS, default="spec",
                   help="spec: the spec's reward (sparse success for Lift, as robomimic); shaped: the simulator's dense reward")
    p.add_argument("--algo", choices=sorted(ALGORITHMS), default="td3_bc")
    p.add_argument("--pretrain-rate", type=float, default=0.1)
    p.add_argument("--steps", type=int, default=20_000, help="gradient steps, pretraining included")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=20, help="closed-loop evaluation episodes over topics")
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--out", default="runs/main", help="output directory (a finished run is reused)")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    interrupt_on_signals()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    timings: dict[str, float] = {}
    try:
        spec = load_task_spec(args.task)
        if args.reward == "shaped":
            spec = with_reward_signal(spec, "shaped_reward")

        t0 = time.perf_counter()
        dataset_path = out / "dataset.hdf5"
        report = convert_bags(args.bags, spec, dataset_path, progress=progress)
        timings["convert_s"] = time.perf_counter() - t0
        print(report.format())
        dataset = read_hdf5(dataset_path)

        t0 = time.perf_counter()
        config = TrainConfig(
            algo=args.algo, total_steps=args.steps, pretrain_rate=args.pretrain_rate, seed=args.seed,
            log_interval=1000, checkpoint_interval=5000, progress=progress,
        )
        trainer = Trainer(
            config, dataset, out / "train",
            action_bounds=(float(spec.command.low.min()), float(spec.command.high.max())),
            metadata={"task": spec.name, "task_spec": spec.to_yaml(), "task_spec_fingerprint": spec.fingerprint(),
                      "dataset": str(dataset_path), "reward": args.reward},
        )
        result = trainer.run()
        timings["train_s"] = time.perf_counter() - t0
        if not result.finished:
            print(f"fdq-main: training stopped at step {result.step}; run again to resume", file=sys.stderr)
            return 130

        t0 = time.perf_counter()
        info = evaluate_policy(
            result.policy_path, spec, episodes=args.episodes, seed=args.eval_seed, out_dir=out / "eval",
            progress=progress,
        )
        timings["evaluate_s"] = time.perf_counter() - t0
    except (ConvertError, TaskSpecError, CheckpointError, EvaluationError, ValueError, OSError) as e:
        print(f"fdq-main: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fdq-main: interrupted; run again to resume from the last checkpoint", file=sys.stderr)
        return 130

    agg = info["aggregated"]
    summary = {
        "task": spec.name, "reward": args.reward, "algo": args.algo, "pretrain_rate": args.pretrain_rate,
        "steps": args.steps, "transitions": len(dataset), "episodes": args.episodes,
        "success_rate": agg["success_rate"], "aggregated": agg, "timings": timings,
        "plots": [str(out / "train" / "learning_curve.png"), str(out / "eval" / "eval.png")],
    }
    (out / "main_job.json").write_text(json.dumps(summary, indent=2))
    print()
    print(f"task {spec.name} | {args.algo} with pretraining rate {args.pretrain_rate} | {args.steps} steps | "
          f"{len(dataset)} transitions ({args.reward} reward)")
    print(f"closed-loop success rate over {args.episodes} episodes (policy node -> sim arm over topics): "
          f"{100 * agg['success_rate']:.0f}%  (return mean {agg.get('return_mean', float('nan')):.2f})")
    print("timings: " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()))
    print("plots: " + ", ".join(summary["plots"]))
    print(f"summary: {out / 'main_job.json'}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
