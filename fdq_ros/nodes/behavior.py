"""Behaviour node: runs a scripted (noisy) expert on the task spec's topics."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from fdq_core.config_cli import check_finite
from fdq_ros.nodes.commands import CommandPublisher
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.nodes.runtime import run_node
from fdq_ros.sim.arm import TASK_STATE
from fdq_ros.sim.experts import NoisyPolicy, behaviour_rng, level_of, make_expert
from fdq_ros.spec import codec as cv
from fdq_ros.spec.observation import StampedObservations
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec


@dataclass
class BehaviorConfig:
    """The behaviour node's parameters (`ros2 run fdq_ros behavior --ros-args -p name:=value`)."""

    task: str = "lift"  # task name (config/<task>.yaml) or path to a task spec
    seed: int = 0  # noise seed; episode k's noise depends only on (seed, k)
    noise_sigma: float = 0.0  # Gaussian action noise std (used without noise_levels)
    epsilon: float = 0.0  # probability of a uniform random action per step
    # noise levels (sigma) run in order, episodes_per_level episodes each; [0.0] with episodes_per_level 0
    # means noise_sigma throughout
    noise_levels: list[float] = field(default_factory=lambda: [0.0])
    episodes_per_level: int = 0  # episodes per noise level (0: always noise_sigma)
    first_episode: int = 0  # episode index of the first level's first episode

    def __post_init__(self) -> None:
        check_finite(self)
        if self.noise_sigma < 0 or any(v < 0 for v in self.noise_levels) or not (0 <= self.epsilon <= 1):
            raise ValueError("behavior: noise_sigma / noise_levels must be >= 0 and epsilon in [0, 1]")


class BehaviorNode(Node):
    """Runs a scripted (noisy) policy: observation topics in, one stamped command per state out."""

    def __init__(self, spec: TaskSpec | None = None, config: BehaviorConfig | None = None, **kwargs: Any) -> None:
        super().__init__("behavior", **node_kwargs(config, kwargs))
        self.config = c = load_config(self, BehaviorConfig)
        self.seed, self.sigma, self.epsilon = c.seed, c.noise_sigma, c.epsilon
        self.levels = [float(v) for v in c.noise_levels]
        self.episodes_per_level, self.first_episode = c.episodes_per_level, c.first_episode
        self.spec = spec if spec is not None else load_task_spec(c.task)
        self.policy = NoisyPolicy(make_expert(self.spec), self.spec.command.low, self.spec.command.high,
                                  self.sigma, self.epsilon)
        self.assembler = StampedObservations(self.spec)
        self._cv = cv
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.topics = list(self.assembler.topics)
        for topic in self.topics:
            msg_cls = cv.message_class(self.spec.observation_topics[topic])
            self.create_subscription(msg_cls, topic, partial(self._on_obs, topic), qos)
        if self.spec.episode is None:
            raise ValueError(f"behavior: task spec {self.spec.source} has no episode signal; the scripted "
                             "expert needs it to follow the episodes")
        self.episode_signal = self.spec.episode
        self.task_topic = self.episode_signal.topic
        if self.task_topic != TASK_STATE:
            self.get_logger().warning(f"episode signal on {self.task_topic}, not {TASK_STATE}")
        self.create_subscription(JointState, self.task_topic, self._on_task_state, qos)
        self.commands = CommandPublisher(self, self.spec, qos)  # every command part on its own topic
        self.pub = self.commands.step_publisher
        self._feature_slices = list(self.spec.feature_slices.items())
        self._pending_obs: dict[int, np.ndarray] = {}
        self._pending_task: dict[int, Any] = {}
        self.episode: int | None = None
        self.published = 0
        self.current_sigma = self.sigma
        self.level_results: dict[float, tuple[int, int]] = {}

    def _on_obs(self, topic: str, msg: Any) -> None:
        out = self.assembler.add(topic, msg)
        if out is not None:
            self._pending_obs[out[0]] = out[1]
            self._try_act(out[0])

    def _on_task_state(self, msg: Any) -> None:
        stamp = self._cv.header_stamp_ns(msg)
        self._pending_task[stamp] = msg
        self._try_act(stamp)

    def _try_act(self, stamp: int) -> None:
        if stamp not in self._pending_obs or stamp not in self._pending_task:
            return
        obs = self._pending_obs.pop(stamp)
        task = self._pending_task.pop(stamp)
        for d in (self._pending_obs, self._pending_task):  # drop anything older
            for k in [k for k in d if k < stamp]:
                del d[k]
        spec = self.spec
        episode = int(self._cv.extract_signal(task, self.episode_signal))
        ended = any(self._cv.extract_signal(task, spec.signals[k]) > 0.5
                    for k in ("terminated", "truncated") if k in spec.signals)
        if episode != self.episode:
            self.episode = episode
            sigma = self.sigma
            if self.episodes_per_level > 0:
                sigma = self.levels[level_of(episode, self.levels, self.episodes_per_level, self.first_episode)]
            self.current_sigma = sigma
            self.policy.reset(behaviour_rng(self.seed, episode), sigma=sigma)
        if ended:
            self._tally(spec.success.is_set(float(self._cv.extract_signal(task, spec.success))))
            return  # the sim resets (or waits for a reset); no command for a terminal state
        named = {name: obs[sl] for name, sl in self._feature_slices}
        action = self.policy.act(named)
        self.commands.publish(np.asarray(action, dtype=np.float64), stamp)
        self.published += 1

    def _tally(self, success: bool) -> None:
        """Success per noise level, logged at every episode end."""
        key = self.current_sigma
        done, ok = self.level_results.get(key, (0, 0))
        self.level_results[key] = (done + 1, ok + int(success))
        table = ", ".join(f"sigma {k:g}: {o}/{d}" for k, (d, o) in sorted(self.level_results.items(), reverse=True))
        self.get_logger().info(f"episode {self.episode} {'success' if success else 'failure'}; {table}")


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros behavior --ros-args -p task:=lift -p noise_sigma:=0.3`."""

    run_node(BehaviorNode, "behavior", args)  # ValueError covers bad parameters and TaskSpecError


if __name__ == "__main__":
    main()
