"""Sim arm lock-step steps/s through topics vs the floor, bare robosuite env.step, interleaved.

    python -m benchmarks.bench_sim_arm --task lift --steps 300 --rounds 3 --out runs/bench_sim_arm.json

A: bare `env.step` (RobosuiteArm, no ROS) with the behaviour policy's actions computed from state
B: sim arm node + behaviour node on one executor (every step: 7 state messages out, one command
   back), for each of --executors: events (rclpy's EventsExecutor, fdq's default) and single
   (SingleThreadedExecutor)
C: B plus the recorder writing a zstd MCAP bag (first executor only)
Rounds run A B C A B C ...; the table shows medians, the ratio of medians to A and the median of
the per-round (paired) ratios, which shrugs off load that drifts between rounds. The ROS setups use
their own DDS domains so they never see each other.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fdq_core.atomic import atomic_write_text

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.pop("RMW_IMPLEMENTATION", None)


def _bare(arm, policy, steps: int, horizon: int, state) -> tuple[float, object]:
    t0 = time.perf_counter()
    k = 0
    for _ in range(steps):
        state = arm.step(policy.act({"robot0_eef_pos": state.eef_pos, policy.expert.object_key: state.obj_pos}))
        k += 1
        if k % horizon == 0:
            state = arm.reset(0, k)
    return steps / (time.perf_counter() - t0), state


class _RosSetup:
    def __init__(self, task: str, domain_id: int, record: bool, horizon: int, tmp: Path, sigma: float,
                 executor: str) -> None:

        from fdq_ros.nodes.behavior import BehaviorConfig, BehaviorNode
        from fdq_ros.nodes.recorder import RecorderConfig, RecorderNode
        from fdq_ros.nodes.runtime import NodeGraph
        from fdq_ros.nodes.sim_arm import SimArmConfig, SimArmNode
        from fdq_ros.spec.task_spec import load_task_spec
        from fdq_ros.tools.collect import _all_connected

        spec = load_task_spec(task)
        self.graph = NodeGraph(domain_id=domain_id, kind=executor)
        self.context, self.executor = self.graph.context, self.graph.executor
        self.sim = SimArmNode(spec, SimArmConfig(horizon=horizon, wait_for_subscribers=0), context=self.context)
        self.behavior = BehaviorNode(spec, BehaviorConfig(noise_sigma=sigma), context=self.context)
        self.nodes = [self.sim, self.behavior]
        self.recorder = None
        if record:
            self.recorder = RecorderNode(spec, RecorderConfig(out=str(tmp / f"bag_{domain_id}")), context=self.context)
            self.nodes.append(self.recorder)
        for n in self.nodes:
            self.graph.add(n)

        def connected() -> bool:
            if self.recorder is not None:
                return _all_connected(self.sim, self.behavior, self.recorder)
            need = set(self.behavior.topics) | {self.behavior.task_topic}
            return all(self.sim._pubs[t].get_subscription_count() >= 1 for t in need) and \
                self.behavior.pub.get_subscription_count() >= 1

        self.graph.wait_for(connected, 30.0, "nodes did not connect")
        self.sim.start()

    def run(self, steps: int) -> float:
        target = self.sim.counts["steps"] + steps
        t0 = time.perf_counter()
        while self.sim.counts["steps"] < target:
            self.executor.spin_once(timeout_sec=1.0)
        return steps / (time.perf_counter() - t0)

    def close(self) -> None:
        self.graph.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--steps", type=int, default=300, help="steps per measurement window")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--sigma", type=float, default=0.3, help="behaviour noise (keeps episodes varied)")
    parser.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "60")))
    parser.add_argument("--executors", default="events,single", help="comma-separated: events, single")
    parser.add_argument("--out", default="", help="write the results as JSON here")
    args = parser.parse_args(argv)

    import numpy as np

    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.sim.experts import NoisyPolicy, behaviour_rng, make_expert
    from fdq_ros.spec.task_spec import load_task_spec

    spec = load_task_spec(args.task)
    arm = RobosuiteArm(spec, horizon=args.horizon)
    policy = NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high, args.sigma)
    policy.reset(behaviour_rng(0, 0))
    state = arm.reset(0, 0)
    with tempfile.TemporaryDirectory() as tmp:
        executors = [e for e in args.executors.split(",") if e]
        setups = {f"B topics ({ex})": _RosSetup(args.task, (args.domain + i) % 100, False, args.horizon, Path(tmp),
                                                args.sigma, ex) for i, ex in enumerate(executors)}
        setups[f"C topics+recorder ({executors[0]})"] = _RosSetup(
            args.task, (args.domain + len(executors)) % 100, True, args.horizon, Path(tmp), args.sigma, executors[0])
        results: dict[str, list[float]] = {"A bare env.step": [], **{k: [] for k in setups}}
        try:
            # warm-up (numba JIT, DDS)
            _bare(arm, policy, 30, args.horizon, state)
            for s in setups.values():
                s.run(30)
            for _ in range(args.rounds):
                rate, state = _bare(arm, policy, args.steps, args.horizon, state)
                results["A bare env.step"].append(rate)
                for name, s in setups.items():
                    results[name].append(s.run(args.steps))
        finally:
            for s in setups.values():
                s.close()
    base = statistics.median(results["A bare env.step"])
    print(f"sim arm lock-step, task {args.task}, {args.rounds} rounds x {args.steps} steps (interleaved)")
    print(f"{'setup':28s} {'median steps/s':>15s} {'min':>8s} {'max':>8s} {'vs bare':>8s} {'paired':>8s}")
    table = {}
    for name, rates in results.items():
        med = statistics.median(rates)
        paired = statistics.median(r / b for r, b in zip(rates, results["A bare env.step"], strict=True))
        table[name] = {"median": med, "rates": rates, "ratio_vs_bare": med / base, "paired_ratio_median": paired}
        print(f"{name:28s} {med:15.1f} {min(rates):8.1f} {max(rates):8.1f} {med / base:8.2f} {paired:8.2f}")
    if args.out:
        atomic_write_text(Path(args.out), json.dumps({"task": args.task, "steps": args.steps, "rounds": args.rounds,
                                              "results": table, "numpy": np.__version__,
                                              "load_avg": os.getloadavg()}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
