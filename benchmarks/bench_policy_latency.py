"""Policy node latency: observation published -> command received, vs a bare rclpy ping-pong.

    python -m benchmarks.bench_policy_latency --rounds 5 --iters 300 [--policy run/policy.pt2]

Each round trip publishes one observation set of the task spec (Lift: two PoseStamped, a JointState and
a Vector3Stamped with the same stamp) and waits for the command (a JointState) that answers that stamp.

Servers:
  bare:   a plain rclpy node that waits for the same four messages and publishes a pre-built JointState
          with that stamp (no extraction, no inference: the floor for this message pattern)
  policy: the policy node (lock-step), exported policy with the default network
Placement:
  1proc:  client and server nodes on one executor in this process
  2proc:  the server in its own process (`python -m ...`), the client here
Executor (--executors): events (rclpy's EventsExecutor, what fdq's nodes and tools spin on by default) and/or
single (SingleThreadedExecutor), used by client and server alike, so each ratio compares like with like.
Every setup has its own DDS domain; rounds run bare/policy x 1proc/2proc x executors interleaved, and the table
shows the median over rounds of each round's p50/p90/p99, the ratio of those p50 medians to the bare
ping-pong in the same placement, and the median of the per-round (paired) p50 ratios. Inference alone (the node's flat fast path and the exported module as loaded) is
timed in a loop. JSON goes to benchmarks/results/policy_latency.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fdq_core.atomic import atomic_write_text

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.pop("RMW_IMPLEMENTATION", None)

REPO = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results" / "policy_latency.json"


def _qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def make_bare_server(spec: Any, context: Any) -> Any:
    """The floor: same subscriptions and publication as the policy node, nothing in between."""
    from rclpy.node import Node

    from fdq_ros.spec import codec as cv

    node = Node("bare_server", context=context)
    topics = list(spec.observation_topics)
    last = dict.fromkeys(topics, -1)
    answered = [-1]
    cmd = cv.make_command(spec, spec.command.safe_command, 0)
    pub = node.create_publisher(cv.message_class(spec.command.type), spec.command.topic, _qos())

    def make_cb(topic: str) -> Any:
        def cb(msg: Any) -> None:
            st = msg.header.stamp
            stamp = st.sec * 1_000_000_000 + st.nanosec
            last[topic] = stamp
            if stamp == answered[0] or any(v != stamp for v in last.values()):
                return
            answered[0] = stamp
            cmd.header.stamp = st
            pub.publish(cmd)
        return cb

    for t in topics:
        node.create_subscription(cv.message_class(spec.observation_topics[t]), t, make_cb(t), _qos())
    node.pub = pub
    return node


class Client:
    """Publishes observation sets and times the command that answers each."""

    def __init__(self, spec: Any, context: Any) -> None:
        import numpy as np
        from rclpy.node import Node

        from fdq_ros.spec import codec as cv

        sys.path.insert(0, str(REPO / "test"))
        from policy_helpers import observation_messages

        self.node = Node("latency_client", context=context)
        self.msgs = observation_messages(spec, np.random.default_rng(0).normal(size=spec.obs_dim) * 0.1, 1)
        self.pubs = [(self.node.create_publisher(cv.message_class(spec.observation_topics[t]), t, _qos()), m)
                     for t, m in self.msgs.items()]
        self.got: dict[int, float] = {}
        self.cmd_topic = spec.command.topic
        self.node.create_subscription(cv.message_class(spec.command.type), spec.command.topic, self._on_cmd, _qos())
        self.stamp = 0

    def _on_cmd(self, msg: Any) -> None:
        st = msg.header.stamp
        self.got[st.sec * 1_000_000_000 + st.nanosec] = time.perf_counter()

    def connected(self, server_pub: Any | None = None) -> bool:
        ok = all(p.get_subscription_count() >= 1 for p, _ in self.pubs)
        if server_pub is not None:
            return ok and server_pub.get_subscription_count() >= 1
        return ok and self.node.count_publishers(self.cmd_topic) >= 1

    def round_trip(self, executor: Any, timeout_s: float = 1.0) -> float | None:
        from fdq_ros.spec import codec as cv

        self.stamp += 1_000_000
        stamp = cv.ns_to_stamp(self.stamp)
        for _p, m in self.pubs:
            m.header.stamp = stamp
        t0 = time.perf_counter()
        for p, m in self.pubs:
            p.publish(m)
        deadline = t0 + timeout_s
        while self.stamp not in self.got:
            executor.spin_once(timeout_sec=0.05)
            if time.perf_counter() > deadline:
                return None
        return self.got.pop(self.stamp) - t0


class Setup:
    """One server kind in one placement, on its own DDS domain."""

    def __init__(self, kind: str, placement: str, executor: str, spec: Any, policy_path: str, domain: int) -> None:

        from fdq_ros.nodes.runtime import EXECUTOR_ENV, NodeGraph, child_env

        self.kind, self.placement, self.proc = kind, placement, None
        self.graph = NodeGraph(domain_id=domain, kind=executor)
        self.context, self.executor = self.graph.context, self.graph.executor
        self.nodes = []
        server_pub = None
        if placement == "1proc":
            if kind == "bare":
                server = make_bare_server(spec, self.context)
            else:
                from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

                server = PolicyNode(spec, config=PolicyNodeConfig(policy=policy_path, qos_depth=10), context=self.context)
            self.nodes.append(server)
            server_pub = server.pub
        else:
            env = dict(child_env(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
            env[EXECUTOR_ENV] = executor
            if kind == "bare":
                cmd = [sys.executable, "-m", "benchmarks.bench_policy_latency", "--serve-bare"]
            else:
                cmd = [sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p", f"policy:={policy_path}",
                       "-p", "task:=lift"]
            self.proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                         text=True)
        self.client = Client(spec, self.context)
        self.nodes.append(self.client.node)
        for n in self.nodes:
            self.graph.add(n)
        deadline = time.monotonic() + 120
        while not self.client.connected(server_pub):
            self.executor.spin_once(timeout_sec=0.05)
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"{kind} server exited: {self.proc.stderr.read()[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind}/{placement}: client and server did not connect")
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        while self.client.round_trip(self.executor, timeout_s=2.0) is None:  # warm up until answered
            if time.monotonic() > deadline:
                raise RuntimeError(f"{kind}/{placement}: no answer")

    def run(self, iters: int) -> tuple[list[float], int]:
        lat, lost = [], 0
        for _ in range(iters):
            dt = self.client.round_trip(self.executor)
            if dt is None:
                lost += 1
            else:
                lat.append(dt)
        return lat, lost

    def close(self) -> None:
        self.graph.close()
        if self.proc is not None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _pct(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def inference_times(policy_path: str, n: int = 3000) -> dict[str, float]:
    """Median/p99 of LoadedPolicy.infer() per backend (numpy flat graph, torch flat graph, the exported
    module as torch.export loads it), interleaved."""
    import numpy as np

    from fdq_core.inference import LoadedPolicy

    pols = {b: LoadedPolicy(policy_path, num_threads=1, backend=b) for b in ("numpy", "torch", "module")}
    times: dict[str, list[float]] = {b: [] for b in pols}
    for _rep in range(5):
        for b, p in pols.items():
            for _ in range(50):
                p.infer()
            for _ in range(n // 5):
                t0 = time.perf_counter()
                p.infer()
                times[b].append(time.perf_counter() - t0)
    out: dict[str, float] = {}
    for b, ts in times.items():
        out[f"{b}_us_p50"] = float(np.median(ts) * 1e6)
        out[f"{b}_us_p99"] = _pct(ts, 99) * 1e6
    return out


def node_cpu_per_step(spec: Any, policy_path: str, steps: int = 2000) -> dict[str, float]:
    """CPU time (this thread, so robust to other processes' load) of one step's callbacks with the
    publisher stubbed out: the four observation callbacks, and for the policy node inference + command."""
    import numpy as np
    import rclpy

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    sys.path.insert(0, str(REPO / "test"))
    from policy_helpers import observation_messages

    class _Stub:
        def publish(self, msg: Any) -> None:
            pass

    ctx = rclpy.context.Context()
    rclpy.init(args=[], context=ctx, domain_id=99)
    out: dict[str, float] = {}
    try:
        bare = make_bare_server(spec, ctx)
        pol = PolicyNode(spec, config=PolicyNodeConfig(policy=policy_path), context=ctx)
        msgs = observation_messages(spec, np.random.default_rng(0).normal(size=spec.obs_dim) * 0.1, 1)
        for name, node in (("bare", bare), ("policy", pol)):
            cbs = {t: s.callback for s in node.subscriptions for t in [s.topic_name] if t in msgs}
            # the bare server publishes through the closure's `pub`; swap the publisher object's method
            node.pub.publish = _Stub().publish
            samples = []
            for rep in range(10):
                t0 = time.thread_time_ns()
                for k in range(steps // 10):
                    stamp = (rep * steps + k + 2) * 1000
                    for t, m in msgs.items():
                        m.header.stamp.sec, m.header.stamp.nanosec = 0, stamp
                        cbs[t](m)
                samples.append((time.thread_time_ns() - t0) / (steps // 10) / 1e3)
            out[f"{name}_cpu_us_per_step"] = statistics.median(samples)
            if name == "policy":
                out["policy_commands"] = float(node.counts["commands"])
        for n in (bare, pol):
            n.destroy_node()
    finally:
        ctx.try_shutdown()
    return out


def _serve_bare() -> None:
    """The bare server as its own process, spun like every fdq node (the executor kind from the
    environment, as the policy node's)."""
    import rclpy

    from fdq_ros.nodes.runtime import run_node
    from fdq_ros.spec.task_spec import load_task_spec

    run_node(lambda: make_bare_server(load_task_spec("lift"), rclpy.get_default_context()), "bare_server", [])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="", help="exported policy (.pt2); default: train a tiny one (default net)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--iters", type=int, default=300, help="round trips per setup per round")
    parser.add_argument("--executors", default="events,single", help="comma-separated: events, single")
    parser.add_argument("--domain-base", type=int, default=60, help="setups use domains base, base+1, ...")
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--serve-bare", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve_bare:
        _serve_bare()
        return 0
    import torch

    from fdq_ros.spec.task_spec import load_task_spec

    torch.set_num_threads(1)
    spec = load_task_spec("lift")
    tmp_dir = tempfile.TemporaryDirectory(prefix="bench_policy_")  # removed when the script exits
    tmp = Path(tmp_dir.name)
    policy_path = args.policy
    if not policy_path:
        sys.path.insert(0, str(REPO / "test"))
        from policy_helpers import train_tiny_policy

        policy_path = str(train_tiny_policy(spec, tmp / "run", steps=10))
    executors = [e for e in args.executors.split(",") if e]
    names = [(kind, place, ex) for ex in executors for place in ("1proc", "2proc") for kind in ("bare", "policy")]
    setups = {}
    try:
        for i, (kind, place, ex) in enumerate(names):
            setups[(kind, place, ex)] = Setup(kind, place, ex, spec, policy_path, args.domain_base + i)
        per_round: dict[tuple[str, str, str], list[dict[str, float]]] = {k: [] for k in names}
        lost = dict.fromkeys(names, 0)
        for r in range(args.rounds):
            for k in (names if r % 2 == 0 else names[::-1]):  # A B A B ..., alternating order too
                lat, n_lost = setups[k].run(args.iters)
                lost[k] += n_lost
                per_round[k].append({"p50": _pct(lat, 50), "p90": _pct(lat, 90), "p99": _pct(lat, 99)})
    finally:
        for s in setups.values():
            s.close()
    inf = inference_times(policy_path)
    cpu = node_cpu_per_step(spec, policy_path)
    rows = []
    for kind, place, ex in names:
        med = {q: statistics.median(x[q] for x in per_round[(kind, place, ex)]) * 1e3 for q in ("p50", "p90", "p99")}
        rows.append({"server": kind, "placement": place, "executor": ex, **{f"{q}_ms": v for q, v in med.items()},
                     "lost": lost[(kind, place, ex)]})
    for row in rows:
        bare = next(b for b in rows if b["server"] == "bare" and b["placement"] == row["placement"]
                    and b["executor"] == row["executor"])
        row["p50_ratio_vs_bare"] = row["p50_ms"] / bare["p50_ms"]
        # Paired: each round's p50 over the bare p50 of the same round (robust to load drifting between rounds).
        mine = per_round[(row["server"], row["placement"], row["executor"])]
        floor = per_round[("bare", row["placement"], row["executor"])]
        row["p50_ratio_paired_median"] = statistics.median(a["p50"] / b["p50"] for a, b in zip(mine, floor, strict=True))
    print("| server | placement | executor | p50 ms | p90 ms | p99 ms | p50 / bare | paired p50 ratio | lost |\n"
          "|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['server']} | {r['placement']} | {r['executor']} | {r['p50_ms']:.3f} | {r['p90_ms']:.3f} | {r['p99_ms']:.3f} | "
              f"{r['p50_ratio_vs_bare']:.2f}x | {r['p50_ratio_paired_median']:.2f}x | {r['lost']} |")
    print("inference alone (p50/p99 us): " + ", ".join(
        f"{b} {inf[f'{b}_us_p50']:.0f}/{inf[f'{b}_us_p99']:.0f}" for b in ("numpy", "torch", "module"))
        + "  (numpy: the node's default flat graph; torch: bit-identical flat graph; module: the exported program as loaded)")
    print(f"CPU per step without transport (this thread): bare callbacks {cpu['bare_cpu_us_per_step']:.1f} us, "
          f"policy node {cpu['policy_cpu_us_per_step']:.1f} us (4 callbacks + inference + command)")
    result = {"rows": rows, "inference": inf, "cpu_per_step": cpu, "rounds": args.rounds, "iters": args.iters,
              "per_round": {"/".join(k): v for k, v in per_round.items()},
              "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "load_avg": os.getloadavg()}, "policy": "tiny default-net" if not args.policy else policy_path,
              "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    out = Path(args.out)
    atomic_write_text(out, json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
