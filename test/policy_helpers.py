"""A tiny exported policy for the task spec, and a peer node that plays the sim's observation side."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import TaskSpec


def train_tiny_policy(spec: TaskSpec, out_dir: Path, steps: int = 10, seed: int = 0) -> Path:
    """Train a few steps on random data with the spec's feature names; the exported .pt2 carries the spec."""
    from fdq_core.data import TransitionDataset
    from fdq_core.training import TrainConfig, Trainer

    rng = np.random.default_rng(seed)
    n = 200
    ds = TransitionDataset(rng.normal(size=(n, spec.obs_dim)), rng.uniform(-1, 1, (n, spec.act_dim)),
                           rng.normal(size=n), rng.normal(size=(n, spec.obs_dim)), np.zeros(n, bool),
                           np.zeros(n, bool), feature_names=spec.feature_names)
    cfg = TrainConfig(total_steps=steps, batch_size=32, log_interval=steps, checkpoint_interval=steps,
                      progress=False, seed=seed)
    meta = {"task_spec": spec.to_yaml(), "task_spec_fingerprint": spec.fingerprint()}
    res = Trainer(cfg, ds, out_dir, metadata=meta).run()
    assert res.policy_path is not None
    return Path(res.policy_path)


def observation_messages(spec: TaskSpec, obs: np.ndarray, stamp_ns: int) -> dict[str, Any]:
    """One message per observation topic carrying `obs` (inverse of the spec's extraction)."""
    out: dict[str, Any] = {}
    start = 0
    fields: dict[str, tuple[list[str], list[float], list[str] | None]] = {}
    for f in spec.observation:
        vals = obs[start:start + f.dim]
        start += f.dim
        flds, vs, names = fields.setdefault(f.topic, ([], [], None if f.names is None else []))
        flds.extend(f.fields)
        vs.extend(float(v) for v in vals)
        if f.names is not None:
            fields[f.topic] = (flds, vs, (names or []) + list(f.names))
    for topic, (flds, vs, names) in fields.items():
        msgtype = spec.observation_topics[topic]
        if names:  # named arrays: fill the names at the indices the spec reads
            msg = cv.build_message(msgtype, flds, vs, stamp_ns, names=_names_for(flds, names))
        else:
            msg = cv.build_message(msgtype, flds, vs, stamp_ns)
        out[topic] = msg
    return out


def _names_for(fields: list[str], names: list[str]) -> list[str]:
    # build_message pairs names[k] with fields[k]; unnamed fields (none in our specs) get "".
    return list(names) + [""] * (len(fields) - len(names))




def nan_policy_file(spec: TaskSpec, good: Path, out: Path) -> Path:
    """A verified policy file whose every command is NaN, with `good`'s metadata: what an older
    release, or a run that diverged before training checked for it, could have exported (fdq's own
    export now refuses to write one)."""
    import torch

    from fdq_core.export import load_policy, save_program

    class NanActor(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return obs[:, : spec.act_dim] * float("nan")

    batch = torch.export.Dim("batch", min=1, max=65536)
    program = torch.export.export(NanActor(), (torch.zeros(2, spec.obs_dim),), dynamic_shapes=({0: batch},))
    return save_program(program, out, load_policy(good)[1])


class Peer:
    """The sim's side: publishes observations, collects commands and diagnostics."""

    def __init__(self, spec, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.spec = spec
        self.node = Node("peer", context=context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {t: self.node.create_publisher(cv.message_class(ty), t, qos)
                     for t, ty in spec.observation_topics.items()}
        self.commands = []
        self.diagnostics = []
        self.node.create_subscription(JointState, spec.command.topic, self.commands.append, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)

    def publish(self, obs, stamp, only=None):
        for topic, msg in observation_messages(self.spec, obs, stamp).items():
            if only is None or topic in only:
                self.pubs[topic].publish(msg)

    def connected(self, policy_node):
        return all(p.get_subscription_count() >= 1 for p in self.pubs.values()) \
            and policy_node.pub.get_subscription_count() >= 1

    def last_status(self):
        s = self.diagnostics[-1].status[0]
        return s, {kv.key: kv.value for kv in s.values}


def setup_policy_node(ros_context, spec, policy_path, overrides=(), **params):
    """A policy node on `policy_path` (PolicyNodeConfig fields in `params`, ROS parameter overrides),
    a connected Peer and an executor holding both: (node, peer, executor)."""
    from rclpy.executors import SingleThreadedExecutor

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.nodes.runtime import spin_until

    node = PolicyNode(config=PolicyNodeConfig(**{"policy": str(policy_path), "diagnostics_period_s": 0.2, **params}),
                      context=ros_context, parameter_overrides=list(overrides))
    peer = Peer(spec, ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    assert spin_until(ex, lambda: peer.connected(node)), "policy node and peer did not connect"
    return node, peer, ex


def teardown_policy_node(node, peer, ex) -> None:
    ex.shutdown()
    node.destroy_node()
    peer.node.destroy_node()
