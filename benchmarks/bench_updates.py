"""Gradient updates per second of every registered algorithm (RL phase, plus forward-dynamics
pretraining), at the issue's reference size: batch 256, 256-256 networks, obs 19, act 7.

Algorithms are timed interleaved (A B C ... A B C ...) in rounds, so load on a shared machine hits
all of them alike; the table gives the median over rounds and the ratio to TD3+BC.

    python -m benchmarks.bench_updates [--rounds 5] [--seconds 2] [--threads 0] [--algos cql,bcq]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fdq_core.algos import ALGORITHMS, make_algo_config
from fdq_core.allocator import keep_freed_memory
from fdq_core.atomic import atomic_write_text
from fdq_core.batch import TensorBatchSampler
from fdq_core.data.dataset import Normalizer, TransitionDataset

RESULTS = Path(__file__).parent / "results" / "updates.json"
BASELINE = "td3_bc"


def synthetic_dataset(obs_dim: int, act_dim: int, size: int, seed: int = 0) -> TransitionDataset:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(size, obs_dim)).astype(np.float32)
    return TransitionDataset(
        observations=obs,
        actions=rng.uniform(-1, 1, size=(size, act_dim)).astype(np.float32),
        rewards=rng.normal(size=size).astype(np.float32),
        next_observations=obs + 0.1 * rng.normal(size=(size, obs_dim)).astype(np.float32),
        terminals=np.zeros(size, dtype=bool),
        timeouts=np.zeros(size, dtype=bool),
    )


def make_step(name: str, sampler: TensorBatchSampler, obs_dim: int, act_dim: int, batch_size: int,
              hidden: tuple[int, ...], device: str, overrides: dict[str, Any] | None = None) -> Callable[[], None]:
    """One training step of `name` as the Trainer runs it (batch sampling included); `overrides`:
    AlgoConfig fields (e.g. bf16)."""
    keep_freed_memory()  # as the Trainer does
    pretrain = name == "pretrain"
    algo_name = BASELINE if pretrain else name
    config = make_algo_config(algo_name, {"hidden_sizes": hidden, **(overrides or {})})
    algo = ALGORITHMS[algo_name](obs_dim, act_dim, config, device)
    if pretrain:
        return lambda: algo.pretrain_update(sampler.sample(batch_size))
    algo.start_training()
    return lambda: algo.update(sampler.sample(batch_size))


def gflop_per_update(step: Callable[[], None], updates: int = 2) -> float:
    """Matrix-multiply GFLOP per update (forward and backward), counted by torch over `updates`
    steps (TD3's actor trains every second update): what bounds an algorithm whose rate is close to
    TD3+BC's rate times the inverse FLOP ratio."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        for _ in range(updates):
            step()
    return counter.get_total_flops() / 1e9 / updates


def rate(step: Callable[[], None], seconds: float) -> float:
    """Updates/s over at least `seconds` (and at least 3 updates)."""
    n, start = 0, time.perf_counter()
    while True:
        step()
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and n >= 3:
            return n / elapsed


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default=",".join(["pretrain", *ALGORITHMS]), help="comma-separated; 'pretrain' = Alg. 1")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0, help="timed seconds per algorithm per round")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--obs-dim", type=int, default=19)
    p.add_argument("--act-dim", type=int, default=7)
    p.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    names = [n for n in args.algos.split(",") if n]
    dataset = synthetic_dataset(args.obs_dim, args.act_dim, 100_000)
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0, device=args.device)
    steps = {n: make_step(n, sampler, args.obs_dim, args.act_dim, args.batch_size, hidden, args.device) for n in names}
    for step in steps.values():  # warm-up: allocator, kernels
        for _ in range(3):
            step()
    gflop = {n: gflop_per_update(steps[n]) for n in names}
    samples: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(args.rounds):
        for n in names:
            samples[n].append(rate(steps[n], args.seconds))
    medians = {n: statistics.median(v) for n, v in samples.items()}
    base = medians.get(BASELINE)
    print(f"updates/s  batch {args.batch_size}, hidden {args.hidden}, obs {args.obs_dim}, act {args.act_dim}, "
          f"{torch.get_num_threads()} threads, {args.device}, median of {args.rounds} interleaved rounds")
    print(f"{'algorithm':<10} {'median':>9} {'min':>9} {'max':>9} {'vs ' + BASELINE:>10} "
          f"{'GFLOP/upd':>10} {'GFLOP/s':>8}")
    for n in names:
        ratio = f"{medians[n] / base:.2f}x" if base else "-"
        print(f"{n:<10} {medians[n]:>9.1f} {min(samples[n]):>9.1f} {max(samples[n]):>9.1f} {ratio:>10} "
              f"{gflop[n]:>10.2f} {gflop[n] * medians[n]:>8.1f}")
    out = Path(args.out)
    atomic_write_text(out, json.dumps({
        # No machine paths in the results: the output path is left out.
        "settings": {**{k: v for k, v in vars(args).items() if k != "out"},
                     "threads_used": torch.get_num_threads(), "torch": torch.__version__,
                     "machine": platform.processor() or platform.machine()},
        "median_updates_per_s": medians,
        "gflop_per_update": gflop,
        "samples": samples,
        "ratio_to_" + BASELINE: {n: medians[n] / base for n in names} if base else {},
    }, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
