"""fdq-collect: N episodes per noise level of sim arm + behaviour + recorder into one rosbag2 bag.

Why one process, one executor (fdq_ros.nodes.runtime.make_executor): lock-step over real topics is deterministic and as
fast as the simulator; the data still goes through the same publishers, QoS, stamps and recorder a
real robot run would. The bag appears under --out only when complete (written in a temporary
directory next to it, then renamed); an episodes.json next to metadata.yaml lists per-episode
noise level, success and length.

    fdq-collect --task lift --episodes-per-level 8 --out data/lift_mg_small

A cell spec (a command of several parts: config/cell_lift.yaml) is collected on the sim arm's cell
profile (fdq_ros/nodes/sim_cell.py): the policy node drives the scripted expert on sim time over the
cell's topics, the recorder writes one bag per episode into the --out folder (`collect_cell`).

    fdq-collect --task cell_lift --episodes-per-level 50 --levels 0.3 --seed 1 --first-episode 50 --no-index --out x
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.atomic import atomic_dir, atomic_write_text
from fdq_core.config_cli import add_config_arguments, check_finite, config_from_args
from fdq_core.errors import run_tool
from fdq_core.progress import progress_bar
from fdq_ros.nodes.behavior import BehaviorConfig, BehaviorNode
from fdq_ros.nodes.recorder import RecorderConfig, RecorderError, RecorderNode
from fdq_ros.nodes.runtime import NodeGraph, interrupt_on_signals
from fdq_ros.nodes.sim_arm import SimArmConfig, SimArmNode, uses_cell_profile
from fdq_ros.nodes.sim_cell import cell_connected, cell_nodes
from fdq_ros.sim.experts import DEFAULT_LEVELS, NoisyPolicy, behaviour_rng, level_of, make_expert
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec


@dataclass
class CollectResult:
    """What a collection run produced."""

    path: Path
    episodes: list[dict[str, Any]]
    levels: list[float]
    published: dict[str, int]
    recorded: dict[str, int]
    seconds: float
    steps: int

    def success_table(self) -> list[dict[str, Any]]:
        rows = []
        for i, sigma in enumerate(self.levels):
            eps = [e for e in self.episodes if e["level"] == i]
            n = len(eps)
            rows.append({"level": i, "sigma": sigma, "episodes": n,
                         "success_rate": (sum(e["success"] for e in eps) / n) if n else float("nan"),
                         "mean_steps": (sum(e["steps"] for e in eps) / n) if n else float("nan")})
        return rows

    def format_table(self) -> str:
        lines = ["| level | sigma | episodes | success | mean steps |", "|---|---|---|---|---|"]
        for r in self.success_table():
            lines.append(f"| {r['level']} | {r['sigma']:g} | {r['episodes']} | {100 * r['success_rate']:.0f}% | "
                         f"{r['mean_steps']:.1f} |")
        return "\n".join(lines)


@dataclass
class CollectConfig:
    """One collection run (fdq-collect's flags)."""

    out: str = field(default="", metadata={"required": True})  # output bag directory (must not exist)
    task: str = "lift"  # task name (config/<task>.yaml) or spec path
    episodes_per_level: int = 8  # episodes per noise level
    # noise sigmas, run in order (empty: the task's; lift 2 1 0.6 0.3 0.1, can 1 0.8 0.6 0.45 0.3 0.1);
    # the flag also takes them comma-separated (--levels 2,1,0.6)
    levels: list[float] = field(default_factory=list)
    epsilon: float = 0.0  # probability of a uniform random action
    seed: int = 0  # run seed (episode k of seed s is reproducible)
    # index of the first episode: a part of a longer collection (--first-episode 50 --levels 0.3 runs
    # the episodes 50.. that the second level of a run with 50 per level would, identically)
    first_episode: int = 0
    horizon: int = 0  # override the spec's horizon (0: keep)
    compress: bool = True  # zstd-compress the MCAP chunks (--no-compress: uncompressed)
    # MCAP chunk and message indexes (--no-index: none, readers scan the file: the cell profile's
    # one-bag-per-episode folders are about 45% smaller so, what bags/cell_lift ships)
    index: bool = True
    json: str = ""  # also write the result summary to this JSON file
    quiet: bool = False  # no progress bar

    def __post_init__(self) -> None:
        check_finite(self)
        if self.episodes_per_level < 1 or self.first_episode < 0:
            raise ValueError(f"--episodes-per-level must be >= 1 and --first-episode >= 0, got "
                             f"{self.episodes_per_level} and {self.first_episode}")
        if not (0 <= self.epsilon <= 1) or any(v < 0 for v in self.levels) or self.horizon < 0:
            raise ValueError("--levels must be >= 0, --epsilon in [0, 1] and --horizon >= 0")


def collect(config: CollectConfig, domain_id: int | None = None, context: Any = None) -> CollectResult:
    """Run the collection in this process and return what was recorded (raises on any problem)."""

    c = config
    spec = load_task_spec(c.task)
    if uses_cell_profile(spec, None):
        return collect_cell(config, spec, domain_id, context)
    levels = list(c.levels) if c.levels else list(DEFAULT_LEVELS.get(spec.name, (0.0,)))
    episodes_per_level, seed, epsilon = c.episodes_per_level, c.seed, c.epsilon
    out = Path(c.out)
    if out.exists():
        raise RecorderError(f"{out} exists already: choose another --out or delete it")
    n_episodes = episodes_per_level * len(levels)
    t0 = time.monotonic()
    with NodeGraph(context, domain_id) as graph, atomic_dir(out) as tmp_bag:
        sim = graph.add(SimArmNode(spec, SimArmConfig(mode="lockstep", seed=seed, max_episodes=n_episodes,
                                                      horizon=c.horizon, wait_for_subscribers=0,
                                                      first_episode=c.first_episode),
                                   context=graph.context))
        behavior = graph.add(BehaviorNode(spec, BehaviorConfig(seed=seed, noise_levels=levels, epsilon=epsilon,
                                                               episodes_per_level=episodes_per_level,
                                                               first_episode=c.first_episode),
                                          context=graph.context))
        recorder = graph.add(RecorderNode(spec, RecorderConfig(out=str(tmp_bag), compress=c.compress),
                                          context=graph.context))
        try:  # the recorder is closed before the staged bag is renamed or removed
            graph.wait_for(lambda: _all_connected(sim, behavior, recorder), 20.0,
                           "nodes did not discover each other (is ROS_DOMAIN_ID shared with another run? is "
                           "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST set?)")
            sim.start()
            bar = progress_bar(n_episodes, f"collect {spec.name}", "ep", enabled=not c.quiet)
            done_seen = 0
            while not sim.finished:
                graph.spin_once(1.0)
                if sim.episodes_done != done_seen:
                    bar.update(sim.episodes_done - done_seen)
                    done_seen = sim.episodes_done
                    ok = sim.successes
                    bar.set_postfix(level=level_of(sim.episode, levels, episodes_per_level), success=f"{ok}/{done_seen}")
                if time.monotonic() - t0 > 3600 * 6:
                    raise RecorderError("collection made no end within 6 h")
            bar.close()
            expected = _expected_counts(sim, behavior, recorder)  # every published message must be in the bag
            if not graph.spin_until(lambda: not recorder.missing(expected), 30.0):
                raise RecorderError(f"recorder missed messages: {recorder.missing(expected)}")
            episodes = []
            for e in sim.episode_results:
                lv = level_of(e["episode"], levels, episodes_per_level, c.first_episode)
                episodes.append({**e, "level": lv, "sigma": levels[lv], "epsilon": epsilon, "seed": seed})
            meta = {"task": spec.name, "seed": seed, "levels": levels, "episodes_per_level": episodes_per_level,
                    "epsilon": epsilon, "horizon": sim.horizon, "episodes": episodes}
            recorder.writer.set_custom_data("fdq.collect", json.dumps({k: v for k, v in meta.items() if k != "episodes"}))
            recorder.writer.set_custom_data("fdq.episodes", json.dumps(episodes))
            recorded, steps = dict(recorder.counts), sim.counts["steps"]
        finally:
            recorder.close()
        (tmp_bag / "episodes.json").write_text(json.dumps(meta, indent=1) + "\n")
    return CollectResult(out, episodes, levels, expected, recorded, time.monotonic() - t0, steps)


class ExpertPolicy:
    """The scripted (noisy) expert behind the policy node's policy interface (`obs`, `infer()`,
    `metadata`), so that in the cell profile the data is commanded by the very node, timing and
    observation assembly that later deploy the trained policy. `begin(episode)` seeds an episode."""

    path, backend = "scripted expert", "scripted"

    def __init__(self, spec: TaskSpec, seed: int, levels: list[float], episodes_per_level: int, epsilon: float,
                 first_episode: int = 0) -> None:
        self.metadata = {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "feature_names": spec.feature_names}
        self.obs = np.zeros(spec.obs_dim, dtype=np.float64)
        self.seed, self.levels, self.episodes_per_level, self.first_episode = seed, levels, episodes_per_level, first_episode
        self.noisy = NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high, levels[0], epsilon)
        self._slices = list(spec.feature_slices.items())

    def begin(self, episode: int) -> None:
        sigma = self.levels[level_of(episode, self.levels, self.episodes_per_level, self.first_episode)]
        self.noisy.reset(behaviour_rng(self.seed, episode), sigma=sigma)

    def infer(self) -> np.ndarray:
        return np.asarray(self.noisy.act({n: self.obs[sl] for n, sl in self._slices}), dtype=np.float64)


def collect_cell(config: CollectConfig, spec: TaskSpec, domain_id: int | None = None, context: Any = None,
                 watch: Callable[[Any, Any, Any], None] | None = None) -> CollectResult:
    """fdq-collect in the cell profile: a folder of one bag per episode, commanded by the policy node
    driving the scripted expert on sim time, recorded on sim time (the recorder splits at each reset).
    `watch(sim, controller, recorder)` is called once the nodes exist (tests: the executed log)."""
    c = config
    levels = list(c.levels) if c.levels else list(DEFAULT_LEVELS.get("lift" if spec.env.name == "Lift" else "can", (0.0,)))
    out = Path(c.out)
    if out.exists():
        raise RecorderError(f"{out} exists already: choose another --out or delete it")
    n_episodes = c.episodes_per_level * len(levels)
    expert = ExpertPolicy(spec, c.seed, levels, c.episodes_per_level, c.epsilon, c.first_episode)
    t0 = time.monotonic()
    episodes: list[dict[str, Any]] = []
    with NodeGraph(context, domain_id) as graph, atomic_dir(out) as tmp:
        sim, controller, recorder = cell_nodes(
            spec, graph, SimArmConfig(mode="lockstep", seed=c.seed, max_episodes=n_episodes, horizon=c.horizon,
                                      profile="cell", wait_for_subscribers=0, first_episode=c.first_episode),
            expert, RecorderConfig(out=str(tmp), compress=c.compress, episode_bags=True, index=c.index))
        starts: dict[int, int] = {}

        def boundary(t_ns: int, episode: int) -> None:
            starts[episode] = t_ns  # cell_nodes' hook has just opened its bag
            expert.begin(episode)

        def ended(rec: dict[str, Any]) -> None:
            lv = level_of(rec["episode"], levels, c.episodes_per_level, c.first_episode)
            e = {**rec, "level": lv, "sigma": levels[lv], "epsilon": c.epsilon, "seed": c.seed,
                 "bag": recorder.bag_paths[-1].name}
            episodes.append(e)
            recorder.set_episode_data(starts[rec["episode"]], "fdq.episode", json.dumps(e))

        sim.boundary_hooks.append(boundary)
        sim.episode_hooks.append(ended)
        if watch is not None:
            watch(sim, controller, recorder)
        try:
            graph.wait_for(lambda: cell_connected(sim, controller, recorder), 20.0,
                           "nodes did not discover each other (ROS_DOMAIN_ID shared? ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST?)")
            sim.start()
            bar = progress_bar(n_episodes, f"collect {spec.name} (cell)", "ep", enabled=not c.quiet)
            while not sim.finished:
                graph.spin_once(0.5)
                bar.update(sim.episodes_done - bar.n)
            bar.close()
            expected = {t: n for t, n in sim.published.items() if t in recorder.topics}
            for part in spec.command.parts:
                expected[part.topic] = controller.counts["commands"] + controller.counts["safe_commands"]
            if not graph.spin_until(lambda: not recorder.missing(expected), 30.0):
                raise RecorderError(f"recorder missed messages: {recorder.missing(expected)}")
            recorded, steps = dict(recorder.counts), sim.counts["steps"]
        finally:
            recorder.close()
        meta = {"task": spec.name, "seed": c.seed, "levels": levels, "episodes_per_level": c.episodes_per_level,
                "first_episode": c.first_episode, "epsilon": c.epsilon, "horizon": sim.horizon, "profile": "cell",
                "sim_counts": dict(sim.counts), "task_spec": spec.to_yaml(), "episodes": episodes}
        (tmp / "episodes.json").write_text(json.dumps(meta, indent=1) + "\n")
    return CollectResult(out, episodes, levels, expected, recorded, time.monotonic() - t0, steps)


def _all_connected(sim: Any, behavior: Any, recorder: Any) -> bool:
    """Every sim topic reaches the recorder (and the observation/task topics the behaviour);
    the command reaches the sim and the recorder."""
    need_behavior = set(behavior.topics) | {behavior.task_topic}
    for topic, pub in sim._pubs.items():
        want = 1 + (topic in need_behavior)
        if topic not in recorder.topics:
            want -= 1
        if pub.get_subscription_count() < want:
            return False
    return behavior.pub.get_subscription_count() >= 2


def _expected_counts(sim: Any, behavior: Any, recorder: Any) -> dict[str, int]:
    out = {t: n for t, n in sim.published.items() if t in recorder.topics}
    out[behavior.spec.command.topic] = behavior.published
    return out


def main(argv: list[str] | None = None) -> int:
    # Everything runs in this process: no reason to discover anything beyond this machine.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    parser = argparse.ArgumentParser(prog="fdq-collect", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(parser, CollectConfig)
    args = parser.parse_args(argv)
    res: CollectResult | None = None

    def body() -> int:
        nonlocal res
        config = config_from_args(CollectConfig, args)
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown): exit 130 / 143
            res = collect(config)
            size = sum(f.stat().st_size for f in res.path.rglob("*") if f.is_file()) / 1e6
            print(res.format_table())
            print(f"{len(res.episodes)} episodes, {res.steps} steps, {sum(res.recorded.values())} messages, "
                  f"{size:.1f} MB -> {res.path} in {res.seconds:.1f} s ({res.steps / res.seconds:.0f} steps/s)")
            if config.json:
                summary = {"path": str(res.path), "seconds": res.seconds, "steps": res.steps, "size_mb": size,
                           "table": res.success_table(), "recorded": res.recorded}
                atomic_write_text(config.json, json.dumps(summary, indent=1) + "\n")
        return 0

    def kept() -> str:
        return (f"nothing written to {args.out}" if res is None
                else f"{res.path} written" + (f", not {args.json}" if args.json else ""))

    return run_tool("fdq-collect", body, kept)

if __name__ == "__main__":
    sys.exit(main())
