"""Training throughput, fdq vs d3rlpy: gradient updates/s of TD3+BC, IQL, CQL, AWAC and BCQ on the same
data and settings (batch 256, 256-256 MLPs, obs 19, act 7, same torch thread count), plus fdq's
forward-dynamics pretraining steps/s.

fdq runs in this process; d3rlpy runs in a child process from its own virtual environment
(benchmarks/d3rlpy_worker.py), .venv-d3rlpy/ from benchmarks/requirements-bench.txt, which `make bench`
and `scripts/venv.sh --with-d3rlpy ...` set up, or another named by `--d3rlpy-python` or the
FDQ_D3RLPY_PYTHON environment variable (default: .venv-d3rlpy/bin/python under the repository, if it
exists). Without it only the fdq side
runs and the table says so.

Rounds interleave the sides per algorithm (fdq, d3rlpy, then d3rlpy, fdq in the next round), so
load on a shared machine hits both alike; the table gives median updates/s of each side over rounds
and the median of the per-round ratios (fdq / d3rlpy) with its range. Each side also counts updates
per CPU second of its own process: with one thread that is much less sensitive to other jobs on
the machine than wall-clock time, and its ratio (`cpu_ratio` in the JSON, last column) is the
steadier figure on a busy machine. fdq's algorithms are
pretrained (Alg. 1) for a few steps and switched to RL first, as the Trainer runs them; every fdq
step includes drawing its batch. fdq runs as two variants in the same rounds: `fdq` (the defaults:
float32) and `fdq_bf16` (AlgoConfig.bf16: bf16 hidden-layer matmuls, which changes results within
the tolerance test/core/test_fast_paths.py checks). `--fdq-set key=value` applies an AlgoConfig override
to every fdq variant (e.g. `--fdq-set fused_optimizer=false`); `--variants fdq` runs one only.

A roofline follows the table: matrix-multiply GFLOP per update of each side (torch's FLOP counter),
this core's GEMM peak (256^3, float32 and bfloat16), and the ceiling they imply: no implementation
of the same algorithm and config can exceed peak / GFLOP updates/s, so `ceil x d3rlpy` bounds any
fdq / d3rlpy ratio on this machine. Last, a profile of each fdq update splits its time into the GEMMs
and the rest, beside the time per update each speed goal allows.

    python -m benchmarks.bench_training [--rounds 5] [--seconds 2] [--threads 1] [--quick]

On a GPU, `--device cuda` runs both sides there (d3rlpy with device "cuda:0"; results to
training_cuda.json, the GPU's name recorded): the data and batches on the GPU, every timed window
closed by a synchronize, so only finished updates count; the roofline's peak is the GPU's 256^3 GEMM
(a launch-bound figure, not its FLOP peak) and the CPU profile is left out. Without a CUDA GPU that
flag prints why and exits 0, so a script can run it everywhere.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.bench_updates import gflop_per_update, synthetic_dataset
from fdq_core.algos import algorithm_class, make_algo_config
from fdq_core.allocator import keep_freed_memory
from fdq_core.atomic import atomic_write_text
from fdq_core.batch import TensorBatchSampler
from fdq_core.data.dataset import Normalizer
from fdq_core.graphs import CudaGraphReplayer

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).parent / "results" / "training.json"
WORKER = Path(__file__).parent / "d3rlpy_worker.py"
ALGOS = ("td3_bc", "iql", "cql", "awac", "bcq")
# fdq configurations timed side by side; fdq_graphs (each update replayed as a CUDA graph) on a GPU only
VARIANTS = {"fdq": {}, "fdq_bf16": {"bf16": True}, "fdq_graphs": {"cuda_graphs": True}}
DEFAULT_VARIANTS = {"cpu": "fdq,fdq_bf16", "cuda": "fdq,fdq_graphs,fdq_bf16"}
GOALS = {"td3_bc": 3.0, "cql": 10.0, "bcq": 10.0}  # the speed goals, fdq / d3rlpy updates/s (CPU)
GPU_GOALS = {"td3_bc": 10.0, "iql": 10.0}  # the same on one GPU, both sides on it
PRETRAIN_STEPS = 10  # Alg. 1 steps before switching each fdq algorithm to RL
SETUP_HINT = (
    "d3rlpy side skipped: no d3rlpy environment. Run the benchmark through\n"
    "    scripts/venv.sh --with-d3rlpy python -m benchmarks.<name>   (make bench does)\n"
    "which sets up .venv-d3rlpy, or pass --d3rlpy-python PYTHON (or set FDQ_D3RLPY_PYTHON)."
)


def parse_value(text: str) -> Any:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def fdq_steps(names: Sequence[str], sampler: TensorBatchSampler, obs_dim: int, act_dim: int, batch_size: int,
              hidden: tuple[int, ...], overrides: dict[str, Any]) -> dict[str, Callable[[], Any]]:
    """One Trainer step (batch included) of each algorithm after a short pretraining, and 'pretrain':
    one step of Alg. 1 (on TD3+BC's critics). `cuda_graphs` in `overrides`: the updates replayed as
    CUDA graphs, as TrainConfig.cuda_graphs does (their captures happen in the callers' warm-up)."""
    keep_freed_memory()  # as the Trainer does
    steps: dict[str, Callable[[], Any]] = {}
    device = sampler.device
    graphed = bool(overrides.get("cuda_graphs"))

    def build(name: str) -> tuple[Any, Any]:
        cls = algorithm_class(name)
        known = set(cls.config_class.__dataclass_fields__)
        config = make_algo_config(name, {"hidden_sizes": hidden, **{k: v for k, v in overrides.items() if k in known}})
        algo = cls(obs_dim, act_dim, config, device=device)
        return algo, CudaGraphReplayer(algo) if graphed else algo

    for name in names:
        algo, updates = build(name)
        for _ in range(PRETRAIN_STEPS):
            updates.pretrain_update(sampler.sample(batch_size))
        algo.start_training()
        steps[name] = (lambda u: lambda: u.update(sampler.sample(batch_size)))(updates)
    _, pretrainer = build("td3_bc")
    steps["pretrain"] = lambda: pretrainer.pretrain_update(sampler.sample(batch_size))
    return steps


def rate(step: Callable[[], Any], seconds: float, device: torch.device | str = "cpu") -> tuple[float, float]:
    """(updates per wall-clock second, updates per CPU second of this process). On a GPU the host runs
    ahead of the device: the window closes with a synchronize, so only finished updates count."""
    on_gpu = torch.device(device).type == "cuda"
    if on_gpu:
        torch.cuda.synchronize()
    n, start, cpu_start = 0, time.perf_counter(), time.process_time()
    while True:
        step()
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and n >= 3:
            if on_gpu:
                torch.cuda.synchronize()
                elapsed = time.perf_counter() - start
            return n / elapsed, n / max(time.process_time() - cpu_start, 1e-9)


class D3rlpyWorker:
    """The d3rlpy child process: one JSON request/answer per line."""

    def __init__(self, python: str, data: Path, names: Sequence[str], threads: int, batch_size: int,
                 hidden: str, device: str = "cpu:0") -> None:
        env = dict(os.environ)
        # The ROS wheels' bootstrapper re-execs Python with its LD_LIBRARY_PATH; a child in another
        # venv must start clean or it loads this venv's libraries.
        env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
        env.pop("LD_LIBRARY_PATH", None)
        env["OMP_NUM_THREADS"] = str(threads)
        self.proc = subprocess.Popen(
            [python, str(WORKER), "--data", str(data), "--algos", ",".join(names), "--threads", str(threads),
             "--batch-size", str(batch_size), "--hidden", hidden, "--device", device],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )
        self.info = self._read()

    @classmethod
    def on_sampler(cls, python: str, sampler: TensorBatchSampler, folder: Path, names: Sequence[str],
                   threads: int, batch_size: int, hidden: str) -> D3rlpyWorker:
        """A worker that trains on exactly the normalised arrays `sampler` draws fdq's batches from
        (written to `folder`), on the sampler's device type."""
        data = folder / "data.npz"
        np.savez(data, observations=sampler.observations.cpu().numpy(), actions=sampler.actions.cpu().numpy(),
                 rewards=sampler.rewards.cpu().numpy(), next_observations=sampler.next_observations.cpu().numpy(),
                 terminals=sampler.dones.cpu().numpy())
        device = "cuda:0" if sampler.device.type == "cuda" else "cpu:0"
        return cls(python, data, names, threads, batch_size, hidden, device)

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            assert self.proc.stderr is not None
            raise RuntimeError(f"d3rlpy worker exited:\n{self.proc.stderr.read()[-3000:]}")
        return json.loads(line)

    def rate(self, name: str, seconds: float) -> tuple[float, float]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"algo": name, "seconds": seconds}) + "\n")
        self.proc.stdin.flush()
        answer = self._read()
        return float(answer["updates_per_s"]), float(answer["updates_per_cpu_s"])

    def gflop_per_update(self, name: str, updates: int = 2) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"algo": name, "flops": updates}) + "\n")
        self.proc.stdin.flush()
        return float(self._read()["gflop_per_update"])

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def gemm_peak_gflops(dtype: torch.dtype, size: int = 256, reps: int = 20, tries: int = 7,
                     device: torch.device | str = "cpu") -> float:
    """Best GFLOP/s of a size x size x size matmul on this thread count (or GPU): the arithmetic
    ceiling of an update made of 256-wide layers."""
    a, b = torch.randn(size, size, dtype=dtype, device=device), torch.randn(size, size, dtype=dtype, device=device)
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)
    for _ in range(5):
        a @ b
    best = float("inf")
    for _ in range(tries):
        sync()
        start = time.perf_counter()
        for _ in range(reps):
            a @ b
        sync()
        best = min(best, (time.perf_counter() - start) / reps)
    return 2 * size**3 / best / 1e9


MATMUL_OPS = ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm")  # the GEMMs the roofline counts


def time_split(step: Callable[[], Any], updates: int = 20) -> dict[str, float]:
    """Milliseconds per update, profiled, and how many of them the GEMMs take (their self time).

    Against a goal this says how much of the update anything but the arithmetic could still give
    back: if the GEMMs alone take more than the goal's time per update, no cut elsewhere reaches it.
    The profiler adds a little to every operator, so the total is a bit above the timed rate."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(updates):
            step()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS)
    return {"ms_per_update": total / 1e3 / updates, "matmul_ms_per_update": matmul / 1e3 / updates}


def find_d3rlpy_python(flag: str | None) -> str | None:
    candidate = flag or os.environ.get("FDQ_D3RLPY_PYTHON")
    if candidate:
        if not Path(candidate).exists():
            raise SystemExit(f"d3rlpy python {candidate!r} does not exist.\n{SETUP_HINT}")
        return candidate
    default = ROOT / ".venv-d3rlpy" / "bin" / "python"
    return str(default) if default.exists() else None


def device_name(device: torch.device) -> str:
    """The GPU's name, or the CPU model: what every figure of a results file was measured on."""
    from fdq_core.precision import cpu_name

    return torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()


def summarize(values: Sequence[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0, help="timed seconds per side per algorithm per round")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads on both sides")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--obs-dim", type=int, default=19)
    p.add_argument("--act-dim", type=int, default=7)
    p.add_argument("--size", type=int, default=100_000, help="transitions in the synthetic dataset")
    p.add_argument("--dataset", default="", help="an fdq HDF5 dataset (e.g. from fdq-convert) instead of "
                   "synthetic data; obs/act dims come from it")
    p.add_argument("--variants", default="", help=f"fdq variants, of {sorted(VARIANTS)} (default: "
                   f"{DEFAULT_VARIANTS['cpu']} on the CPU, {DEFAULT_VARIANTS['cuda']} on a GPU)")
    p.add_argument("--fdq-set", action="append", default=[], metavar="KEY=VALUE",
                   help="AlgoConfig override for every fdq algorithm (repeatable)")
    p.add_argument("--d3rlpy-python", default=None, help="python of the d3rlpy venv (or FDQ_D3RLPY_PYTHON)")
    p.add_argument("--no-d3rlpy", action="store_true", help="fdq side only")
    p.add_argument("--quick", action="store_true", help="smoke run: 1 round, short timings, small data")
    p.add_argument("--device", default="cpu", help="cpu, or cuda: both sides on the GPU (skipped without one)")
    p.add_argument("--out", default=None, help="results JSON (default: results/training.json, "
                   "training_cuda.json with --device cuda)")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"bench_training: skipped: --device {args.device} needs a CUDA GPU, and torch "
              f"{torch.__version__} sees none here")
        return 0
    on_gpu = device.type == "cuda"
    args.out = args.out or str(RESULTS.with_name("training_cuda.json") if on_gpu else RESULTS)
    goals = GPU_GOALS if on_gpu else GOALS
    if args.quick:
        args.rounds, args.seconds, args.size = 1, min(args.seconds, 0.2), min(args.size, 5_000)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    names = [n for n in args.algos.split(",") if n]
    overrides = dict((kv.split("=", 1)[0], parse_value(kv.split("=", 1)[1])) for kv in args.fdq_set)

    if args.dataset:
        from fdq_core.data.hdf5 import read_hdf5

        dataset = read_hdf5(args.dataset)
        args.obs_dim, args.act_dim = dataset.obs_dim, dataset.act_dim
    else:
        dataset = synthetic_dataset(args.obs_dim, args.act_dim, args.size)
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0, device=device)
    variants = [v for v in (args.variants or DEFAULT_VARIANTS["cuda" if on_gpu else "cpu"]).split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or ("fdq_graphs" in variants and not on_gpu):
        why = f"unknown {unknown}, of {sorted(VARIANTS)}" if unknown else "fdq_graphs needs --device cuda"
        print(f"bench_training: error: --variants: {why}", file=sys.stderr)
        return 2
    steps = {v: fdq_steps(names, sampler, args.obs_dim, args.act_dim, args.batch_size, hidden,
                          {**VARIANTS[v], **overrides}) for v in variants}

    python = None if args.no_d3rlpy else find_d3rlpy_python(args.d3rlpy_python)
    worker: D3rlpyWorker | None = None
    with tempfile.TemporaryDirectory() as tmp:
        if python:
            worker = D3rlpyWorker.on_sampler(python, sampler, Path(tmp), names, args.threads, args.batch_size,
                                             args.hidden)
        elif not args.no_d3rlpy:
            print(SETUP_HINT, file=sys.stderr)
        try:
            for variant_steps in steps.values():  # warm-up: allocator, kernels, the graphs' captures
                for step in variant_steps.values():
                    for _ in range(8):
                        step()
            if worker:
                for n in names:
                    worker.rate(n, 0.0)
            fdq: dict[str, dict[str, list[float]]] = {v: {n: [] for n in steps[v]} for v in variants}
            d3: dict[str, list[float]] = {n: [] for n in names}
            fdq_cpu: dict[str, dict[str, list[float]]] = {v: {n: [] for n in steps[v]} for v in variants}
            d3_cpu: dict[str, list[float]] = {n: [] for n in names}

            def record(wall: list[float], cpu: list[float], measured: tuple[float, float]) -> None:
                wall.append(measured[0])
                cpu.append(measured[1])

            for r in range(args.rounds):
                for n in names:
                    sides = [*variants, "d3rlpy"]
                    for side in sides if r % 2 == 0 else sides[::-1]:
                        if side != "d3rlpy":
                            record(fdq[side][n], fdq_cpu[side][n], rate(steps[side][n], args.seconds, device))
                        elif worker:
                            record(d3[n], d3_cpu[n], worker.rate(n, args.seconds))
                for v in variants:
                    record(fdq[v]["pretrain"], fdq_cpu[v]["pretrain"], rate(steps[v]["pretrain"], args.seconds, device))
            # Roofline: FLOPs per update of both sides, and this core's GEMM peak.
            flops = {"fdq": {n: gflop_per_update(steps[variants[0]][n]) for n in names}}
            if worker:
                flops["d3rlpy"] = {n: worker.gflop_per_update(n) for n in names}
            peak = {"float32": gemm_peak_gflops(torch.float32, device=device),
                    "bfloat16": gemm_peak_gflops(torch.bfloat16, device=device)}
            # The CPU profile's self times say nothing of GPU kernels: left out there.
            split = {} if on_gpu else \
                {v: {n: time_split(steps[v][n], updates=2 if args.quick else 20) for n in names} for v in variants}
        finally:
            if worker:
                worker.close()

    rows: dict[str, dict[str, Any]] = {}
    for n in names:
        row: dict[str, Any] = {}
        if d3[n]:
            row.update({"d3rlpy": summarize(d3[n]), "d3rlpy_samples": d3[n], "d3rlpy_cpu": summarize(d3_cpu[n])})
        for v in variants:
            row[v] = summarize(fdq[v][n])
            row[v + "_samples"] = fdq[v][n]
            row[v + "_cpu"] = summarize(fdq_cpu[v][n])
            if d3[n]:
                row[v + "_vs_d3rlpy"] = summarize([a / b for a, b in zip(fdq[v][n], d3[n], strict=True)])
                row[v + "_vs_d3rlpy_cpu"] = summarize([a / b for a, b in zip(fdq_cpu[v][n], d3_cpu[n], strict=True)])
        rows[n] = row
    pretrain = {v: summarize(fdq[v]["pretrain"]) for v in variants}
    pretrain_vs_td3_bc = {}
    if "td3_bc" in names:
        pretrain_vs_td3_bc = {v: summarize([a / b for a, b in zip(fdq[v]["pretrain"], fdq[v]["td3_bc"], strict=True)])
                              for v in variants}

    threads = torch.get_num_threads()
    print(f"updates/s: batch {args.batch_size}, hidden {args.hidden}, obs {args.obs_dim}, act {args.act_dim}, "
          f"{threads} thread(s) each side, median of {args.rounds} interleaved round(s)"
          + (f", fdq overrides {overrides}" if overrides else ""))
    header = f"{'algorithm':<10} {'d3rlpy':>8}"
    for v in variants:
        header += f" {v:>9} {'x d3rlpy (range)':>20} {'cpu-s x':>8}"
    print(header)
    for n in names:
        row = rows[n]
        line = f"{n:<10} {row['d3rlpy']['median'] if 'd3rlpy' in row else float('nan'):>8.1f}"
        for v in variants:
            ratio = row.get(v + "_vs_d3rlpy")
            text = f"{ratio['median']:.2f}x ({ratio['min']:.2f}-{ratio['max']:.2f})" if ratio else "-"
            cpu = row.get(v + "_vs_d3rlpy_cpu")
            cpu_text = f"{cpu['median']:.2f}x" if cpu else "-"
            line += f" {row[v]['median']:>9.1f} {text:>20} {cpu_text:>8}"
        print(line)
    line = f"{'pretrain':<10} {'-':>8}"
    for v in variants:
        vs = pretrain_vs_td3_bc.get(v)
        text = f"{vs['median']:.2f}x TD3+BC upd" if vs else ""
        line += f" {pretrain[v]['median']:>9.1f} {text:>20} {'':>8}"
    print(line + "   (forward-dynamics pretraining steps/s)")

    # The ceiling: every FLOP at the GEMM peak. fdq cannot beat d3rlpy by more than ceiling / d3rlpy
    # without doing fewer FLOPs (another algorithm or config).
    roofline: dict[str, dict[str, float]] = {}
    print(f"roofline: 256^3 GEMM peak {peak['float32']:.0f} GFLOP/s float32, {peak['bfloat16']:.0f} bfloat16 "
          f"({threads} thread(s)); ceiling = peak / GFLOP per update")
    print(f"{'algorithm':<10} {'GFLOP/upd':>9} {'d3rlpy':>7} {'fdq GFLOP/s':>11} {'ceiling/s':>9} "
          f"{'ceil x d3rlpy':>13} {'bf16 ceil x':>11} {'fdq/ceil':>8}")
    for n in names:
        g = flops["fdq"][n]
        entry = {"gflop_per_update": g, "fdq_gflop_per_s": g * rows[n][variants[0]]["median"],
                 "ceiling_updates_per_s_float32": peak["float32"] / g,
                 "ceiling_updates_per_s_bfloat16": peak["bfloat16"] / g}
        # fdq's float32 rate as a share of the float32 ceiling (the CPU goal: >= 85%)
        entry["fdq_of_ceiling_float32"] = rows[n][variants[0]]["median"] / entry["ceiling_updates_per_s_float32"]
        d3_text = "-"
        if "d3rlpy" in flops:
            entry["d3rlpy_gflop_per_update"] = flops["d3rlpy"][n]
            d3_text = f"{flops['d3rlpy'][n]:.2f}"
        if "d3rlpy" in rows[n]:
            entry["ceiling_vs_d3rlpy_float32"] = entry["ceiling_updates_per_s_float32"] / rows[n]["d3rlpy"]["median"]
            entry["ceiling_vs_d3rlpy_bfloat16"] = entry["ceiling_updates_per_s_bfloat16"] / rows[n]["d3rlpy"]["median"]
        roofline[n] = entry
        print(f"{n:<10} {g:>9.2f} {d3_text:>7} {entry['fdq_gflop_per_s']:>11.1f} "
              f"{entry['ceiling_updates_per_s_float32']:>9.1f} "
              f"{entry.get('ceiling_vs_d3rlpy_float32', float('nan')):>12.2f}x "
              f"{entry.get('ceiling_vs_d3rlpy_bfloat16', float('nan')):>10.2f}x "
              f"{entry['fdq_of_ceiling_float32']:>8.0%}")

    # Where an update's time goes, against the time per update each goal allows (goal x d3rlpy's rate).
    if split:
        print("time per update, profiled: GEMMs (bmm/baddbmm/mm/addmm self time) and the rest, against the goal's budget")
        print(f"{'algorithm':<10} {'variant':<9} {'ms/upd':>7} {'GEMM ms':>8} {'rest ms':>8} {'goal':>5} {'budget ms':>9}")
    for n in names:
        for v in variants if split else []:
            entry = split[v][n]
            entry["rest_ms_per_update"] = entry["ms_per_update"] - entry["matmul_ms_per_update"]
            budget = float("nan")
            if n in goals and "d3rlpy" in rows[n]:
                budget = 1e3 / (goals[n] * rows[n]["d3rlpy"]["median"])
                entry.update({"goal_vs_d3rlpy": goals[n], "goal_budget_ms_per_update": budget})
            goal = f"{goals[n]:g}x" if n in goals else "-"
            print(f"{n:<10} {v:<9} {entry['ms_per_update']:>7.2f} {entry['matmul_ms_per_update']:>8.2f} "
                  f"{entry['rest_ms_per_update']:>8.2f} {goal:>5} {budget:>9.2f}")
    # Each goal in one line: the measured ratio (median of rounds) over the target.
    for n in names:
        for v in variants:
            ratio = rows[n].get(f"{v}_vs_d3rlpy")
            if n in goals and ratio:
                print(f"goal {n}: {v} {ratio['median']:.2f}x d3rlpy on {device_name(device)}, target "
                      f"{goals[n]:g}x: {ratio['median'] / goals[n]:.0%} of it")

    out = Path(args.out)
    atomic_write_text(out, json.dumps({
        "benchmark": "training",
        "gemm_peak_gflops": peak,
        "roofline": roofline,
        "time_split": split,
        # No machine paths in the results: the dataset by file name only, the output path left out.
        "settings": {**{k: v for k, v in vars(args).items() if k not in ("d3rlpy_python", "out", "dataset")},
                     "dataset": Path(args.dataset).name if args.dataset else f"synthetic ({args.size} transitions)",
                     "threads_used": threads,
                     "fdq_overrides": overrides, "variants": {v: {**VARIANTS[v], **overrides} for v in variants}, "torch": torch.__version__, "python": platform.python_version(),
                     "machine": platform.machine(), "cpus": os.cpu_count(), "device": device_name(device),
                     "load_average": os.getloadavg(), "d3rlpy": worker.info if worker else None},
        "algorithms": rows,
        "pretrain_steps_per_s": pretrain,
        "pretrain_vs_td3_bc_update": pretrain_vs_td3_bc,
    }, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
