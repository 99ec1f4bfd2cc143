"""The side-by-side benchmark's dataset: robomimic's mixed-quality ("MG") recipe on fdq's sim, written
in robomimic's layout, so that robomimic and fdq train on the same file.

The scripted expert with Gaussian action noise at 5 levels (60 episodes each by default), rolled out
in-process with the sim arm's seeding and observation assembly (fdq_ros.sim: the same messages the
sim arm node publishes and the same observation the policy node and the in-process evaluator build),
sparse success reward, episodes ending at success or at the horizon. The file is the spec's layout
mapped onto robomimic's keys (fdq_core.data.robomimic_spec.write_robomimic); `fdq-train` reads it back
onto the spec (data.attrs env_args names robosuite's Lift).

    python benchmarks/robomimic/make_dataset.py --out DATA/lift_mg_robomimic.hdf5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from fdq_core.data import TransitionDataset
from fdq_core.data.robomimic_spec import load_spec_layout, write_robomimic

LEVELS = (2.0, 1.0, 0.6, 0.3, 0.1)  # noise sigma per level, the Lift study's
SEED = 7  # collection seed (evaluation uses 1000: never the same episodes or cube)


def collect(task: str, levels: tuple[float, ...], per_level: int, seed: int) -> tuple[TransitionDataset, list[dict]]:
    """Roll the noisy expert out; returns the transitions and a per-level table."""
    from fdq_ros.sim.arm import TASK_STATE, RobosuiteArm, state_messages
    from fdq_ros.sim.experts import NoisyPolicy, behaviour_rng, level_of, make_expert
    from fdq_ros.spec.observation import ObservationReader
    from fdq_ros.spec.task_spec import load_task_spec

    spec = load_task_spec(task)
    arm = RobosuiteArm(spec, seed=seed)
    extractor = ObservationReader(spec)
    topics = (*spec.observation_topics, TASK_STATE)
    slices = list(spec.feature_slices.items())
    policy = NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high)
    dt_ns = int(round(1e9 / arm.control_rate_hz))
    cols: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards", "next_observations",
                                             "terminals", "timeouts")}
    table = {s: [0, 0, 0] for s in levels}  # episodes, successes, steps
    tick = 0

    def observe(s: object, episode: int) -> np.ndarray:
        """The observation of a state as the sim arm node publishes it (stamps one tick apart)."""
        nonlocal tick
        tick += 1
        msgs = state_messages(s, tick * dt_ns, episode, 0, False, False, topics)
        return extractor.assemble(msgs).astype(np.float32)

    try:
        for k in range(len(levels) * per_level):
            sigma = levels[level_of(k, levels, per_level)]
            policy.reset(behaviour_rng(seed, k), sigma=sigma)
            state = arm.reset(seed, k)
            obs, step = observe(state, k), 0
            while True:
                action = policy.act({name: obs[sl] for name, sl in slices})
                state, step = arm.step(action), step + 1
                nxt = observe(state, k)
                done, timeout = state.success, (not state.success) and step >= arm.horizon
                for key, value in zip(cols, (obs, action, state.reward, nxt, done, timeout), strict=True):
                    cols[key].append(value)
                obs = nxt
                if done or timeout:
                    break
            row = table[sigma]
            row[0], row[1], row[2] = row[0] + 1, row[1] + int(state.success), row[2] + step
    finally:
        arm.close()
    dataset = TransitionDataset(**{k: np.asarray(v) for k, v in cols.items()}, feature_names=spec.feature_names)
    rows = [{"sigma": s, "episodes": e, "success_rate": ok / e, "mean_steps": n / e} for s, (e, ok, n) in table.items()]
    return dataset, rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the robomimic-layout HDF5 file to write")
    p.add_argument("--task", default="lift", help="task spec (needs a `robomimic` block)")
    p.add_argument("--episodes-per-level", type=int, default=60, help="episodes per noise level")
    p.add_argument("--levels", default=",".join(map(str, LEVELS)), help="noise sigmas, comma-separated")
    p.add_argument("--seed", type=int, default=SEED, help="collection seed (not an evaluation seed)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    levels = tuple(float(s) for s in args.levels.split(","))
    dataset, table = collect(args.task, levels, args.episodes_per_level, args.seed)
    write_robomimic(args.out, dataset, load_spec_layout(args.task))
    summary = {"path": args.out, "transitions": len(dataset), "episodes": int((dataset.terminals | dataset.timeouts).sum()),
               "successes": int(dataset.terminals.sum()), "seed": args.seed, "levels": table,
               "seconds": round(time.perf_counter() - t0, 1)}
    Path(args.out).with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
