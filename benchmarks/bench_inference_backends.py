"""Per-action inference latency of every algorithm's exported policy on each backend.

    python -m benchmarks.bench_inference_backends [--rounds 5 --calls 200] [--baseline OLD_INFERENCE.py]

Each algorithm's actor (default config: (256, 256) networks, Lift's 19-D observation and 7-D action)
is exported with `export_policy` as .pt2 and as .onnx and loaded with `LoadedPolicy` once per backend
(auto, numpy, torch, module on the .pt2; onnxruntime on the .onnx), one thread. Rounds interleave
every (algorithm, backend); each round times `calls` calls of `infer()` after a warm-up, and the
table shows the median over rounds of each round's p50 and p95, the p50 relative to TD3+BC's numpy
path (the anchor: the smallest graph on the fastest backend) and relative to the same algorithm's
onnxruntime path (above 1: slower than ONNX Runtime).

`--baseline FILE` loads another version of fdq_core/inference.py (e.g. the one before a change,
`git show REV:fdq_core/inference.py > old.py`) as its own module and times its auto choice in the
same rounds, as `before` (a backend a version cannot build falls back to its module: the row says
which backend it ran). JSON goes to benchmarks/results/inference_backends.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from fdq_core.atomic import atomic_write_text
from fdq_core.precision import cpu_name

RESULTS = Path(__file__).resolve().parent / "results" / "inference_backends.json"
BACKENDS = ("auto", "numpy", "torch", "module", "onnxruntime")
OBS_DIM, ACT_DIM = 19, 7  # Lift's task spec (config/lift.yaml)


def load_baseline(path: str) -> ModuleType:
    """Another version of fdq_core/inference.py as a module of its own (it imports fdq_core.export)."""
    spec = importlib.util.spec_from_file_location("baseline_inference", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--baseline {path}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def export_toy_policies(out: Path, seed: int = 0, suffix: str = ".pt2") -> dict[str, Path]:
    """name -> policy file (`suffix`: .pt2 or .onnx) of each registered algorithm, untrained (the graph
    sets the cost, not the weights)."""
    import torch

    from fdq_core.algos import ALGORITHMS, algorithm_class, make_algo_config
    from fdq_core.data import Normalizer
    from fdq_core.export import export_policy

    obs = np.random.default_rng(seed).normal(size=(1000, OBS_DIM))
    paths = {}
    for name in sorted(ALGORITHMS):
        torch.manual_seed(seed)
        algo = algorithm_class(name)(OBS_DIM, ACT_DIM, make_algo_config(name, {}))
        paths[name] = export_policy(algo.actor, Normalizer.fit(obs), out / f"{name}{suffix}", {"act_dim": ACT_DIM})
    return paths


def versions() -> dict[str, str]:
    import onnxruntime
    import torch

    return {"torch": torch.__version__, "numpy": np.__version__, "onnxruntime": onnxruntime.__version__}


def time_calls(policy: Any, calls: int, warmup: int = 20) -> list[float]:
    for _ in range(warmup):
        policy.infer()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        policy.infer()
        times.append(time.perf_counter() - t0)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=200, help="timed calls per (algorithm, backend) per round")
    parser.add_argument("--baseline", help="another fdq_core/inference.py whose auto choice is timed as 'before'")
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)

    from fdq_core.inference import LoadedPolicy

    baseline = load_baseline(args.baseline) if args.baseline else None
    with tempfile.TemporaryDirectory() as tmp:
        paths = export_toy_policies(Path(tmp))
        onnx_paths = export_toy_policies(Path(tmp), suffix=".onnx")
        policies: dict[tuple[str, str], Any] = {}
        for name, path in paths.items():
            for backend in BACKENDS:
                file = onnx_paths[name] if backend == "onnxruntime" else path
                policies[name, backend] = LoadedPolicy(file, num_threads=1, backend=backend)
            if baseline is not None:
                policies[name, "before"] = baseline.LoadedPolicy(path, num_threads=1, backend="auto")
        load_before = os.getloadavg()
        per_round: dict[tuple[str, str], list[tuple[float, float]]] = {key: [] for key in policies}
        for _ in range(args.rounds):
            for key, policy in policies.items():
                ts = np.asarray(time_calls(policy, args.calls)) * 1e3
                per_round[key].append((float(np.percentile(ts, 50)), float(np.percentile(ts, 95))))
        load_after = os.getloadavg()

    def median_p50(key: tuple[str, str]) -> float:
        return statistics.median(p50 for p50, _ in per_round[key])

    anchor = median_p50(("td3_bc", "numpy"))
    rows = []
    for (name, backend), rounds in per_round.items():
        p50 = statistics.median(r[0] for r in rounds)
        p95 = statistics.median(r[1] for r in rounds)
        policy = policies[name, backend]
        rows.append({"algo": name, "backend": backend, "ran_on": policy.backend, "p50_ms": p50, "p95_ms": p95,
                     "p50_vs_td3_bc_numpy": p50 / anchor, "p50_vs_onnxruntime": p50 / median_p50((name, "onnxruntime")),
                     "product_macs": getattr(policy, "product_macs", None)})
    print(f"CPU: {cpu_name()} ({os.cpu_count()} cores); load average {load_before[0]:.2f} -> {load_after[0]:.2f}")
    print(f"{'algo':11} {'backend':11} {'ran on':11} {'p50 ms':>8} {'p95 ms':>8} {'p50 / td3_bc numpy':>19} "
          f"{'p50 / onnxruntime':>18}")
    for r in rows:
        print(f"{r['algo']:11} {r['backend']:11} {r['ran_on']:11} {r['p50_ms']:8.3f} {r['p95_ms']:8.3f} "
              f"{r['p50_vs_td3_bc_numpy']:18.2f}x {r['p50_vs_onnxruntime']:17.2f}x")
    result = {"rows": rows, "rounds": args.rounds, "calls": args.calls, "obs_dim": OBS_DIM, "act_dim": ACT_DIM,
              "anchor": "td3_bc numpy", "versions": versions(),
              "machine": {"cpu": cpu_name(), "cpus": os.cpu_count(), "python": platform.python_version(),
                          "loadavg_1min_before_after": [load_before[0], load_after[0]]},
              "baseline": bool(baseline), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write_text(Path(args.out), json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
