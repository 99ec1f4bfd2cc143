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

Python API: `evaluate_policy(...) -> dict` (the eval_info.json content). The in-process evaluator
without topics (for the trainer) is fdq_ros.sim.rollout.make_sim_evaluator.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter as P
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from fdq_core.atomic import atomic_write_text
from fdq_core.errors import FdqError
from fdq_core.export import load_policy
from fdq_core.plots import save_figure
from fdq_core.progress import progress_bar
from fdq_ros.nodes.params import declare_bool, declare_int, declare_str
from fdq_ros.nodes.policy import PolicyNode
from fdq_ros.nodes.recorder import RecorderNode
from fdq_ros.nodes.runtime import (
    close_nodes,
    executor_kind,
    interrupt_on_signals,
    make_executor,
    spin_until,
)
from fdq_ros.nodes.sim_arm import SimArmNode
from fdq_ros.sim.arm import RESET_SERVICE
from fdq_ros.sim.rollout import EpisodeTally, aggregate, task_values
from fdq_ros.spec.codec import message_class
from fdq_ros.spec.contract import PolicyMismatchError, check_policy_matches_spec, spec_from_metadata
from fdq_ros.spec.task_spec import TaskSpec, TaskSpecError, load_task_spec

EVAL_INFO = "eval_info.json"
EVAL_PLOT = "eval.png"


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
        self.task_topic = spec.episode.topic
        self._task_sub = None
        if subscribe_now:
            self.subscribe_task_state()
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.task_messages = 0
        self.last_progress = time.monotonic()
        self.policy_diagnostics: dict[str, str] = {}
        self.diagnostics_received = 0

    def subscribe_task_state(self) -> None:

        if self._task_sub is None:
            self._task_sub = self.create_subscription(message_class(self.spec.episode.type), self.task_topic,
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


def _call_reset(executor: Any, node: Node, timeout_s: float, procs: dict[str, subprocess.Popen]) -> None:


    client = node.create_client(Trigger, RESET_SERVICE)
    try:
        if not spin_until(executor, client.service_is_ready, timeout_s):
            raise EvaluationError(f"the sim arm's {RESET_SERVICE} service did not appear within {timeout_s:g} s"
                                  + _outputs(procs))
        future = client.call_async(Trigger.Request())
        if not spin_until(executor, future.done, timeout_s) or not future.result().success:
            why = future.result().message if future.done() else "no answer"
            raise EvaluationError(f"{RESET_SERVICE} failed: {why}")
    finally:
        node.destroy_client(client)


def _node_on(node: Node, topic: str, name: str, kind: str) -> bool:
    infos = node.get_subscriptions_info_by_topic(topic) if kind == "sub" else node.get_publishers_info_by_topic(topic)
    return any(i.node_name == name for i in infos)


def _child_env(domain_id: int | None) -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("RMW_IMPLEMENTATION", None)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    return env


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
    if isinstance(task, TaskSpec):
        spec = task
    elif task:
        spec = load_task_spec(task)
    else:
        spec = spec_from_metadata(meta, policy_path)
        if spec is None:
            raise ValueError(f"{policy_path} carries no task spec: give --task")
    check_policy_matches_spec(meta, spec, policy_path)
    return spec, meta


def evaluate_policy(policy_path: str | os.PathLike, task: str | TaskSpec | None = None, episodes: int = 10,
                    seed: int = 0, out_dir: str | os.PathLike | None = None, horizon: int = 0,
                    first_episode: int = 0, record_bag: str | os.PathLike | None = None, processes: bool = False,
                    domain_id: int | None = None, context: Any = None, stall_timeout_s: float = 60.0,
                    connect_timeout_s: float = 120.0, progress: bool = False,
                    on_episode: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Evaluate an exported policy over topics; returns the eval_info dict (and writes it to out_dir).

    policy_path: the .pt2; task: spec name/path/TaskSpec (None: the spec embedded in the policy);
    episodes k = first_episode .. first_episode+episodes-1 of run seed `seed`; horizon: 0 = the spec's;
    record_bag: record the spec's topics to this (new) rosbag2 directory; processes: sim and policy node
    as separate processes; context: an initialised rclpy Context to use (else one is made on domain_id);
    on_episode(done, successes): called as episodes end (for a caller's own progress display).
    Raises EvaluationError if the loop stalls or a process dies; FileNotFoundError / ValueError on bad input.
    The topic names are fixed by the spec: two evaluations at once need different domain_ids. torch's
    thread count (the in-process policy node runs with 1) is restored on return.
    """
    import torch

    torch_threads = torch.get_num_threads()  # the in-process policy node sets 1 thread: restored at the end
    policy_path = str(policy_path)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kind = executor_kind()  # a bad FDQ_EXECUTOR fails here, before anything is created
    spec, meta = _resolve_spec(policy_path, task)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    bag_final = Path(record_bag) if record_bag else None
    if bag_final is not None and bag_final.exists():
        raise FileExistsError(f"{bag_final} exists already: choose another --record-bag or delete it")
    if bag_final is not None:
        bag_final.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".fdq_eval.", dir=(bag_final.parent if bag_final else None)))

    own_context = context is None
    if own_context:
        context = rclpy.context.Context()
        kw: dict[str, Any] = {"args": [], "context": context}
        if domain_id is not None:
            kw["domain_id"] = int(domain_id)
        rclpy.init(**kw)
    if domain_id is None:
        domain_id = context.get_domain_id()
    executor = make_executor(context, kind)
    nodes: list[Any] = []
    procs: dict[str, subprocess.Popen] = {}
    sim = policy = recorder = None
    completed = False
    t0 = time.monotonic()
    try:


        monitor = EpisodeMonitor(spec, seed, context=context)
        nodes.append(monitor)
        if bag_final is not None:
            recorder = RecorderNode(spec, context=context, parameter_overrides=[
                P("out", value=str(work / bag_final.name)), P("compress", value=True)])
            nodes.append(recorder)
        sim_params = {"seed": int(seed), "first_episode": int(first_episode), "max_episodes": int(episodes),
                      "horizon": int(horizon), "mode": "lockstep"}
        if processes:
            spec_file = work / f"{spec.name}_task_spec.yaml"
            spec_file.write_text(spec.to_yaml())
            env = _child_env(domain_id)
            ros = ["--ros-args", "--log-level", "warn"]
            sim_cmd = [sys.executable, "-m", "fdq_ros.nodes.sim_arm", *ros, "-p", f"task:={spec_file}",
                       *[a for k, v in sim_params.items() for a in ("-p", f"{k}:={v}")],
                       "-p", "wait_for_subscribers:=0"]
            pol_cmd = [sys.executable, "-m", "fdq_ros.nodes.policy", *ros, "-p", f"policy:={policy_path}",
                       "-p", f"task:={spec_file}", "-p", "mode:=lockstep", "-p", "diagnostics_period_s:=0.5"]
            for name, cmd in (("sim_arm", sim_cmd), ("policy", pol_cmd)):
                procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                               text=True, start_new_session=True)
        else:

            sim = SimArmNode(spec, context=context, parameter_overrides=[
                *[P(k, value=v) for k, v in sim_params.items()], P("wait_for_subscribers", value=0)])
            policy = PolicyNode(spec, context=context, parameter_overrides=[
                P("policy", value=policy_path), P("mode", value="lockstep")])
            nodes += [sim, policy]
        for n in nodes:
            executor.add_node(n)

        rec_topics = set(recorder.topics) if recorder is not None else set()
        obs_topics = list(spec.observation_topics)

        def connected() -> bool:
            _check_alive(procs)
            if sim is not None:  # one process: the publishers' matched counts are exact
                for topic, pub in sim._pubs.items():
                    want = (topic in obs_topics) + (topic == monitor.task_topic) + (topic in rec_topics)
                    if pub.get_subscription_count() < want:
                        return False
                return policy.pub.get_subscription_count() >= 1 + (spec.command.topic in rec_topics)
            m = monitor
            return (all(_node_on(m, t, "policy", "sub") and _node_on(m, t, "sim_arm", "pub") for t in obs_topics)
                    and _node_on(m, spec.command.topic, "sim_arm", "sub")
                    and _node_on(m, spec.command.topic, "policy", "pub")
                    and _node_on(m, monitor.task_topic, "sim_arm", "pub")
                    and all(m.count_publishers(t) >= 1 for t in rec_topics))

        if not spin_until(executor, connected, connect_timeout_s):
            raise EvaluationError(f"sim arm, policy node and monitor did not connect within {connect_timeout_s:g} s "
                                  "(ROS_DOMAIN_ID shared with another run? ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST?)"
                                  + _outputs(procs))
        if sim is not None:
            sim.start()
        else:  # start the first episode through the sim's reset service once everything is matched
            spin_until(executor, lambda: False, 0.5)  # let the far ends finish matching what we see
            _call_reset(executor, monitor, connect_timeout_s, procs)
        monitor.last_progress = t_loop = time.monotonic()
        setup_s = t_loop - t0
        bar = _progress(episodes, spec.name, progress)
        done = 0
        while len(monitor.tally.finished) < episodes:
            spin_until(executor, lambda: True, 0.0)  # raises once Ctrl-C has shut the context down
            executor.spin_once(timeout_sec=0.1)
            if len(monitor.tally.finished) != done:
                bar.update(len(monitor.tally.finished) - done)
                done = len(monitor.tally.finished)
                successes = sum(e["success"] for e in monitor.tally.finished)
                bar.set_postfix(success=f"{successes}/{done}")
                if on_episode is not None:
                    on_episode(done, successes)
            _check_alive(procs)
            if time.monotonic() - monitor.last_progress > stall_timeout_s:
                raise EvaluationError(
                    f"no task state for {stall_timeout_s:g} s after {monitor.task_messages} messages "
                    f"({done}/{episodes} episodes done): the lock-step loop stalled (policy diagnostics: "
                    f"{monitor.policy_diagnostics or (policy.diagnostics() if policy else 'none')})" + _outputs(procs))
        bar.close()
        loop_s = time.monotonic() - t_loop
        if policy is not None:
            policy_diag = {k: v for k, v in policy.diagnostics().items()}
        else:
            n0 = monitor.diagnostics_received
            spin_until(executor, lambda: monitor.diagnostics_received > n0 + 1, 3.0)
            policy_diag = dict(monitor.policy_diagnostics)
        if recorder is not None:
            expected = {monitor.task_topic: monitor.task_messages}
            if sim is not None:
                expected = {t: n for t, n in sim.published.items() if t in rec_topics}
            if not spin_until(executor, lambda: all(recorder.counts.get(t, 0) >= n for t, n in expected.items()),
                               30.0):
                raise EvaluationError(f"recorder missed messages: recorded {recorder.counts}, expected {expected}")
            recorder.writer.set_custom_data("fdq.evaluate", json.dumps(
                {"policy": policy_path, "seed": seed, "episodes": episodes, "first_episode": first_episode}))
            recorder.close()
        sim_counts = dict(sim.counts) if sim is not None else None
        completed = True
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    finally:
        close_nodes(executor, nodes, context if own_context else None)
        exit_codes = _stop(procs)
        torch.set_num_threads(torch_threads)
        if bag_final is not None and (work / bag_final.name).is_dir() and completed:
            os.replace(work / bag_final.name, bag_final)
        shutil.rmtree(work, ignore_errors=True)

    per_episode = sorted(monitor.tally.finished, key=lambda e: e["episode"])
    agg = aggregate(per_episode)
    agg.update(setup_s=setup_s, loop_s=loop_s, wall_s=time.monotonic() - t0, steps=monitor.tally.steps,
               steps_per_s=monitor.tally.steps / max(loop_s, 1e-9))
    info: dict[str, Any] = {
        "policy": policy_path, "task": spec.name, "task_spec_fingerprint": spec.fingerprint(),
        "algo": meta.get("algo"), "policy_step": meta.get("step"), "seed": int(seed),
        "first_episode": int(first_episode), "episodes": int(episodes),
        "horizon": int(horizon) or spec.horizon, "mode": "processes" if processes else "one_process",
        "reward": "spec reward signal" if spec.reward.signal is not None else "success",
        "record_bag": str(bag_final) if bag_final is not None else None,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "per_episode": per_episode, "aggregated": agg, "policy_diagnostics": policy_diag,
        "sim_counts": sim_counts, "exit_codes": exit_codes or None,
    }
    if out is not None:
        info["plot"] = EVAL_PLOT
        plot_evaluation(info, out / EVAL_PLOT)
        atomic_write_text(out / EVAL_INFO, json.dumps(info, indent=1, default=_json_default) + "\n")
    return info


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
    return codes


def _progress(total: int, name: str, enabled: bool) -> Any:

    return progress_bar(total, f"evaluate {name}", "ep", enabled=enabled)


# --------------------------------------------------------------------------------------------
# Command line: plain flags, or `--ros-args -p ...` / `--params-file` (ros2 run fdq_ros evaluate)
# --------------------------------------------------------------------------------------------

_PARAMS = {  # name: (default, description)
    "policy": ("", "exported policy (.pt2)"),
    "task": ("", "task name or spec path (empty: the spec embedded in the policy)"),
    "episodes": (10, "number of episodes"),
    "seed": (0, "run seed: episode k of seed s starts from the same state every time"),
    "first_episode": (0, "index of the first episode"),
    "horizon": (0, "steps per episode (0: the spec's horizon)"),
    "out": ("", "output directory for eval_info.json and eval.png"),
    "record_bag": ("", "also record the evaluation to this new rosbag2 directory"),
    "processes": (False, "run the sim arm and the policy node as separate processes"),
}


def _ros_parameters(argv: list[str]) -> dict[str, Any]:


    ctx = rclpy.context.Context()
    rclpy.init(args=["fdq-evaluate", *argv], context=ctx)
    try:
        node = Node("evaluate", context=ctx)
        out: dict[str, Any] = {}
        for name, (default, desc) in _PARAMS.items():
            declare = declare_bool if isinstance(default, bool) else declare_int if isinstance(default, int) \
                else declare_str
            out[name] = declare(node, name, default, desc)
        node.destroy_node()
        return out
    finally:
        ctx.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:
        try:
            p = _ros_parameters(argv)
        except Exception as exc:  # noqa: BLE001 - bad parameter value/type
            print(f"evaluate: {exc}", file=sys.stderr)
            return 2
    else:
        parser = argparse.ArgumentParser(prog="fdq-evaluate", description=__doc__.split("\n\n")[0],
                                         formatter_class=argparse.RawDescriptionHelpFormatter)
        parser.add_argument("--policy", required=True, help=_PARAMS["policy"][1])
        parser.add_argument("--task", default="", help=_PARAMS["task"][1])
        parser.add_argument("--episodes", type=int, default=10, help=_PARAMS["episodes"][1])
        parser.add_argument("--seed", type=int, default=0, help=_PARAMS["seed"][1])
        parser.add_argument("--first-episode", type=int, default=0, help=_PARAMS["first_episode"][1])
        parser.add_argument("--horizon", type=int, default=0, help=_PARAMS["horizon"][1])
        parser.add_argument("--out", default="", help=_PARAMS["out"][1] + " (default: <policy dir>/eval)")
        parser.add_argument("--record-bag", default="", help=_PARAMS["record_bag"][1])
        parser.add_argument("--processes", action="store_true", help=_PARAMS["processes"][1])
        parser.add_argument("--quiet", action="store_true", help="no progress bar")
        a = parser.parse_args(argv)
        p = {"policy": a.policy, "task": a.task, "episodes": a.episodes, "seed": a.seed,
             "first_episode": a.first_episode, "horizon": a.horizon, "out": a.out, "record_bag": a.record_bag,
             "processes": a.processes, "quiet": a.quiet}
    if not p["policy"]:
        print("evaluate: set the policy (--policy or -p policy:=...)", file=sys.stderr)
        return 2
    out = p["out"] or str(Path(p["policy"]).resolve().parent / "eval")


    interrupt_on_signals()


    try:
        info = evaluate_policy(p["policy"], p["task"] or None, episodes=p["episodes"], seed=p["seed"], out_dir=out,
                               horizon=p["horizon"], first_episode=p["first_episode"],
                               record_bag=p["record_bag"] or None, processes=p["processes"],
                               progress=not p.get("quiet", False))
    except (FileNotFoundError, FileExistsError, TaskSpecError, PolicyMismatchError, ValueError,
            EvaluationError) as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        print("evaluate: interrupted; nothing written", file=sys.stderr)
        return 130
    agg = info["aggregated"]
    print(f"{info['task']}: success rate {100 * agg['success_rate']:.1f}% ({agg['successes']}/{agg['episodes']}), "
          f"return {agg['return_mean']:.3f} +- {agg['return_std']:.3f}, shaped return {agg['shaped_return_mean']:.2f}, "
          f"length {agg['length_mean']:.1f}; {agg['steps']} steps in {agg['loop_s']:.1f} s "
          f"({agg['steps_per_s']:.0f} steps/s, {info['mode']})")
    print(f"wrote {Path(out) / EVAL_INFO} and {Path(out) / EVAL_PLOT}"
          + (f"; bag {info['record_bag']}" if info["record_bag"] else ""))
    return 0 if not math.isnan(agg.get("success_rate", float("nan"))) else 1


if __name__ == "__main__":
    sys.exit(main())
