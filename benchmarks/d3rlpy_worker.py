"""The d3rlpy side of bench_training, run in its own virtual environment (d3rlpy pins other numpy and
gym versions than fdq, so the two never share a process).

Not a benchmark on its own: bench_training starts it as a child, sends one JSON request per line on
stdin and reads one JSON answer per line on stdout, so rounds of fdq and d3rlpy interleave while
each side keeps its models, allocator and caches warm. Imports only d3rlpy, torch and numpy.

    {"algo": "td3_bc", "seconds": 2.0}
        ->  {"algo": "td3_bc", "updates_per_s": 98.1, "updates_per_cpu_s": 99.0, "updates": 197}
    {"algo": "td3_bc", "flops": 2}
        ->  {"algo": "td3_bc", "gflop_per_update": 0.33}   (torch's FLOP counter over 2 updates)

Each update is d3rlpy's own `impl.update(TorchMiniBatch, grad_step)` on batches drawn up front from
the same dataset and placed on `--device` (cpu:0, or cuda:0 for the GPU benchmark) (d3rlpy's replay-buffer sampling and numpy -> torch conversion are left out, which
favours d3rlpy; fdq's timed step includes its batch sampling).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

POOL = 32  # distinct pre-built minibatches, cycled


def configs(batch_size: int, hidden: list[int]) -> dict[str, object]:
    """d3rlpy configs set to fdq's defaults (fdq_core/algos/*.py), name by fdq's algorithm name."""
    import d3rlpy
    from d3rlpy.models import VectorEncoderFactory

    enc = VectorEncoderFactory(hidden_units=hidden)
    common = dict(batch_size=batch_size, gamma=0.99, actor_encoder_factory=enc, critic_encoder_factory=enc)
    algos = d3rlpy.algos
    return {
        "td3_bc": algos.TD3PlusBCConfig(
            **common, tau=0.005, actor_learning_rate=3e-4, critic_learning_rate=3e-4, n_critics=2,
            target_smoothing_sigma=0.2, target_smoothing_clip=0.5, alpha=2.5, update_actor_interval=2,
        ),
        "iql": algos.IQLConfig(
            **common, value_encoder_factory=enc, tau=0.005, actor_learning_rate=3e-4,
            critic_learning_rate=3e-4, n_critics=2, expectile=0.7, weight_temp=3.0, max_weight=100.0,
        ),
        # fdq's CQL default: fixed penalty weight 5 (no Lagrangian), 10 samples each, learned temperature.
        "cql": algos.CQLConfig(
            **common, tau=0.005, actor_learning_rate=3e-4, critic_learning_rate=3e-4,
            temp_learning_rate=3e-4, alpha_learning_rate=0.0, initial_alpha=1.0, conservative_weight=5.0,
            n_action_samples=10, n_critics=2, soft_q_backup=False, max_q_backup=False,
        ),
        "awac": algos.AWACConfig(
            **common, tau=0.005, actor_learning_rate=3e-4, critic_learning_rate=3e-4, lam=1.0,
            n_action_samples=1, n_critics=2,
        ),
        # fdq's BCQ default: 10 action samples, 256-256 VAE (d3rlpy's own defaults: 100 and 750-750).
        "bcq": algos.BCQConfig(
            **common, imitator_encoder_factory=enc, tau=0.005, actor_learning_rate=3e-4,
            critic_learning_rate=3e-4, imitator_learning_rate=3e-4, n_critics=2, lam=0.75,
            n_action_samples=10, action_flexibility=0.05, beta=0.5, update_actor_interval=1,
        ),
    }


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True, help=".npz with observations, actions, rewards, next_observations, terminals")
    p.add_argument("--algos", required=True)
    p.add_argument("--threads", type=int, required=True)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu:0", help="d3rlpy's device string (cpu:0, cuda:0)")
    args = p.parse_args()
    on_gpu = args.device.startswith("cuda")
    torch.set_num_threads(args.threads)
    import d3rlpy
    from d3rlpy.torch_utility import TorchMiniBatch

    d3rlpy.seed(args.seed)
    data = np.load(args.data)
    obs, act = data["observations"], data["actions"]
    rng = np.random.default_rng(args.seed)

    def minibatch() -> TorchMiniBatch:
        i = rng.integers(len(obs), size=args.batch_size)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a[i], dtype=np.float32))  # noqa: E731
        col = lambda a: t(a).reshape(-1, 1)  # noqa: E731
        return TorchMiniBatch(
            observations=t(obs), actions=t(act), rewards=col(data["rewards"]),
            next_observations=t(data["next_observations"]), next_actions=t(act),
            returns_to_go=col(data["rewards"]), terminals=col(data["terminals"]),
            intervals=torch.ones(args.batch_size, 1), device=args.device,
        )

    pool = [minibatch() for _ in range(POOL)]
    all_configs = configs(args.batch_size, [int(h) for h in args.hidden.split(",")])
    algos = {}
    for name in args.algos.split(","):
        algo = all_configs[name].create(device=args.device)
        algo.create_impl((obs.shape[1],), act.shape[1])
        algos[name] = [algo, 0]
    print(json.dumps({"ready": True, "d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
                      "threads": torch.get_num_threads(), "device": args.device,
                      "gpu": torch.cuda.get_device_name() if on_gpu else None}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        entry = algos[request["algo"]]
        if request.get("flops"):
            from torch.utils.flop_counter import FlopCounterMode

            counter, k = FlopCounterMode(display=False), int(request["flops"])
            with counter:
                for _ in range(k):
                    entry[0].impl.update(pool[entry[1] % POOL], entry[1])
                    entry[1] += 1
            print(json.dumps({"algo": request["algo"], "gflop_per_update": counter.get_total_flops() / 1e9 / k}),
                  flush=True)
            continue
        algo, seconds, min_updates = entry[0], float(request["seconds"]), int(request.get("min_updates", 3))
        n, start, cpu_start = 0, time.perf_counter(), time.process_time()
        while True:
            algo.impl.update(pool[entry[1] % POOL], entry[1])
            entry[1] += 1
            n += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds and n >= min_updates:
                if on_gpu:  # count only finished work (d3rlpy reads its losses back each update anyway)
                    torch.cuda.synchronize()
                    elapsed = time.perf_counter() - start
                break
        cpu = max(time.process_time() - cpu_start, 1e-9)
        print(json.dumps({"algo": request["algo"], "updates_per_s": n / elapsed, "updates_per_cpu_s": n / cpu,
                          "updates": n}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
