"""The cell job (`make cell`): the whole loop on the sim arm's cell profile, as on a real cell.

make main's loop with a cell's interfaces in place of the /fdq/* topics (issue 37): a 100 Hz driver, a
15 Hz object tracker 40 ms late with dropped frames, a one-shot /task/done, the arm and the gripper
commanded on topics of their own, one bag per episode (fdq_ros/nodes/sim_cell.py). bags/cell_lift/
(shipped; collected here once if a part is missing: the same episodes, seeds and noise levels as
bags/lift_mg_{a,b}) -> fdq-inspect on the folder (a draft spec, its roles compared with the spec's) ->
fdq-convert with config/cell_lift.yaml -> vanilla and forward-dynamics pretrained IQL at make main's
budget, side by side -> each policy deployed over the split topics on the cell for 50 seeded
episodes -> make main's table (success with a 95% Wilson interval, final and best side by side),
runs/cell/cell_job.json and runs/cell/comparison.png.

    make cell
    python -m fdq_experiments.cell_job --seed 1 --out runs/cell_seed1

Why config/cell_lift.yaml and not fdq-inspect's draft: the draft names the roles (it is compared with
the spec, role by role, and printed), but its observation is the raw driver state and its env is
none, so a policy trained on it could not be deployed on the simulator; the spec keeps make main's
19 features, so the two jobs compare. The learning-curve points ("best of training") run in-process
on the ideal simulator of config/lift.yaml (the same 19 features, no tracker delay): a cell spec's
topics have no in-process stand-in, and main_job builds its curve evaluator from the task.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from fdq_core.atomic import atomic_write_text
from fdq_core.errors import run_tool
from fdq_experiments import main_job
from fdq_experiments.main_job import (
    RUN_NAMES,
    MainConfig,
    format_table,
    plot_comparison,
)
from fdq_ros.convert.converter import convert_bags
from fdq_ros.nodes.runtime import interrupt_on_signals
from fdq_ros.sim.rollout import make_sim_evaluator
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec

REPO_ROOT = Path(__file__).resolve().parents[1]
CELL_BAGS = REPO_ROOT / "bags" / "cell_lift"
# (folder, seed, first episode, sigma): bags/lift_mg_a is seed 1 at sigma 2.0, 0.3, 0.1 and lift_mg_b
# seed 2 at 1.0, 0.6, 50 episodes each (bags/README.md); one part per level, so a collection resumes
PARTS = (("a_sigma2.0", 1, 0, 2.0), ("a_sigma0.3", 1, 50, 0.3), ("a_sigma0.1", 1, 100, 0.1),
         ("b_sigma1.0", 2, 0, 1.0), ("b_sigma0.6", 2, 50, 0.6))
EPISODES_PER_PART = 50
CURVE_TASK = "lift"  # the learning-curve points' in-process simulator (module docstring)
# make main on the 2-core AMD EPYC, seed 0, 50 episodes over topics (results/main_job/README.md)
MAIN_REFERENCE = {"vanilla": 0.66, "pretrained": 0.84}
GOAL_S = 15 * 60


@dataclass
class CellConfig:
    """The cell job's settings; each is a flag of `python -m fdq_experiments.cell_job`."""

    bags: str = str(CELL_BAGS)  # the cell-shaped folder: one sub-folder per part, one bag per episode in each
    task: str = "cell_lift"  # task spec the folder is converted with, and the policies deployed on
    steps: int = 20_000  # gradient steps per run, pretraining included (make main's budget)
    pretrain_rate: float = 0.1  # share of the pretrained run's budget spent on forward-dynamics pretraining
    seed: int = 0  # training seed of both runs
    episodes: int = 50  # closed-loop evaluation episodes over the cell's topics, per run
    eval_seed: int = 1000  # evaluation seed (never a training seed): both runs see the same episodes
    curve_points: int = 4  # learning-curve points (in-process, the ideal sim), the last being the final over topics
    curve_episodes: int = 10  # episodes per learning-curve point
    inspect: bool = True  # run fdq-inspect on the folder (beside the conversion) and compare its draft's roles
    collect_missing: bool = True  # collect a missing part of the folder (two collectors side by side)
    domain_id: int = -1  # ROS domain of the first run's evaluation, the second takes the next (-1: ROS_DOMAIN_ID)
    out: str = "runs/cell"  # output directory (an unfinished run resumes from its checkpoints)
    progress: bool = True  # progress bars on a terminal, a line every few seconds otherwise

    def main_config(self) -> MainConfig:
        """make main's settings with this job's data, budget and output (main_job trains and evaluates)."""
        return MainConfig(bags=[str(p) for p in part_folders(Path(self.bags))], task=self.task, steps=self.steps,
                          pretrain_rate=self.pretrain_rate, seed=self.seed, episodes=self.episodes,
                          eval_seed=self.eval_seed, curve_points=self.curve_points,
                          curve_episodes=self.curve_episodes, domain_id=self.domain_id, out=self.out,
                          progress=self.progress)


def part_folders(root: Path) -> list[Path]:
    return [root / name for name, *_rest in PARTS]


def collect_missing(root: Path, task: str) -> float:
    """Collect the parts not in `root` yet, two collectors side by side (one per core); the seconds taken."""
    missing = [p for p in PARTS if not (root / p[0]).is_dir()]
    if not missing:
        return 0.0
    t0 = time.monotonic()
    lanes = [[p for p in missing if p[0].startswith(lane)] for lane in ("a", "b")]
    print(f"fdq-cell: collecting {len(missing)} missing part(s) of {root} ({EPISODES_PER_PART} episodes each)",
          flush=True)
    root.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([sys.executable, "-c", _LANE, str(root), task, json.dumps(lane), str(k)])
             for k, lane in enumerate(lanes) if lane]
    codes = [p.wait() for p in procs]
    if any(codes):
        raise RuntimeError(f"a collector failed (exit codes {codes}); see the fdq-collect output above")
    return time.monotonic() - t0


# One lane of parts, in a child interpreter on its own ROS domain (fdq-collect per part; domains 215-232
# are valid on Linux and apart from the 0-101 the tests and the evaluations use).
_LANE = """
import json, os, subprocess, sys
root, task, lane, k = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), int(sys.argv[4])
base = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
env = dict(os.environ, ROS_DOMAIN_ID=str(215 + 2 * (base % 8) + k))  # 215..230: valid, apart from 0..101
for name, seed, first, sigma in lane:
    subprocess.run([sys.executable, "-m", "fdq_ros.tools.collect", "--task", task, "--episodes-per-level",
                    "EPISODES", "--levels", str(sigma), "--seed", str(seed), "--first-episode", str(first),
                    "--no-index", "--quiet", "--out", os.path.join(root, name)], env=env, check=True)
""".replace("EPISODES", str(EPISODES_PER_PART))


def start_inspect(folders: Sequence[Path], out: Path) -> subprocess.Popen:
    """fdq-inspect on the folder in a child process (one core; the conversion takes the other)."""
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "inspect.txt").open("w")
    return subprocess.Popen([sys.executable, "-m", "fdq_ros.convert.inspect", *map(str, folders), "--name",
                             "cell_lift_draft", "--spec-out", str(out / "draft.yaml")],
                            stdout=log, stderr=subprocess.STDOUT)


def _children_cpu_s() -> float:
    """CPU seconds of the child processes waited for so far (fdq-inspect, the collectors)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def compare_roles(draft_path: Path, spec: TaskSpec) -> dict[str, Any]:
    """The draft's roles next to the spec's: command parts (topic, type, bounds), success, episode source."""
    draft = yaml.safe_load(draft_path.read_text())
    parts = draft.get("command") or []
    parts = parts if isinstance(parts, list) else [parts]
    got = [(p.get("topic"), p.get("type")) for p in parts]
    want = [(p.topic, p.type) for p in spec.command.parts]
    success = (draft.get("success") or {}).get("topic")
    episode = (draft.get("episode") or {}).get("source")
    return {
        "command_parts": {"draft": got, "spec": want, "same": got == want},
        "success": {"draft": success, "spec": spec.success.topic, "same": success == spec.success.topic},
        "episode_source": {"draft": episode, "spec": "bag", "same": episode == "bag"},
        "observation_topics": sorted({o.get("topic") for o in draft.get("observation", []) if o.get("topic")}),
        "draft_env": draft.get("env"),
    }


class _CpuTimes:
    """The events queue of one run, adding the run's CPU seconds (training, evaluation) to its row: on a
    shared machine the wall times say how busy it was, the CPU times what the job costs."""

    def __init__(self, events: Any) -> None:
        self.events, self.t0 = events, time.process_time()
        self.train_cpu_s: float | None = None

    def put(self, item: tuple[str, str, Any]) -> None:
        kind, _run, payload = item
        if kind == "progress" and payload.get("stage") == "evaluate" and self.train_cpu_s is None:
            self.train_cpu_s = time.process_time() - self.t0
        if kind == "done":
            payload.update(train_cpu_s=self.train_cpu_s, cpu_s=time.process_time() - self.t0)
        self.events.put(item)


def _run_cell_one(config: MainConfig, run: str, index: int, dataset_path: str, events: Any) -> None:
    """main_job's run (train, then evaluate over topics: the cell profile, as the spec is a cell's) in its
    own process, its learning-curve points on the ideal sim of CURVE_TASK (module docstring)."""
    main_job.make_sim_evaluator = lambda _spec, **kw: make_sim_evaluator(CURVE_TASK, **kw)
    main_job._run_one(config, run, index, dataset_path, _CpuTimes(events))


def run_job(c: CellConfig) -> int:
    """Collect what is missing, inspect beside the conversion, train and deploy both runs, tabulate."""
    t_job = time.perf_counter()
    spec, curve_spec = load_task_spec(c.task), load_task_spec(CURVE_TASK)
    mc = c.main_config()
    if c.curve_points and curve_spec.feature_names != spec.feature_names:
        raise ValueError(f"--curve-points: {CURVE_TASK}'s features are not {c.task}'s: use --curve-points 0")
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {"collect_s": collect_missing(Path(c.bags), c.task) if c.collect_missing else 0.0}
    folders = part_folders(Path(c.bags))
    t0, cpu0, children0 = time.perf_counter(), time.process_time(), _children_cpu_s()
    inspect = start_inspect(folders, out) if c.inspect else None
    report = convert_bags(folders, spec, out / "dataset.hdf5", progress=False)
    timings["convert_s"], timings["convert_cpu_s"] = time.perf_counter() - t0, time.process_time() - cpu0
    text = report.format()
    atomic_write_text(out / "convert.txt", text + "\n")  # per bag and topic; the totals are printed
    print("\n".join(line for line in text.splitlines() if not line.startswith(("    ", "  /")))
          + f"\n  (per bag: {out / 'convert.txt'})", flush=True)
    roles = None
    if inspect is not None:
        code = inspect.wait()
        timings["inspect_s"] = time.perf_counter() - t0
        timings["inspect_cpu_s"] = _children_cpu_s() - children0
        roles = compare_roles(out / "draft.yaml", spec) if code == 0 else {"error": f"fdq-inspect exit {code}"}
        print(f"fdq-inspect ({timings['inspect_s']:.0f} s, beside the conversion; {out / 'inspect.txt'}, draft "
              f"{out / 'draft.yaml'}): " + json.dumps(roles), flush=True)
    print(f"fdq-cell: training vanilla and pretrained (iql, {c.steps} steps, seed {c.seed}) side by side, then "
          f"deploying both on the sim cell over the split topics", flush=True)
    rows, errors = main_job.run_both(mc, out / "dataset.hdf5", _run_cell_one, prefix="fdq-cell")
    timings["wall_s"] = time.perf_counter() - t_job
    return _summarise(c, mc, spec, out, report, roles, rows, errors, timings)


def _summarise(c: CellConfig, mc: MainConfig, spec: TaskSpec, out: Path, report: Any, roles: Any,
               rows: dict[str, dict], errors: dict[str, str], timings: dict[str, float]) -> int:
    """The table, cell_job.json and the figure; 0, or 1 if a run failed."""
    for run, why in errors.items():
        print(f"fdq-cell: the {run} run failed: {why}", file=sys.stderr)
    title = f"{spec.name} (sim cell), iql, {c.steps} steps, seed {c.seed}, {report.kept} transitions"
    plot = plot_comparison(rows, out / "comparison.png", title) if rows else None
    verdict = None
    if "pretrained" in rows:
        gap = 100 * (rows["pretrained"]["success_rate"] - MAIN_REFERENCE["pretrained"])
        verdict = {"pretrained_minus_main_points": gap, "within_10_points": abs(gap) <= 10.0}
    summary = {"config": asdict(c), "main_config": asdict(mc), "task": spec.name, "transitions": report.kept,
               "conversion": {"kept": report.kept, "dropped": report.dropped, "episodes": report.episodes,
                              "successes": report.successes},
               "inspect_roles": roles, "rows": [rows[r] for r in RUN_NAMES if r in rows], "errors": errors,
               "timings": timings, "make_main_reference": MAIN_REFERENCE, "verdict": verdict,
               "plot": str(plot) if plot else None,
               "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write_text(out / "cell_job.json", json.dumps(summary, indent=2, default=main_job._json_default) + "\n")
    print()
    print(f"task {spec.name} (sim cell profile) | iql | {c.steps} gradient steps per run | seed {c.seed} | "
          f"{report.kept} transitions | evaluation: policy node -> sim cell over the split topics, "
          f"{c.episodes} episodes of seed {c.eval_seed}")
    print(format_table(rows).replace("best of training (in-process)", "best of training (in-process, ideal sim)"))
    ref = ", ".join(f"{k} {100 * v:.0f}%" for k, v in MAIN_REFERENCE.items())
    if verdict is not None:
        print(f"make main (same budget, AMD EPYC, seed 0): {ref}; pretrained here minus make main's: "
              f"{verdict['pretrained_minus_main_points']:+.0f} points "
              f"({'within' if verdict['within_10_points'] else 'NOT within'} 10)")
    wall = timings["wall_s"]
    print(f"wall time {wall:.0f} s ({wall / 60:.1f} min; goal {GOAL_S / 60:.0f} min: "
          f"{'met' if wall <= GOAL_S else 'NOT met'}); " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()))
    cpu: dict[str, float] = {r: float(rows[r]["cpu_s"]) for r in RUN_NAMES if rows.get(r, {}).get("cpu_s") is not None}
    if cpu:
        serial = max(timings.get("convert_cpu_s", 0.0), timings.get("inspect_cpu_s", 0.0))
        print(f"CPU seconds (what the job costs, whatever else ran): convert {timings.get('convert_cpu_s', 0):.0f}, "
              f"inspect {timings.get('inspect_cpu_s', 0):.0f}, " + ", ".join(
                  f"{r} {v:.0f} (training {rows[r].get('train_cpu_s') or 0:.0f})" for r, v in cpu.items())
              + f"; one core each, idle: about {serial + max(cpu.values()):.0f} s")
    print(f"summary: {out / 'cell_job.json'}" + (f", figure: {plot}" if plot else ""))
    return 1 if errors else 0


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from fdq_core.config_cli import add_config_arguments, config_from_args

    parser = argparse.ArgumentParser(prog="fdq-cell", description=__doc__.split("\n\n")[0])
    add_config_arguments(parser, CellConfig)
    args = parser.parse_args(argv)

    def body() -> int:
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown): exit 130 / 143
            return run_job(config_from_args(CellConfig, args))

    return run_tool("fdq-cell", body, lambda: f"what is in {args.out} kept: run the same command again to resume")


if __name__ == "__main__":
    import os

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
