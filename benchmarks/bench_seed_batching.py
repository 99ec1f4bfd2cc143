"""What training K seeds of TD3+BC as one batched model would buy, against fdq's TD3+BC today.

A design measurement, like bench_ensemble: fdq trains one seed per process, and a sweep runs one
process per core. Here K seeds' critics (2K members) and actors (K members) are fdq's own ensemble
layers, and one step updates all K on K independent batches: TD3+BC's update written out with a
leading seed dimension (per-seed BC weighting, per-seed losses summed, which keeps the seeds'
gradients apart; one fused Adam over the stacked weights). Rounds interleave fdq's TD3BC and every
K, float32 and bf16 autocast, one thread:

    python -m benchmarks.bench_seed_batching [--seeds 1,4,8,16] [--rounds 5] [--seconds 2] [--device cuda]

Per K: batched steps/s (= updates/s of each seed), aggregate seed-updates/s (K x that), and the
aggregate over fdq's single-seed TD3BC rate of the same precision in the same round (paired median).
With a d3rlpy environment (as for bench_training: FDQ_D3RLPY_PYTHON or .venv-d3rlpy/), d3rlpy's
TD3PlusBC runs in the same rounds on the same data, and both rates are also given as x d3rlpy.
`--device cuda` runs every side on the GPU (seed_batching_cuda.json; the issue's goal there: K = 16
at >= 50x one d3rlpy run's updates/s in aggregate); without a CUDA GPU it says so and exits 0.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch

from benchmarks.bench_training import SETUP_HINT, D3rlpyWorker, device_name, find_d3rlpy_python
from benchmarks.bench_training import rate as rate_on
from benchmarks.bench_updates import make_step, synthetic_dataset
from fdq_core.algos import make_algo_config
from fdq_core.algos.base import soft_update
from fdq_core.allocator import keep_freed_memory
from fdq_core.atomic import atomic_write_text
from fdq_core.batch import TensorBatchSampler
from fdq_core.data.dataset import Normalizer
from fdq_core.networks import EnsembleMLP, SharedQNetwork

RESULTS = Path(__file__).parent / "results" / "seed_batching.json"


def batched_td3_bc_step(sampler: TensorBatchSampler, seeds: int, obs_dim: int, act_dim: int, batch: int,
                        hidden: tuple[int, ...], bf16: bool) -> Callable[[], None]:
    """One TD3+BC update of `seeds` independent seeds (TD3BCConfig's defaults) as one computation."""
    cfg = make_algo_config("td3_bc", {})
    device = sampler.device
    critic = SharedQNetwork(obs_dim, act_dim, hidden, ensemble_size=2 * seeds).to(device)  # members: critic-major
    critic_target = copy.deepcopy(critic).requires_grad_(False)
    actor = EnsembleMLP(seeds, obs_dim, hidden, act_dim).to(device)
    actor_target = copy.deepcopy(actor).requires_grad_(False)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr, fused=True)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr, fused=True)
    actor_params = list(actor.parameters())
    updates = 0

    def per_critic(x: torch.Tensor) -> torch.Tensor:  # (K, B, d) -> (2K, B, d): both critics of a seed
        return x.unsqueeze(0).expand(2, *x.shape).reshape(2 * seeds, *x.shape[1:])

    def step() -> None:
        nonlocal updates
        index = torch.randint(sampler.size, (seeds, batch), generator=sampler.generator, device=device)
        b = sampler.take(index)  # every field (K, B, ...)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            with torch.no_grad():
                noise = (torch.randn_like(b.actions) * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
                next_actions = (torch.tanh(actor_target(b.next_observations)) + noise).clamp(-1.0, 1.0)
                next_q = critic_target(per_critic(b.next_observations), per_critic(next_actions))
                target = b.rewards + cfg.gamma * (1.0 - b.dones) * next_q.view(2, seeds, batch).min(dim=0).values
            q = critic(per_critic(b.observations), per_critic(b.actions)).view(2, seeds, batch)
            loss = ((q - target) ** 2).mean(dim=-1).sum()
            critic_opt.zero_grad(set_to_none=True)
            loss.backward()
            critic_opt.step()
            if updates % cfg.policy_freq == 0:
                actions = torch.tanh(actor(b.observations))
                q1 = critic(b.observations, actions, members=seeds)  # Q_1 of every seed
                lmbda = cfg.alpha / q1.abs().mean(dim=-1, keepdim=True).detach()
                actor_loss = (-(lmbda * q1).mean(dim=-1) + ((actions - b.actions) ** 2).mean(dim=(-2, -1))).sum()
                grads = torch.autograd.grad(actor_loss, actor_params)
                actor_opt.zero_grad(set_to_none=True)
                for p, g in zip(actor_params, grads, strict=True):
                    p.grad = g
                actor_opt.step()
                soft_update(critic_target, critic, cfg.tau)
                soft_update(actor_target, actor, cfg.tau)
        updates += 1

    return step


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="1,4,8,16", help="comma-separated K values")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--d3rlpy-python", default=None, help="python of the d3rlpy venv (or FDQ_D3RLPY_PYTHON)")
    p.add_argument("--no-d3rlpy", action="store_true", help="fdq only")
    p.add_argument("--quick", action="store_true", help="smoke run: 1 round, short timings, small nets")
    p.add_argument("--device", default="cpu", help="cpu, or cuda: every side on the GPU (skipped without one)")
    p.add_argument("--out", default=None, help="results JSON (default: results/seed_batching.json, "
                   "seed_batching_cuda.json with --device cuda)")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"bench_seed_batching: skipped: --device {args.device} needs a CUDA GPU, and torch "
              f"{torch.__version__} sees none here")
        return 0
    args.out = args.out or str(RESULTS.with_name("seed_batching_cuda.json") if device.type == "cuda" else RESULTS)
    if args.quick:
        args.rounds, args.seconds, args.hidden, args.seeds = 1, 0.05, "16,16", "1,2"
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    keep_freed_memory()  # as the Trainer does
    obs_dim, act_dim, batch = 19, 7, 256
    hidden = tuple(int(h) for h in args.hidden.split(","))
    ks = [int(k) for k in args.seeds.split(",") if k]
    data = synthetic_dataset(obs_dim, act_dim, 5_000 if args.quick else 100_000)
    sampler = TensorBatchSampler(data, Normalizer.fit(data.observations), seed=0, device=device)
    precisions = {"float32": False, "bf16": True}
    steps = {(prec, k): batched_td3_bc_step(sampler, k, obs_dim, act_dim, batch, hidden, bf16)
             for prec, bf16 in precisions.items() for k in ks}
    steps.update({(prec, "fdq"): make_step("td3_bc", sampler, obs_dim, act_dim, batch, hidden, str(device),
                                           {"bf16": bf16}) for prec, bf16 in precisions.items()})
    def timed(step: Callable[[], None], seconds: float) -> float:
        return rate_on(step, seconds, device)[0]  # wall-clock updates/s, synchronised on a GPU

    python = None if args.no_d3rlpy else find_d3rlpy_python(args.d3rlpy_python)
    rates: dict[tuple[str, int | str], list[float]] = {key: [] for key in steps}
    d3: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        worker = None
        if python:
            worker = D3rlpyWorker.on_sampler(python, sampler, Path(tmp), ["td3_bc"], args.threads, batch, args.hidden)
        elif not args.no_d3rlpy:
            print(SETUP_HINT, file=sys.stderr)
        try:
            for step in steps.values():  # warm-up: allocator, kernels
                timed(step, min(args.seconds, 0.5))
            if worker:
                worker.rate("td3_bc", min(args.seconds, 0.5))
            for r in range(args.rounds):
                for key in list(steps) if r % 2 == 0 else list(steps)[::-1]:
                    rates[key].append(timed(steps[key], args.seconds))
                if worker:
                    d3.append(worker.rate("td3_bc", args.seconds)[0])
        finally:
            if worker:
                worker.close()

    table: dict[str, dict[str, dict[str, float]]] = {}
    print(f"TD3+BC, K seeds as one batched model: batch {batch} per seed, hidden {args.hidden}, "
          f"{args.threads} thread(s), median of {args.rounds} interleaved round(s)")
    print(f"{'precision':<9} {'K':>4} {'steps/s':>8} {'seed-upd/s':>10} {'x fdq TD3BC (paired)':>21} "
          f"{'x d3rlpy (paired)':>18}")
    if d3:
        table["d3rlpy"] = {"td3_plus_bc": {"updates_per_s": statistics.median(d3), "samples": d3}}
        print(f"{'d3rlpy':<9} {'':>4} {statistics.median(d3):>8.1f} {statistics.median(d3):>10.1f}")

    def vs_d3rlpy(aggregate: list[float]) -> str:
        return f"{statistics.median(a / b for a, b in zip(aggregate, d3, strict=True)):>17.2f}x" if d3 else ""

    for prec in precisions:
        fdq_rates = rates[(prec, "fdq")]
        table[prec] = {"fdq_td3_bc": {"updates_per_s": statistics.median(fdq_rates), "samples": fdq_rates}}
        if d3:
            table[prec]["fdq_td3_bc"]["vs_d3rlpy"] = statistics.median(a / b for a, b in zip(fdq_rates, d3, strict=True))
        print(f"{prec:<9} {'fdq':>4} {statistics.median(fdq_rates):>8.1f} {statistics.median(fdq_rates):>10.1f} "
              f"{'1.00x':>21} {vs_d3rlpy(fdq_rates)}")
        for k in ks:
            per_step = rates[(prec, k)]
            vs = statistics.median(k * a / b for a, b in zip(per_step, fdq_rates, strict=True))
            table[prec][f"k{k}"] = {"seeds": k, "steps_per_s": statistics.median(per_step),
                                    "per_seed_updates_per_s": statistics.median(per_step),
                                    "aggregate_updates_per_s": k * statistics.median(per_step),
                                    "aggregate_vs_fdq_td3_bc": vs, "samples": per_step}
            aggregate = [k * x for x in per_step]
            if d3:
                table[prec][f"k{k}"]["aggregate_vs_d3rlpy"] = statistics.median(
                    a / b for a, b in zip(aggregate, d3, strict=True))
            print(f"{prec:<9} {k:>4} {statistics.median(per_step):>8.1f} {k * statistics.median(per_step):>10.1f} "
                  f"{vs:>20.2f}x {vs_d3rlpy(aggregate)}")
    out = Path(args.out)
    atomic_write_text(out, json.dumps({"benchmark": "seed_batching", "settings": {
        "seeds": ks, "rounds": args.rounds, "seconds": args.seconds, "hidden": list(hidden), "batch": batch,
        "threads": args.threads, "torch": torch.__version__, "load_average": os.getloadavg(),
        "device": device_name(device),
        "d3rlpy": worker.info if worker else None},
        "results": table}, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
