"""fdq beside robomimic 0.3.0, trained on the same file and evaluated on the same seeded episodes.

Both libraries train on one robomimic-layout file (make_dataset.py: the MG recipe on fdq's sim) for the
same number of gradient steps, batch size and seeds; fdq with `fdq-train` (its defaults, vanilla: no
pretraining, unless a variant says otherwise), robomimic with its template config per algorithm
(robomimic_worker.py, in robomimic's own venv). Every final policy then runs the same 30 episodes
(evaluation seed 1000: another cube and other initial states than the data's seed 7) in fdq's sim,
in-process (fdq_ros.sim.rollout.evaluate_policy_fn); robomimic's policy is served by its worker over
a pipe, its observation split into robomimic's keys by the task spec's `robomimic` block.

Resumable: every run writes ROOT/<lib>/<algo>[-<variant>]/seed<S>/result.json when evaluated; a rerun
of the same command skips finished runs and redoes unfinished ones.

    python benchmarks/robomimic/bench_robomimic.py run --data DATA/lift_mg_robomimic.hdf5 --root DATA/side \
        --libs robomimic,fdq --algos bc,bcq,td3_bc,iql --seeds 0,1,2
    python benchmarks/robomimic/bench_robomimic.py run ... --libs fdq --algos bcq --variant kl1 \
        --fdq-args "--set kl_weight=1.0"
    python benchmarks/robomimic/bench_robomimic.py report --root DATA/side --out benchmarks/results/robomimic
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.precision import cpu_name

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
EVAL_SEED = 1000  # never a training or collection seed
ROBOMIMIC_PYTHON = os.environ.get("FDQ_ROBOMIMIC_PYTHON", str(ROOT / ".venv-robomimic" / "bin" / "python"))


class RobomimicPolicy:
    """A robomimic checkpoint as a policy function: robomimic_worker.py serve, one JSON line per step."""

    def __init__(self, checkpoint: Path, seed: int, task: str = "lift") -> None:
        from fdq_core.data.robomimic_spec import load_spec_layout

        self.columns = load_spec_layout(task).robomimic_columns
        self.proc = subprocess.Popen(
            [ROBOMIMIC_PYTHON, str(HERE / "robomimic_worker.py"), "serve", "--checkpoint", str(checkpoint),
             "--seed", str(seed)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def _ask(self, request: dict[str, Any]) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("robomimic worker ended; run it by hand to see why")
        return json.loads(line)

    def reset(self) -> None:
        self._ask({"reset": True})

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        request = {"obs": {k: obs[c].tolist() for k, c in self.columns.items()}}
        return np.asarray(self._ask(request)["action"])

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)


def evaluate(policy_fn: Callable[[np.ndarray], np.ndarray], episodes: int, reset: Callable[[], None] | None = None,
             task: str = "lift") -> dict[str, Any]:
    """`episodes` seeded episodes in fdq's sim, one at a time (so a stateful policy is reset between)."""
    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.sim.rollout import evaluate_policy_fn
    from fdq_ros.spec.task_spec import load_task_spec

    spec = load_task_spec(task)
    arm = RobosuiteArm(spec, seed=EVAL_SEED)
    per_episode = []
    try:
        for k in range(episodes):
            if reset is not None:
                reset()
            out = evaluate_policy_fn(policy_fn, spec, 1, EVAL_SEED, first_episode=k, arm=arm)
            per_episode += out["per_episode"]
    finally:
        arm.close()
    successes = sum(bool(e["success"]) for e in per_episode)
    return {"episodes": len(per_episode), "successes": successes, "success_rate": successes / len(per_episode),
            "length_mean": float(np.mean([e["length"] for e in per_episode])), "eval_seed": EVAL_SEED}


def data_hash(path: str | Path) -> str:
    """The dataset file's sha256: runs of one table must share it (a dataset regenerated on another
    CPU model can differ slightly: robosuite's trajectories are not bit-stable across machines)."""
    from fdq_core.data.hdf5 import file_sha256

    return file_sha256(path)


def run_dir(root: Path, lib: str, algo: str, variant: str, seed: int) -> Path:
    return root / lib / (f"{algo}-{variant}" if variant else algo) / f"seed{seed}"


def train_fdq(data: Path, out: Path, algo: str, seed: int, steps: int, batch: int, extra: list[str]) -> float:
    beside = Path(sys.executable).with_name("fdq-train")  # this venv's, activated or not
    cmd = [str(beside) if beside.exists() else "fdq-train", "--dataset", str(data), "--out", str(out / "run"), "--algo", algo, "--steps", str(steps),
           "--batch-size", str(batch), "--seed", str(seed), "--pretrain-rate", "0", "--num-threads", "1",
           "--no-progress", "--no-monitor", "--log-interval", "1000", *extra]
    t0 = time.perf_counter()
    with open(out / "train.log", "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)
    return time.perf_counter() - t0


def train_robomimic(data: Path, out: Path, algo: str, seed: int, steps: int, batch: int) -> float:
    cmd = [ROBOMIMIC_PYTHON, str(HERE / "robomimic_worker.py"), "train", "--algo", algo, "--data", str(data),
           "--steps", str(steps), "--batch", str(batch), "--seed", str(seed), "--out", str(out / "run")]
    t0 = time.perf_counter()
    with open(out / "train.log", "w") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT,
                       env={**os.environ, "TQDM_DISABLE": "1"})
    return time.perf_counter() - t0


def one_run(args: argparse.Namespace, lib: str, algo: str, seed: int) -> dict[str, Any]:
    out = run_dir(Path(args.root), lib, algo, args.variant, seed)
    result_path = out / "result.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    out.mkdir(parents=True, exist_ok=True)
    extra = shlex.split(args.fdq_args)
    final = out / "run" / ("policy.pt2" if lib == "fdq" else "model.pth")
    train_s = None
    if not final.exists():
        print(f"[side-by-side] train {lib} {algo} {args.variant or ''} seed {seed}", flush=True)
        train_s = (train_fdq(Path(args.data), out, algo, seed, args.steps, args.batch, extra) if lib == "fdq"
                   else train_robomimic(Path(args.data), out, algo, seed, args.steps, args.batch))
    print(f"[side-by-side] evaluate {lib} {algo} {args.variant or ''} seed {seed}", flush=True)
    t0 = time.perf_counter()
    if lib == "fdq":
        from fdq_core.inference import LoadedPolicy

        loaded = LoadedPolicy(final, num_threads=1)

        def act(obs: np.ndarray) -> np.ndarray:
            loaded.obs[:] = obs
            return loaded.infer().copy()

        result = evaluate(act, args.episodes)
    else:
        served = RobomimicPolicy(final, seed)
        try:
            result = evaluate(served, args.episodes, reset=served.reset)
        finally:
            served.close()
    result.update(lib=lib, algo=algo, variant=args.variant, seed=seed, steps=args.steps, batch=args.batch,
                  fdq_args=args.fdq_args if lib == "fdq" else "", train_seconds=train_s,
                  eval_seconds=round(time.perf_counter() - t0, 1), cpu=cpu_name(), data=str(args.data),
                  data_sha256=data_hash(args.data))
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, result_path)
    print(f"[side-by-side] {lib} {algo} {args.variant or ''} seed {seed}: "
          f"{result['successes']}/{result['episodes']}", flush=True)
    return result


def cmd_deploy(args: argparse.Namespace) -> int:
    """A trained fdq BCQ run deployed another way, without retraining: its latents fixed or fresh,
    and how many. These settings act only at deployment (training decodes fresh prior samples either
    way), so the weights are the run's own and only the policy's sampling differs. The result goes
    beside the run's as variant <variant>+<tag>."""

    from fdq_core.checkpoints import read_checkpoint
    from fdq_core.data import Normalizer
    from fdq_core.inference import LoadedPolicy
    from fdq_core.training import _algo_of, export_run_policy

    root, source = Path(args.root), run_dir(Path(args.root), "fdq", "bcq", args.variant, args.seed)
    out = run_dir(root, "fdq", "bcq", f"{args.variant}+{args.tag}", args.seed)
    if (out / "result.json").exists():
        return 0
    from fdq_core.action_bounds import ActionBounds

    state = read_checkpoint(source / "run" / "checkpoint.pt")
    algo = _algo_of(state, "cpu")
    algo.actor.resample(args.samples, fresh=args.latents == "fresh")
    config = {**state["config"], "algo": {**state["config"]["algo"], "policy_latents": args.latents,
                                          "policy_samples": args.samples}}
    out.mkdir(parents=True, exist_ok=True)
    policy = export_run_policy(algo, Normalizer.from_state_dict(state["normalizer"]), config, int(state["step"]), state["export"]["metadata"],
                               ActionBounds.from_state(state["export"], algo.act_dim), out / "policy.pt2")
    loaded = LoadedPolicy(policy, num_threads=1)

    def act(obs: np.ndarray) -> np.ndarray:
        loaded.obs[:] = obs
        return loaded.infer().copy()

    t0 = time.perf_counter()
    result = evaluate(act, args.episodes)
    source_result = json.loads((source / "result.json").read_text()) if (source / "result.json").exists() else {}
    result.update(lib="fdq", algo="bcq", variant=f"{args.variant}+{args.tag}", seed=args.seed,
                  steps=source_result.get("steps"), batch=source_result.get("batch"),
                  fdq_args=f"{source_result.get('fdq_args', '')} (deployed: latents {args.latents}, {args.samples})",
                  train_seconds=None, eval_seconds=round(time.perf_counter() - t0, 1), cpu=cpu_name(),
                  data=source_result.get("data"), data_sha256=source_result.get("data_sha256", ""))
    tmp = out / "result.tmp"
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    os.replace(tmp, out / "result.json")
    print(f"[side-by-side] fdq bcq {args.variant}+{args.tag} seed {args.seed}: {result['successes']}/{result['episodes']}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    if args.variant and args.libs != "fdq":
        raise SystemExit("--variant names an fdq setting: use it with --libs fdq")
    seeds = [int(s) for s in args.seeds.split(",")]
    # Seed-major: a stopped benchmark has whole replicates.
    for seed in seeds:
        for algo in args.algos.split(","):
            for lib in args.libs.split(","):
                one_run(args, lib, algo, seed)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from fdq_core.metrics import wilson_interval

    results = [json.loads(p.read_text()) for p in sorted(Path(args.root).glob("*/*/seed*/result.json"))]
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["algo"], r["lib"], r.get("variant", "")), []).append(r)
    rows = []
    for (algo, lib, variant), rs in sorted(groups.items()):
        rs.sort(key=lambda r: r["seed"])
        rates = np.array([r["success_rate"] for r in rs])
        k, n = sum(r["successes"] for r in rs), sum(r["episodes"] for r in rs)
        lo, hi = wilson_interval(k, n)
        rows.append({"algo": algo, "lib": lib, "variant": variant, "fdq_args": rs[0].get("fdq_args", ""),
                     "seeds": [r["seed"] for r in rs], "per_seed": [f"{r['successes']}/{r['episodes']}" for r in rs],
                     "mean": float(rates.mean()), "std": float(rates.std()), "pooled": f"{k}/{n}",
                     "wilson95": [lo, hi],
                     # None for a deployment-only variant (its weights are another run's)
                     "train_seconds_mean": (float(np.mean([r["train_seconds"] for r in rs]))
                                            if all(r["train_seconds"] for r in rs) else None)})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"cpu": sorted({r["cpu"] for r in results}), "steps": sorted({r["steps"] for r in results if r["steps"]}),
            "data_sha256": sorted({r.get("data_sha256", "") for r in results}),
            "batch": sorted({r["batch"] for r in results if r["batch"]}), "eval_seed": EVAL_SEED}
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    lines = ["| algorithm | library | variant | seeds | success per seed | mean ± std (%) | pooled, 95% Wilson | "
             "train s/run |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['algo']} | {r['lib']} | {r['variant'] or '-'} | {len(r['seeds'])} | "
                     f"{', '.join(r['per_seed'])} | {100 * r['mean']:.1f} ± {100 * r['std']:.1f} | "
                     f"{r['pooled']} [{100 * r['wilson95'][0]:.0f}, {100 * r['wilson95'][1]:.0f}] | "
                     + ("- (deployment only) |" if r["train_seconds_mean"] is None else f"{r['train_seconds_mean']:.0f} |"))
    table = "\n".join(lines) + "\n"
    (out / "results.md").write_text(f"CPU: {', '.join(meta['cpu'])}; steps {meta['steps']}, batch {meta['batch']}, "
                                    f"evaluation seed {EVAL_SEED}; dataset sha256 {', '.join(meta['data_sha256'])}"
                                    f"\n\n{table}")
    print(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--data", required=True, help="robomimic-layout file (make_dataset.py)")
    r.add_argument("--root", required=True, help="where runs and their results go")
    r.add_argument("--libs", default="robomimic,fdq")
    r.add_argument("--algos", default="bc,bcq,td3_bc,iql")
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--steps", type=int, default=20000)
    r.add_argument("--batch", type=int, default=256)
    r.add_argument("--episodes", type=int, default=30)
    r.add_argument("--variant", default="", help="name of an fdq variant (its runs go to <algo>-<variant>)")
    r.add_argument("--fdq-args", default="", help="extra fdq-train arguments of the variant")
    r.set_defaults(func=cmd_run)
    d = sub.add_parser("deploy", help="evaluate a trained fdq BCQ run with other deployment latents")
    d.add_argument("--root", required=True)
    d.add_argument("--variant", required=True, help="the trained run's variant")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--latents", choices=("fixed", "fresh"), required=True)
    d.add_argument("--samples", type=int, default=100)
    d.add_argument("--tag", required=True, help="name of this deployment (the result's variant: <variant>+<tag>)")
    d.add_argument("--episodes", type=int, default=30)
    d.set_defaults(func=cmd_deploy)
    s = sub.add_parser("report")
    s.add_argument("--root", required=True)
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_report)
    args = p.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
