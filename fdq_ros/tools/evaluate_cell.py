"""fdq-evaluate on the sim arm's cell profile (a spec whose command has several parts, e.g.
config/cell_lift.yaml): the evaluation's phases (start, connect, episodes, finish) as fdq_ros.tools.evaluate
runs them, with the cell's nodes (fdq_ros.nodes.sim_cell) in place of the /fdq/* sim arm's."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fdq_core.progress import progress_bar
from fdq_ros.nodes.recorder import RecorderConfig
from fdq_ros.nodes.runtime import NodeGraph
from fdq_ros.nodes.sim_arm import SimArmConfig
from fdq_ros.nodes.sim_cell import cell_connected, cell_nodes
from fdq_ros.sim.arm import episode_seed
from fdq_ros.spec.task_spec import TaskSpec
from fdq_ros.tools.evaluate import EvalConfig, EvaluationError


class CellEvaluation:
    """The evaluation in the cell profile (one process; fdq_ros.nodes.sim_cell): the lock-step cell is
    the clock, the policy node on sim time publishes every command part, and the episodes are tallied
    from the cell's own results (a cell spec has no episode topic, and /task/done only says success)."""

    def __init__(self, config: EvalConfig, spec: TaskSpec, graph: NodeGraph) -> None:
        if config.processes:
            raise EvaluationError("--processes: the cell profile is evaluated in one process (its clock and episode "
                                  "results are the sim's own); drop --processes")
        self.c, self.spec, self.graph = config, spec, graph
        self.procs: dict[str, subprocess.Popen] = {}
        self.recorder: Any = None
        self.finished: list[dict[str, Any]] = []
        self._last_progress = time.monotonic()

    @property
    def steps(self) -> int:
        return int(self.sim.counts["steps"])

    def start(self, work: Path, bag_tmp: Path | None) -> None:
        """The cell, the policy node (timer mode, sim time) and, with --record-bag, one bag per episode."""
        from fdq_core.inference import LoadedPolicy

        c = self.c
        sim_config = SimArmConfig(seed=int(c.seed), first_episode=int(c.first_episode), max_episodes=int(c.episodes),
                                  horizon=int(c.horizon), mode="lockstep", wait_for_subscribers=0, profile="cell")
        recording = RecorderConfig(out=str(bag_tmp), episode_bags=True) if bag_tmp is not None else None
        self.sim, self.policy, self.recorder = cell_nodes(self.spec, self.graph, sim_config,
                                                          LoadedPolicy(c.policy, num_threads=1), recording)
        self.sim.episode_hooks.append(self._ended)

    def _ended(self, rec: dict[str, Any]) -> None:
        ep = int(rec["episode"])
        self.finished.append({
            "episode": ep, "seed": episode_seed(int(self.c.seed), ep), "run_seed": int(self.c.seed),
            "success": bool(rec["success"]), "return": float(rec["return"]), "sparse_return": float(rec["return"]),
            "shaped_return": float(rec["shaped_return"]), "length": int(rec["steps"]),
            "terminated": bool(rec["success"]), "truncated": not rec["success"]})
        self._last_progress = time.monotonic()

    def connect(self) -> None:
        if not self.graph.spin_until(lambda: cell_connected(self.sim, self.policy, self.recorder),
                                     self.c.connect_timeout_s):
            raise EvaluationError(f"the sim cell and the policy node did not connect within {self.c.connect_timeout_s:g} s "
                                  "(ROS_DOMAIN_ID shared with another run? ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST?)")
        self.sim.start()

    def episodes(self, on_episode: Callable[[int, int], None] | None) -> float:
        """Spin until the cell has run every episode; the seconds it took. A stall or a NaN policy raises."""
        c, t_loop = self.c, time.monotonic()
        bar = progress_bar(c.episodes, f"evaluate {self.spec.name} (cell)", "ep", enabled=not c.quiet)
        done, steps = 0, 0
        while len(self.finished) < c.episodes:
            self.graph.spin_until(lambda: True, 0.0)  # raises once Ctrl-C has shut the context down
            self.graph.spin_once(0.1)
            if len(self.finished) != done:
                done = len(self.finished)
                successes = sum(e["success"] for e in self.finished)
                bar.update(done - bar.n)
                bar.set_postfix(success=f"{successes}/{done}")
                if on_episode is not None:
                    on_episode(done, successes)
            if self.policy.counts["dropped_nonfinite_actions"]:
                raise EvaluationError(f"policy {c.policy} commanded NaN or infinite values (episode {done + 1} of "
                                      f"{c.episodes}): it cannot be evaluated; export another checkpoint or train again")
            if self.steps != steps:
                steps, self._last_progress = self.steps, time.monotonic()
            elif time.monotonic() - self._last_progress > c.stall_timeout_s:
                raise EvaluationError(f"the sim cell made no step for {c.stall_timeout_s:g} s ({done}/{c.episodes} "
                                      f"episodes done; cell {self.sim.counts}, policy {self.policy.diagnostics()})")
        bar.close()
        return time.monotonic() - t_loop

    def finish(self) -> tuple[dict[str, Any], dict[str, int] | None]:
        """The policy node's diagnostics and the cell's counts; a recording checked complete."""
        if self.recorder is not None:
            expected = {t: n for t, n in self.sim.published.items() if t in self.recorder.topics}
            if not self.graph.spin_until(lambda: not self.recorder.missing(expected), 30.0):
                raise EvaluationError(f"recorder missed messages: recorded {self.recorder.counts}, expected {expected}")
        return dict(self.policy.diagnostics().items()), dict(self.sim.counts)
