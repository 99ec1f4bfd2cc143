"""Scripted behaviour policies (Lift, Can) with noise levels (no ROS: the node is fdq_ros.nodes.behavior).

Why: robomimic's machine-generated (MG) datasets cannot be downloaded here; scripted experts plus
Gaussian action noise (and optional epsilon-random actions) at several levels give mixed-quality
data the same way (an equal number of episodes per level, like MG's checkpoints). The node drives
the sim over the same topics a learned policy would, reading its observation through the task
spec, so nothing privileged leaks in except the task's fixed geometry (the Can target bin).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fdq_ros.spec.task_spec import TaskSpec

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

