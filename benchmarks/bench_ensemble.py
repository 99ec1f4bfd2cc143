"""Twin critics as one batched ensemble vs a Python loop over separate networks.

Forward + backward of two 256-256 shared Q-networks at batch 256 (obs 19, act 7), interleaved
rounds, median time per step and the ratio. Prints a table; writes benchmarks/results/ensemble.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from fdq_core.atomic import atomic_write_text
from fdq_core.networks import SharedQNetwork


def step_fn(nets):
    def step(obs, act):
        loss = sum(net(obs, act).pow(2).mean() for net in nets)
        loss.backward()

    return step


def time_it(fn, obs, act, n):
    t = time.perf_counter()
    for _ in range(n):
        fn(obs, act)
    return (time.perf_counter() - t) / n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "ensemble.json"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    obs, act = torch.randn(256, 19), torch.randn(256, 7)
    batched = step_fn([SharedQNetwork(19, 7, (256, 256), ensemble_size=2)])
    looped = step_fn([SharedQNetwork(19, 7, (256, 256), ensemble_size=1) for _ in range(2)])
    for fn in (batched, looped):
        time_it(fn, obs, act, 20)
    times = {"batched": [], "loop": []}
    for _ in range(args.rounds):  # A B A B ...
        times["batched"].append(time_it(batched, obs, act, args.steps))
        times["loop"].append(time_it(looped, obs, act, args.steps))
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "config": {"batch": 256, "hidden": [256, 256], "obs": 19, "act": 7, "critics": 2, "threads": args.threads},
        "median_ms": {k: 1e3 * v for k, v in med.items()},
        "speedup_batched_vs_loop": med["loop"] / med["batched"],
    }
    print(f"{'variant':<10} {'ms/step (median)':>18}")
    for k, v in med.items():
        print(f"{k:<10} {1e3 * v:>18.3f}")
    print(f"batched ensemble is {result['speedup_batched_vs_loop']:.2f}x the loop (threads={args.threads})")
    atomic_write_text(Path(args.out), json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
