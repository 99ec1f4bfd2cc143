"""Run every benchmark script (benchmarks/bench_*.py), one after another, each in its own process.

Each script prints its table and writes its JSON; a failing script is reported and the others still
run (the exit status is non-zero if any failed).

    python -m benchmarks.run_all                 # full runs, JSON under benchmarks/results/
    python -m benchmarks.run_all --quick         # smoke runs (seconds each), JSON to a temporary folder
    python -m benchmarks.run_all --only training,updates

`make bench` runs the first, after setting up the d3rlpy venv that bench_training and
bench_seed_batching compare against (scripts/venv.sh --with-d3rlpy; or FDQ_D3RLPY_PYTHON).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

# Short settings for scripts that have no --quick option of their own.
QUICK_ARGS: dict[str, list[str]] = {
    "bench_converter": ["--steps", "500", "--rounds", "1"],
    "bench_sim_arm": ["--steps", "20", "--rounds", "1", "--horizon", "20"],
    "bench_policy_latency": ["--rounds", "1", "--iters", "30"],
    "bench_inference_backends": ["--rounds", "1", "--calls", "5"],
    "bench_ensemble": ["--rounds", "1", "--steps", "5"],
    "bench_updates": ["--rounds", "1", "--seconds", "0.2"],
}


def scripts() -> list[str]:
    return sorted(p.stem for p in HERE.glob("bench_*.py"))


def command(name: str, quick: bool, out_dir: Path) -> list[str]:
    cmd = [sys.executable, "-m", f"benchmarks.{name}"]
    source = (HERE / f"{name}.py").read_text()
    if quick:
        cmd += ["--quick"] if '"--quick"' in source else QUICK_ARGS.get(name, [])
    if '"--out"' in source:
        cmd += ["--out", str(out_dir / f"{name.removeprefix('bench_')}.json")]
    return cmd


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny runs that check the scripts work, not timings")
    p.add_argument("--only", default="", help="comma-separated names (training, converter, ...); default all")
    p.add_argument("--out-dir", default="", help="where the JSON goes (default: benchmarks/results, or a "
                   "temporary folder with --quick)")
    p.add_argument("--list", action="store_true", help="print the commands and exit")
    args = p.parse_args(argv)
    wanted = {n if n.startswith("bench_") else f"bench_{n}" for n in args.only.split(",") if n}
    names = [n for n in scripts() if not wanted or n in wanted]
    unknown = wanted - set(names)
    if unknown:
        print(f"no such benchmark(s): {sorted(unknown)}; have {scripts()}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="fdq-bench-") as tmp:
        out_dir = Path(args.out_dir) if args.out_dir else (Path(tmp) if args.quick else RESULTS)
        out_dir.mkdir(parents=True, exist_ok=True)
        if args.list:
            for n in names:
                print(" ".join(command(n, args.quick, out_dir)))
            return 0
        status: dict[str, str] = {}
        for n in names:
            cmd = command(n, args.quick, out_dir)
            print(f"\n=== {n}: {' '.join(cmd[1:])}", flush=True)
            start = time.perf_counter()
            rc = subprocess.run(cmd, cwd=HERE.parent).returncode
            status[n] = f"{'ok' if rc == 0 else f'FAILED (exit {rc})'} in {time.perf_counter() - start:.0f} s"
        print("\n=== summary" + ("" if args.out_dir or not args.quick else " (quick: JSON not kept)"))
        for n, s in status.items():
            print(f"{n:<24} {s}")
        if not args.quick or args.out_dir:
            print(f"results in {out_dir}")
        return 0 if all(s.startswith("ok") for s in status.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
