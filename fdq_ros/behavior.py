"""Scripted behaviour policies (Lift, Can) with noise levels, and the node that runs them on topics.

Why: robomimic's machine-generated (MG) datasets cannot be downloaded here; scripted experts plus
Gaussian action noise (and optional epsilon-random actions) at several levels give mixed-quality
data the same way (an equal number of episodes per level, like MG's checkpoints). The node drives
the sim over the same topics a learned policy would, reading its observation through the task
spec, so nothing privileged leaks in except the task's fixed geometry (the Can target bin).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fdq_ros.task_spec import TaskSpec, load_task_spec

# Lift levels and Can levels that spread success from ~0 to ~100% (measured, see bags/README.md).
LIFT_LEVELS = (2.0, 1.0, 0.6, 0.3, 0.1)
CAN_LEVELS = (1.0, 0.8, 0.6, 0.45, 0.3, 0.1)
DEFAULT_LEVELS = {"lift": LIFT_LEVELS, "can": CAN_LEVELS}
# PickPlaceCan: centre of the Can's target bin quadrant (robosuite bin2, object id 3).
CAN_TARGET_XY = (0.1975, 0.4025)
POS_GAIN = 10.0  # OSC_POSE: an input of 1 moves 5 cm per step; 10 / m closes a 5 cm error in ~1 step


def _to_delta(target: np.ndarray, eef: np.ndarray, gain: float = POS_GAIN) -> np.ndarray:
    return np.clip(gain * (np.asarray(target) - np.asarray(eef)), -1.0, 1.0)


class ScriptedPolicy:
    """A phase-machine expert over named observation features (feature name -> values)."""

    object_key = ""

    def reset(self) -> None:
        self.phase = 0
        self.count = 0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class LiftExpert(ScriptedPolicy):
    """Lift: above the cube, descend, close the gripper, lift."""

    object_key = "cube_pos"

    def __init__(self) -> None:
        self.reset()

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        eef, cube = obs["robot0_eef_pos"], obs[self.object_key]
        a = np.zeros(7)
        if self.phase == 0:  # above the cube, gripper open
            target = cube + np.array([0.0, 0.0, 0.06])
            a[:3], a[6] = _to_delta(target, eef), -1.0
            if np.linalg.norm((target - eef)[:2]) < 0.01 and abs(target[2] - eef[2]) < 0.02:
                self.phase = 1
        elif self.phase == 1:  # descend around it
            target = cube + np.array([0.0, 0.0, -0.005])
            a[:3], a[6] = _to_delta(target, eef), -1.0
            if np.linalg.norm(target - eef) < 0.012:
                self.phase, self.count = 2, 0
        elif self.phase == 2:  # close
            a[:3], a[6] = _to_delta(cube, eef) * 0.5, 1.0
            self.count += 1
            if self.count >= 8:
                self.phase = 3
        else:  # lift
            target = np.array([eef[0], eef[1], cube[2] + 0.2])
            target[:2] += (cube - eef)[:2]
            a[:3], a[6] = _to_delta(target, eef), 1.0
            if np.linalg.norm((cube - eef)[:2]) > 0.05 and cube[2] < 0.84:  # lost it: start over
                self.phase = 0
        return a


class CanExpert(ScriptedPolicy):
    """PickPlaceCan: grasp, lift, carry over the target bin, lower, release, back off upwards."""

    object_key = "Can_pos"

    def __init__(self, target_xy: Sequence[float] = CAN_TARGET_XY) -> None:
        self.target_xy = np.asarray(target_xy, dtype=np.float64)
        self.reset()

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        eef, can = obs["robot0_eef_pos"], obs[self.object_key]
        a = np.zeros(7)
        carry_z = 1.02
        if self.phase == 0:  # above the can
            target = can + np.array([0.0, 0.0, 0.08])
            a[:3], a[6] = _to_delta(target, eef), -1.0
            if np.linalg.norm((target - eef)[:2]) < 0.01 and abs(target[2] - eef[2]) < 0.02:
                self.phase = 1
        elif self.phase == 1:  # descend
            target = can + np.array([0.0, 0.0, 0.0])
            a[:3], a[6] = _to_delta(target, eef), -1.0
            if np.linalg.norm(target - eef) < 0.012:
                self.phase, self.count = 2, 0
        elif self.phase == 2:  # close
            a[:3], a[6] = _to_delta(can, eef) * 0.5, 1.0
            self.count += 1
            if self.count >= 8:
                self.phase = 3
        elif self.phase == 3:  # lift straight up
            target = np.array([eef[0], eef[1], carry_z])
            a[:3], a[6] = _to_delta(target, eef), 1.0
            if eef[2] > carry_z - 0.03:
                self.phase = 4
            self._check_dropped(eef, can)
        elif self.phase == 4:  # carry over the bin
            target = np.array([self.target_xy[0], self.target_xy[1], carry_z])
            a[:3], a[6] = _to_delta(target, eef), 1.0
            if np.linalg.norm((target - eef)[:2]) < 0.02:
                self.phase = 5
            self._check_dropped(eef, can)
        elif self.phase == 5:  # lower into the bin
            target = np.array([self.target_xy[0], self.target_xy[1], 0.93])
            a[:3], a[6] = _to_delta(target, eef), 1.0
            if abs(target[2] - eef[2]) < 0.015:
                self.phase, self.count = 6, 0
            self._check_dropped(eef, can)
        elif self.phase == 6:  # release
            a[6] = -1.0
            self.count += 1
            if self.count >= 6:
                self.phase = 7
        else:  # back off upwards (success needs the gripper away from the can)
            target = np.array([eef[0], eef[1], 1.1])
            a[:3], a[6] = _to_delta(target, eef), -1.0
        return a

    def _check_dropped(self, eef: np.ndarray, can: np.ndarray) -> None:
        if np.linalg.norm(can - eef) > 0.06:  # lost the can on the way: start over from above it
            self.phase = 0


def make_expert(spec: TaskSpec) -> ScriptedPolicy:
    """The scripted expert for a task spec's env."""
    if spec.env.name == "Lift":
        return LiftExpert()
    if spec.env.name == "PickPlaceCan":
        return CanExpert()
    raise ValueError(f"no scripted expert for env {spec.env.name!r} (task {spec.name}); have Lift, PickPlaceCan")


class NoisyPolicy:
    """Expert action + N(0, sigma^2) noise; with probability epsilon a uniform random action; clipped."""

    def __init__(self, expert: ScriptedPolicy, low: np.ndarray, high: np.ndarray, sigma: float = 0.0,
                 epsilon: float = 0.0) -> None:
        if sigma < 0 or not (0.0 <= epsilon <= 1.0):
            raise ValueError(f"noise sigma must be >= 0 and epsilon in [0, 1], got sigma={sigma}, epsilon={epsilon}")
        self.expert, self.low, self.high = expert, np.asarray(low), np.asarray(high)
        self.sigma, self.epsilon = float(sigma), float(epsilon)
        self.rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator, sigma: float | None = None, epsilon: float | None = None) -> None:
        self.expert.reset()
        self.rng = rng
        if sigma is not None:
            self.sigma = float(sigma)
        if epsilon is not None:
            self.epsilon = float(epsilon)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        a = self.expert.act(obs)
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            a = self.rng.uniform(self.low, self.high)
        elif self.sigma > 0:
            a = a + self.rng.normal(0.0, self.sigma, size=a.shape)
        return np.clip(a, self.low, self.high)


def behaviour_rng(seed: int, episode: int) -> np.random.Generator:
    """Noise RNG of one episode: episode k of seed s is reproducible on its own."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(episode), 0xBE4A]))


def level_of(episode: int, levels: Sequence[float], episodes_per_level: int, first_episode: int = 0) -> int:
    """Which noise level runs episode `episode` (levels in order, episodes_per_level each; the last repeats)."""
    if episodes_per_level <= 0:
        return 0
    return min((episode - first_episode) // episodes_per_level, len(levels) - 1)


# ----------------------------------------------------------------------------------------------
# The node
# ----------------------------------------------------------------------------------------------

from rclpy.node import Node  # noqa: E402


class BehaviorNode(Node):
    """Runs a scripted (noisy) policy: observation topics in, one stamped command per state out."""

    def __init__(self, spec: TaskSpec | None = None, **kwargs: Any) -> None:
        super().__init__("behavior", **kwargs)
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from fdq_ros import conversions as cv
        from fdq_ros.ros_params import declare_float, declare_int, declare_str
        from fdq_ros.sim_arm import TASK_STATE

        task = declare_str(self, "task", "lift", "task name (config/<task>.yaml) or path to a task spec")
        self.seed = declare_int(self, "seed", 0, "noise seed; episode k's noise depends only on (seed, k)")
        self.sigma = declare_float(self, "noise_sigma", 0.0, "Gaussian action noise std (used without noise_levels)")
        self.epsilon = declare_float(self, "epsilon", 0.0, "probability of a uniform random action per step")
        node_levels = self.declare_parameter(
            "noise_levels", [0.0], _descriptor("noise levels (sigma) run in order, episodes_per_level episodes each; "
                                                "[0.0] with episodes_per_level 0 means noise_sigma throughout")).value
        self.episodes_per_level = declare_int(self, "episodes_per_level", 0,
                                              "episodes per noise level (0: always noise_sigma)")
        self.first_episode = declare_int(self, "first_episode", 0, "episode index of the first level's first episode")
        self.levels = [float(v) for v in node_levels]
        if self.sigma < 0 or any(v < 0 for v in self.levels) or not (0 <= self.epsilon <= 1):
            raise ValueError("behavior: noise_sigma / noise_levels must be >= 0 and epsilon in [0, 1]")
        self.spec = spec if spec is not None else load_task_spec(task)
        self.policy = NoisyPolicy(make_expert(self.spec), self.spec.command.low, self.spec.command.high,
                                  self.sigma, self.epsilon)
        self.assembler = cv.ObservationAssembler(self.spec)
        self._cv = cv
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.topics = list(self.assembler.topics)
        for topic in self.topics:
            msg_cls = cv.message_class(self.spec.observation_topics[topic])
            self.create_subscription(msg_cls, topic, lambda m, t=topic: self._on_obs(t, m), qos)
        self.task_topic = self.spec.episode.topic
        if self.task_topic != TASK_STATE:
            self.get_logger().warning(f"episode signal on {self.task_topic}, not {TASK_STATE}")
        self.create_subscription(JointState, self.task_topic, self._on_task_state, qos)
        self.pub = self.create_publisher(JointState, self.spec.command.topic, qos)
        self._build_command = cv.CommandBuilder(self.spec, reuse=True)  # publish serialises at once
        self._feature_slices = [(f.name, sl) for f, sl in _feature_slices(self.spec)]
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
        episode = int(self._cv.extract_signal(task, spec.episode))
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
            self._tally(float(self._cv.extract_signal(task, spec.success)) > 0.5)
            return  # the sim resets (or waits for a reset); no command for a terminal state
        named = {name: obs[sl] for name, sl in self._feature_slices}
        action = self.policy.act(named)
        self.pub.publish(self._build_command(action, stamp))
        self.published += 1


    def _tally(self, success: bool) -> None:
        """Success per noise level, logged at every episode end."""
        key = self.current_sigma
        done, ok = self.level_results.get(key, (0, 0))
        self.level_results[key] = (done + 1, ok + int(success))
        table = ", ".join(f"sigma {k:g}: {o}/{d}" for k, (d, o) in sorted(self.level_results.items(), reverse=True))
        self.get_logger().info(f"episode {self.episode} {'success' if success else 'failure'}; {table}")


def _descriptor(text: str) -> Any:
    from rcl_interfaces.msg import ParameterDescriptor

    return ParameterDescriptor(description=text)


def _feature_slices(spec: TaskSpec) -> list[tuple[Any, slice]]:
    out, start = [], 0
    for f in spec.observation:
        out.append((f, slice(start, start + f.dim)))
        start += f.dim
    return out


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros behavior --ros-args -p task:=lift -p noise_sigma:=0.3`."""
    from fdq_ros.node_main import run_node

    run_node(BehaviorNode, "behavior", args)  # ValueError covers bad parameters and TaskSpecError


if __name__ == "__main__":
    main()
