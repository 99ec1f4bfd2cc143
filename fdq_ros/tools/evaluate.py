"""Closed-loop evaluation: N seeded episodes of the sim arm (lock-step) driven by the policy node
over real topics; success rate, returns, episode lengths -> eval_info.json + a plot.

Why over topics: what is measured is what is deployed (the policy node, the task spec's topics,
QoS and stamps), not a shortcut around them. Episode k of run seed s starts from the same state
every time (the sim arm seeds each reset from (s, k)), so any episode can be re-run alone with
`--first-episode k --episodes 1`.

    fdq-evaluate --policy runs/lift/policy.pt2 --task lift --episodes 20 --seed 0 --out runs/lift/eval
    ros2 run fdq_ros evaluate --ros-args -p policy:=runs/lift/policy.pt2 -p episodes:=20 -p out:=runs/lift/eval

One process (default): sim arm, policy node and an episode monitor on one executor
(fdq_ros.nodes.runtime.make_executor: rclpy's EventsExecutor unless FDQ_EXECUTOR=single).
`--processes`: the sim arm and the policy node each run as their own process (`python -m
fdq_ros.nodes.sim_arm --ros-args -p ...`), this process only watches /fdq/task_state (and records).

A cell spec (a command of several parts, e.g. config/cell_lift.yaml) is evaluated on the sim arm's
cell profile (fdq_ros.nodes.sim_cell; the run's phases in fdq_ros.tools.evaluate_cell), in one process: the lock-step cell is the clock, the policy
node runs on sim time in timer mode and publishes every command part on its own topic, and the
episodes are the cell's own results (`fdq-evaluate --policy P --task cell_lift --episodes 50`).

Python API: `evaluate_policy(EvalConfig(...)) -> dict` (the eval_info.json content). The in-process evaluator
without topics (for the trainer) is fdq_ros.sim.rollout.make_sim_evaluator.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from fdq_core.atomic import atomic_dir, atomic_write_text
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.errors import FdqError, run_tool
from fdq_core.export import load_policy
from fdq_core.plots import save_figure
from fdq_core.progress import progress_bar
from fdq_core.shutdown import signals_deferred
from fdq_ros.nodes.params import config_from_ros_args, ros_arguments
from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
from fdq_ros.nodes.recorder import RecorderConfig, RecorderNode
from fdq_ros.nodes.runtime import NodeGraph, child_env, executor_kind, interrupt_on_signals
from fdq_ros.nodes.sim_arm import SimArmConfig, SimArmNode, uses_cell_profile
from fdq_ros.sim.arm import RESET_SERVICE
from fdq_ros.sim.rollout import EpisodeTally, aggregate, task_values
from fdq_ros.spec.codec import message_class
from fdq_ros.spec.contract import check_policy_matches_spec, spec_from_metadata
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec

EVAL_INFO = "eval_info.json"
EVAL_PLOT = "eval.png"
VIDEOS = "videos"  # <out>/videos/episode_<k>.mp4 (--video)


@dataclass
class EvalConfig:
    """One closed-loop evaluation. The fields are fdq-evaluate's flags and the parameters of
    `ros2 run fdq_ros evaluate` (fdq_core.config_cli, fdq_ros.nodes.params)."""

    policy: str = ""  # exported policy (.pt2)
    task: str = ""  # task name or spec path (empty: the spec embedded in the policy)
    episodes: int = 10  # number of episodes
    # run seed: episode k of seed s starts from the same state every time. 1000, not 0: evaluate on other
    # episodes than the ones the data was collected and trained with (fdq-collect and fdq-train use 0)
    seed: int = 1000
    first_episode: int = 0  # index of the first episode
    horizon: int = 0  # steps per episode (0: the spec's horizon)
    # output directory for eval_info.json and eval.png (empty: <policy dir>/eval from the command
    # line; nothing written from the Python API)
    out: str = ""
    record_bag: str = ""  # also record the evaluation to this new rosbag2 directory
    processes: bool = False  # run the sim arm and the policy node as separate processes
    stall_timeout_s: float = 60.0  # fail when no task state arrives for this long
    connect_timeout_s: float = 120.0  # fail when the nodes have not connected after this long
    quiet: bool = False  # no progress bar
    # film the first N of these episodes again, in-process, as MP4s into <out>/videos (a task with an
    # in-process sim, e.g. lift or can, and a machine that renders offscreen: both checked before the
    # evaluation starts); 0: no videos
    video: int = 0

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not 0 <= self.video <= self.episodes:
            raise ValueError(f"video must be between 0 and episodes ({self.episodes}), got {self.video}")


class EvaluationError(FdqError, RuntimeError):
    """The closed loop did not run to the end (a process died, nothing moved, nodes never connected)."""


class EpisodeMonitor(Node):
    """Watches the task state (and the policy's /diagnostics) and tallies episodes."""

    def __init__(self, spec: TaskSpec, run_seed: int, subscribe_now: bool = True, **kwargs: Any) -> None:
        super().__init__("evaluate", **kwargs)

        self.spec = spec
        self.tally = EpisodeTally(run_seed)
        self.qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        if spec.episode is None:
            raise EvaluationError(f"task spec {spec.source} has no episode signal: an evaluation over topics "
                                  "counts episodes by it")
        self.episode_signal = spec.episode
        self.task_topic = spec.episode.topic
        self._task_sub: Any = None
        if subscribe_now:
            self.subscribe_task_state()
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.task_messages = 0
        self.last_progress = time.monotonic()
        self.policy_diagnostics: dict[str, str] = {}
        self.diagnostics_received = 0

    def subscribe_task_state(self) -> None:
        if self._task_sub is None:
            self._task_sub = self.create_subscription(message_class(self.episode_signal.type), self.task_topic,
                                                      self._on_task_state, self.qos)

    def _on_task_state(self, msg: Any) -> None:
        self.task_messages += 1
        self.last_progress = time.monotonic()
        self.tally.add(*task_values(self.spec, msg))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.startswith("fdq policy"):
                self.policy_diagnostics = {kv.key: kv.value for kv in status.values}
                self.policy_diagnostics["level"] = str(int.from_bytes(status.level, "little")
                                                       if isinstance(status.level, bytes) else status.level)
                self.policy_diagnostics["message"] = status.message
                self.diagnostics_received += 1


def _call_reset(graph: NodeGraph, node: Node, timeout_s: float, procs: dict[str, subprocess.Popen]) -> None:
    client = node.create_client(Trigger, RESET_SERVICE)
    try:
        if not graph.spin_until(client.service_is_ready, timeout_s):
            raise EvaluationError(f"the sim arm's {RESET_SERVICE} service did not appear within {timeout_s:g} s"
                                  + _outputs(procs))
        future = client.call_async(Trigger.Request())
        if not graph.spin_until(future.done, timeout_s) or not future.result().success:
            why = future.result().message if future.done() else "no answer"
            raise EvaluationError(f"{RESET_SERVICE} failed: {why}")
    finally:
        node.destroy_client(client)


def _node_on(node: Node, topic: str, name: str, kind: str) -> bool:
    infos = node.get_subscriptions_info_by_topic(topic) if kind == "sub" else node.get_publishers_info_by_topic(topic)
    return any(i.node_name == name for i in infos)


def plot_evaluation(info: dict[str, Any], out_png: str | os.PathLike) -> Path:
    """Per-episode return (success green, failure red), shaped return and length, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = info["per_episode"]
    agg = info["aggregated"]
    x = [e["episode"] for e in eps]
    colors = ["tab:green" if e["success"] else "tab:red" for e in eps]
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, key, title in zip(axes, ("return", "shaped_return", "length"),
                              ("return (task spec's reward)", "shaped return", "episode length (steps)"),
                              strict=True):
        ax.bar(x, [e[key] for e in eps], color=colors)
        if eps:
            ax.axhline(agg[f"{key}_mean"], color="k", lw=1, ls="--", label=f"mean {agg[f'{key}_mean']:.3g}")
            ax.legend(fontsize=7, loc="best")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("episode (green: success)")
    fig.suptitle(f"{info.get('task', '')}: success {100 * agg.get('success_rate', float('nan')):.0f}% over "
                 f"{agg.get('episodes', 0)} episodes (seed {info.get('seed')})", fontsize=10)
    fig.tight_layout()

    return save_figure(fig, out_png, dpi=100)


def _resolve_spec(policy_path: str, task: str | TaskSpec | None) -> tuple[TaskSpec, dict[str, Any]]:
    """The task spec to evaluate on (given, or embedded in the policy), checked against the policy."""

    if not os.path.isfile(policy_path):
        raise FileNotFoundError(f"policy file {policy_path} does not exist")
    _module, meta = load_policy(policy_path)
    found: TaskSpec | None
    if isinstance(task, TaskSpec):
        found = task
    elif task:
        found = load_task_spec(task)
    else:
        found = spec_from_metadata(meta, policy_path)
        if found is None:
            raise ValueError(f"{policy_path} carries no task spec: give --task")
    check_policy_matches_spec(meta, found, policy_path)
    return found, meta


def evaluate_policy(config: EvalConfig, spec: TaskSpec | None = None, domain_id: int | None = None,
                    context: Any = None, on_episode: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Evaluate an exported policy over topics; returns the eval_info dict (and writes it to config.out).

    Episodes k = first_episode .. first_episode+episodes-1 of run seed `seed` (EvalConfig); `spec`: a
    TaskSpec object to use instead of config.task; context: an initialised rclpy Context to use (else
    one is made on domain_id); on_episode(done, successes): called as episodes end (for a caller's own
    progress display).
    Raises EvaluationError if the loop stalls or a process dies; FileNotFoundError / ValueError on bad input.
    The topic names are fixed by the spec: two evaluations at once need different domain_ids. torch's
    thread count (the in-process policy node runs with 1) is restored on return.
    """
    import torch

    # (imported here: it builds on this module's config and errors)
    from fdq_ros.tools.evaluate_cell import CellEvaluation

    torch_threads = torch.get_num_threads()  # the in-process policy node sets 1 thread: restored at the end
    c = config
    executor_kind()  # a bad FDQ_EXECUTOR fails here, before anything is created
    spec, meta = _resolve_spec(c.policy, spec or c.task or None)
    out = Path(c.out) if c.out else None
    if out is not None:  # created only when the results are written: a failed run leaves no empty folder
        _check_writable(out)
    film_task = _film_task(c, spec, out) if c.video else None
    bag_final = Path(c.record_bag) if c.record_bag else None
    if bag_final is not None and bag_final.exists():
        raise FileExistsError(f"{bag_final} exists already: choose another --record-bag or delete it")
    t0 = time.monotonic()
    # Closed in reverse: the staged bag is renamed into place (or removed on error), then the nodes go.
    with contextlib.ExitStack() as stack:
        work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=".fdq_eval.")))
        graph = stack.enter_context(NodeGraph(context, domain_id))
        bag_tmp = stack.enter_context(atomic_dir(bag_final)) if bag_final is not None else None
        run: _Evaluation | CellEvaluation = (CellEvaluation if uses_cell_profile(spec, None) else _Evaluation)(
            c, spec, graph)
        try:
            run.start(work, bag_tmp)
            run.connect()
            setup_s = time.monotonic() - t0
            loop_s = run.episodes(on_episode)
            policy_diag, sim_counts = run.finish()
        finally:
            if run.recorder is not None:
                run.recorder.close()
            exit_codes = _stop(run.procs)
            torch.set_num_threads(torch_threads)

    per_episode = sorted(run.finished, key=lambda e: e["episode"])
    agg = aggregate(per_episode)
    agg.update(setup_s=setup_s, loop_s=loop_s, wall_s=time.monotonic() - t0, steps=run.steps,
               steps_per_s=run.steps / max(loop_s, 1e-9))
    info: dict[str, Any] = {
        "policy": c.policy, "task": spec.name, "task_spec_fingerprint": spec.fingerprint(),
        "algo": meta.get("algo"), "policy_step": meta.get("step"), "seed": int(c.seed),
        "first_episode": int(c.first_episode), "episodes": int(c.episodes),
        "horizon": int(c.horizon) or spec.horizon, "mode": "processes" if c.processes else "one_process",
        "profile": "cell" if isinstance(run, CellEvaluation) else "fdq",
        "reward": "spec reward signal" if spec.reward.signal is not None else "success",
        "record_bag": str(bag_final) if bag_final is not None else None,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "per_episode": per_episode, "aggregated": agg, "policy_diagnostics": policy_diag,
        "sim_counts": sim_counts, "exit_codes": exit_codes or None,
    }
    if film_task is not None and out is not None:  # before eval_info.json, which marks a finished run
        from fdq_ros.sim import video

        paths = video.film(c.policy, film_task, out / VIDEOS, c.video, c.seed,
                           c.horizon, first_episode=c.first_episode)
        info["videos"] = [str(p.relative_to(out)) for p in paths]
    if out is not None:
        _write_results(info, out)
    return info


def _film_task(c: EvalConfig, spec: TaskSpec, out: Path | None) -> str:
    """The task the in-process filming loads (`--video`), checked before the evaluation runs: a sim
    task this process can roll out, the evaluated spec itself, and a machine that renders."""
    from fdq_ros.sim import video
    from fdq_ros.sim.rollout import has_sim, in_process

    if out is None:
        raise ValueError("video: set out (the videos go to <out>/videos)")
    if not (has_sim(spec) and in_process(spec)):
        raise ValueError(f"--video: task {spec.name} cannot be filmed: its observation exists only over ROS "
                         "(a cell profile) or it has no sim; film a sim task (lift, can), or drop --video")
    task = c.task or spec.name
    if load_task_spec(task).fingerprint() != spec.fingerprint():
        raise ValueError(f"--video: the policy's embedded spec is not config/{task}.yaml's: give --task with "
                         "the spec it was trained on")
    video.check_in_child()
    return task


def _write_results(info: dict[str, Any], out: Path) -> None:
    """eval_info.json and its plot into `out` (the JSON last, atomically: it is what marks a finished run)."""
    info["plot"] = EVAL_PLOT
    out.mkdir(parents=True, exist_ok=True)
    plot_evaluation(info, out / EVAL_PLOT)
    atomic_write_text(out / EVAL_INFO, json.dumps(info, indent=1, default=_json_default) + "\n")


class _Evaluation:
    """One evaluation's nodes (in this process, or the sim arm and policy node as child processes) and
    its phases: start them, wait until they are connected, run the episodes, collect what they report."""

    def __init__(self, config: EvalConfig, spec: TaskSpec, graph: NodeGraph) -> None:
        self.c, self.spec, self.graph = config, spec, graph
        self.procs: dict[str, subprocess.Popen] = {}
        self.sim: SimArmNode | None = None
        self.policy: PolicyNode | None = None
        self.recorder: RecorderNode | None = None
        self.monitor = EpisodeMonitor(spec, config.seed, context=graph.context)
        graph.add(self.monitor)

    def start(self, work: Path, bag_tmp: Path | None) -> None:
        c, spec, graph = self.c, self.spec, self.graph
        if bag_tmp is not None:
            self.recorder = RecorderNode(spec, RecorderConfig(out=str(bag_tmp), compress=True), context=graph.context)
            graph.add(self.recorder)
        sim_config = SimArmConfig(seed=int(c.seed), first_episode=int(c.first_episode), max_episodes=int(c.episodes),
                                  horizon=int(c.horizon), mode="lockstep", wait_for_subscribers=0)
        if not c.processes:
            self.sim = graph.add(SimArmNode(spec, sim_config, context=graph.context))
            self.policy = graph.add(PolicyNode(spec, config=PolicyNodeConfig(policy=str(c.policy), mode="lockstep"),
                                               context=graph.context))
            return
        spec_file = work / f"{spec.name}_task_spec.yaml"
        spec_file.write_text(spec.to_yaml())
        env = child_env(graph.domain_id)
        log = ["--log-level", "warn"]
        sim_cmd = [sys.executable, "-m", "fdq_ros.nodes.sim_arm", *ros_arguments(dataclasses.replace(
            sim_config, task=str(spec_file), exit_when_done=False)), *log]  # stopped by us
        pol_cmd = [sys.executable, "-m", "fdq_ros.nodes.policy", *ros_arguments(PolicyNodeConfig(
            policy=str(c.policy), task=str(spec_file), mode="lockstep", diagnostics_period_s=0.5)), *log]
        for name, cmd in (("sim_arm", sim_cmd), ("policy", pol_cmd)):
            with signals_deferred():  # a child started is a child noted, so the finally stops it
                self.procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                                    stderr=subprocess.STDOUT, text=True, start_new_session=True)

    @property
    def finished(self) -> list[dict[str, Any]]:
        return self.monitor.tally.finished

    @property
    def steps(self) -> int:
        return self.monitor.tally.steps

    @property
    def rec_topics(self) -> set[str]:
        return set(self.recorder.topics) if self.recorder is not None else set()

    def connected(self) -> bool:
        _check_alive(self.procs)
        spec, m, rec_topics = self.spec, self.monitor, self.rec_topics
        obs_topics = list(spec.observation_topics)
        if self.sim is not None and self.policy is not None:  # one process: the publishers' matched counts are exact
            for topic, pub in self.sim._pubs.items():
                want = (topic in obs_topics) + (topic == m.task_topic) + (topic in rec_topics)
                if pub.get_subscription_count() < want:
                    return False
            return self.policy.pub.get_subscription_count() >= 1 + (spec.command.topic in rec_topics)
        return (all(_node_on(m, t, "policy", "sub") and _node_on(m, t, "sim_arm", "pub") for t in obs_topics)
                and _node_on(m, spec.command.topic, "sim_arm", "sub")
                and _node_on(m, spec.command.topic, "policy", "pub")
                and _node_on(m, m.task_topic, "sim_arm", "pub")
                and all(m.count_publishers(t) >= 1 for t in rec_topics))

    def connect(self) -> None:
        """Wait until every node sees the others, then start the first episode."""
        c, graph = self.c, self.graph
        if not graph.spin_until(self.connected, c.connect_timeout_s):
            raise EvaluationError(f"sim arm, policy node and monitor did not connect within {c.connect_timeout_s:g} s "
                                  "(ROS_DOMAIN_ID shared with another run? ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST?)"
                                  + _outputs(self.procs))
        if self.sim is not None:
            self.sim.start()
        else:  # start the first episode through the sim's reset service once everything is matched
            graph.spin_until(lambda: False, 0.5)  # let the far ends finish matching what we see
            _call_reset(graph, self.monitor, c.connect_timeout_s, self.procs)

    def episodes(self, on_episode: Callable[[int, int], None] | None) -> float:
        """Spin until every episode has ended; the seconds it took. A stalled loop or a NaN policy raises."""
        c, monitor, policy, episodes = self.c, self.monitor, self.policy, self.c.episodes
        monitor.last_progress = t_loop = time.monotonic()
        bar = progress_bar(episodes, f"evaluate {self.spec.name}", "ep", enabled=not c.quiet)
        done = 0
        while len(monitor.tally.finished) < episodes:
            self.graph.spin_until(lambda: True, 0.0)  # raises once Ctrl-C has shut the context down
            self.graph.spin_once(0.1)
            if len(monitor.tally.finished) != done:
                bar.update(len(monitor.tally.finished) - done)
                done = len(monitor.tally.finished)
                successes = sum(e["success"] for e in monitor.tally.finished)
                bar.set_postfix(success=f"{successes}/{done}")
                if on_episode is not None:
                    on_episode(done, successes)
            _check_alive(self.procs)
            dropped = policy.counts["dropped_nonfinite_actions"] if policy is not None \
                else int(monitor.policy_diagnostics.get("dropped_nonfinite_actions", "0"))
            if dropped:  # the node publishes nothing for such an action: the loop would stall
                raise EvaluationError(
                    f"policy {c.policy} commanded NaN or infinite values ({dropped} action(s) dropped by the "
                    f"policy node, in episode {done + 1} of {episodes}): it cannot be evaluated; export another "
                    "checkpoint or train again")
            if time.monotonic() - monitor.last_progress > c.stall_timeout_s:
                raise EvaluationError(
                    f"no task state for {c.stall_timeout_s:g} s after {monitor.task_messages} messages "
                    f"({done}/{episodes} episodes done): the lock-step loop stalled with policy {c.policy} (policy diagnostics: "
                    f"{monitor.policy_diagnostics or (policy.diagnostics() if policy else 'none')})" + _outputs(self.procs))
        bar.close()
        return time.monotonic() - t_loop

    def finish(self) -> tuple[dict[str, Any], dict[str, int] | None]:
        """The policy node's last diagnostics and the sim's counts; the recorded bag checked complete."""
        c, monitor, graph, recorder = self.c, self.monitor, self.graph, self.recorder
        if self.policy is not None:
            policy_diag = dict(self.policy.diagnostics().items())
        else:
            n0 = monitor.diagnostics_received
            graph.spin_until(lambda: monitor.diagnostics_received > n0 + 1, 3.0)
            policy_diag = dict(monitor.policy_diagnostics)
        if recorder is not None:
            expected = {monitor.task_topic: monitor.task_messages}
            if self.sim is not None:
                expected = {t: n for t, n in self.sim.published.items() if t in self.rec_topics}
            if not graph.spin_until(lambda: not recorder.missing(expected), 30.0):
                raise EvaluationError(f"recorder missed messages: recorded {recorder.counts}, expected {expected}")
            if recorder.writer is not None:
                recorder.writer.set_custom_data("fdq.evaluate", json.dumps(
                    {"policy": c.policy, "seed": c.seed, "episodes": c.episodes, "first_episode": c.first_episode}))
        return policy_diag, (dict(self.sim.counts) if self.sim is not None else None)


def _check_writable(out: Path) -> None:
    """Fail before the evaluation, not after it, when `out` could not be created or written."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file: give a directory")
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not os.access(existing, os.W_OK | os.X_OK):
        raise EvaluationError(f"--out {out}: {existing} is not writable: choose another output directory")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _check_alive(procs: dict[str, subprocess.Popen]) -> None:
    for name, p in procs.items():
        if p.poll() is not None:
            out = p.stdout.read() if p.stdout else ""
            raise EvaluationError(f"the {name} process exited with code {p.returncode}:\n{out[-3000:]}")


def _outputs(procs: dict[str, subprocess.Popen]) -> str:
    return "".join(f"\n[{name} still running, pid {p.pid}]" for name, p in procs.items() if p.poll() is None)


def _stop(procs: dict[str, subprocess.Popen]) -> dict[str, int]:
    """SIGINT every child, wait, kill what does not stop; their exit codes."""
    codes: dict[str, int] = {}
    try:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, p in procs.items():
            try:
                p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
            codes[name] = p.returncode
    except KeyboardInterrupt:  # a second SIGINT/SIGTERM while stopping: no child is left behind
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        raise
    return codes


# --------------------------------------------------------------------------------------------
# Command line: plain flags, or `--ros-args -p ...` / `--params-file` (ros2 run fdq_ros evaluate)
# --------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        if "--ros-args" in argv:
            config = config_from_ros_args(EvalConfig, "evaluate", argv)  # `ros2 run fdq_ros evaluate`
        else:
            parser = argparse.ArgumentParser(prog="fdq-evaluate", description=__doc__.split("\n\n")[0],
                                             formatter_class=argparse.RawDescriptionHelpFormatter)
            add_config_arguments(parser, EvalConfig)
            config = config_from_args(EvalConfig, parser.parse_args(argv))
        if not config.policy:
            raise EvaluationError("set the policy (--policy or -p policy:=...)")
        if not config.out:
            config.out = str(Path(config.policy).resolve().parent / "eval")
        with interrupt_on_signals():  # the shutdown rule (fdq_core.shutdown): exit 130 / 143, nothing written
            info = evaluate_policy(config)
        out = config.out
        agg = info["aggregated"]
        print(f"{info['task']}: success rate {100 * agg['success_rate']:.1f}% ({agg['successes']}/{agg['episodes']}, 95% "
              f"Wilson interval [{100 * agg['success_ci95_low']:.0f}, {100 * agg['success_ci95_high']:.0f}]%), "
              f"return {agg['return_mean']:.3f} +- {agg['return_std']:.3f}, shaped return {agg['shaped_return_mean']:.2f}, "
              f"length {agg['length_mean']:.1f}; {agg['steps']} steps in {agg['loop_s']:.1f} s "
              f"({agg['steps_per_s']:.0f} steps/s, {info['mode']})")
        print(f"wrote {Path(out) / EVAL_INFO} and {Path(out) / EVAL_PLOT}"
              + (f"; bag {info['record_bag']}" if info["record_bag"] else "")
              + (f"; {len(info['videos'])} video(s) in {Path(out) / VIDEOS}" if info.get("videos") else ""))
        return 0 if not math.isnan(agg.get("success_rate", float("nan"))) else 1

    return run_tool("evaluate", body, interrupts=(KeyboardInterrupt, ExternalShutdownException))


if __name__ == "__main__":
    sys.exit(main())
