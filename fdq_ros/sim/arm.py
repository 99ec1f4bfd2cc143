"""The simulated Panda arm (robosuite Lift / PickPlaceCan) without ROS: state, seeding, topics."""

from __future__ import annotations

import importlib.util
import logging
import sys
import types
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import TaskSpec

# Topics the sim publishes (type, frame). A task spec may use any of them as features.
JOINT_STATES = "/fdq/joint_states"
EEF_POSE = "/fdq/eef_pose"
OBJECT_POSE = "/fdq/object_pose"
EEF_TO_OBJECT = "/fdq/eef_to_object"
OBJECT_IN_EEF = "/fdq/object_in_eef"
TASK_STATE = "/fdq/task_state"
CLOCK = "/clock"
RESET_SERVICE = "/fdq/reset"
SIM_TOPICS = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    EEF_POSE: "geometry_msgs/msg/PoseStamped",
    OBJECT_POSE: "geometry_msgs/msg/PoseStamped",
    EEF_TO_OBJECT: "geometry_msgs/msg/Vector3Stamped",
    OBJECT_IN_EEF: "geometry_msgs/msg/PoseStamped",
    TASK_STATE: "sensor_msgs/msg/JointState",
}
# Order of the named scalars in /fdq/task_state (JointState.name / .position).
TASK_STATE_NAMES = ("reward", "shaped_reward", "success", "episode", "step", "terminated", "truncated")
# robosuite env name -> the observation-key prefix of its object.
OBJECT_PREFIX = {"Lift": "cube", "PickPlaceCan": "Can"}


def episode_seed(seed: int, episode: int) -> int:
    """The RNG seed of episode `episode` under run seed `seed`: episode k is reproducible alone."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(episode)]).generate_state(1)[0])


def model_seed(seed: int) -> int:
    """The seed the simulator model is built with (random object sizes), fixed per run seed."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xFFFFFFFF]).generate_state(1)[0])


@dataclass
class ArmState:
    """The simulator state after a reset or step, in the units the topics carry."""

    joint_names: list[str]
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    eef_pos: np.ndarray
    eef_quat: np.ndarray  # x, y, z, w
    obj_pos: np.ndarray
    obj_quat: np.ndarray
    eef_to_obj: np.ndarray  # obj_pos - eef_pos, world axes
    obj_in_eef_pos: np.ndarray
    obj_in_eef_quat: np.ndarray
    reward: float  # sparse: 1.0 on success (robomimic)
    shaped_reward: float  # robosuite reward_shaping=True
    success: bool
    obs: dict[str, Any] = field(repr=False, default_factory=dict)

    def low_dim(self, keys: list[str]) -> np.ndarray:
        """robomimic-style concatenation of raw robosuite observation keys (for checks)."""
        return np.concatenate([np.asarray(self.obs[k], dtype=np.float64).reshape(-1) for k in keys])


def _quiet_robosuite() -> None:
    """robosuite warns at import about files fdq does not use (a private macro file, robosuite_models,
    mink IK) and sets its logger to INFO while doing so. Without a user's own macros_private.py, a
    stand-in that only sets its console level to ERROR is imported in its place; a user's file wins."""

    if "robosuite" not in sys.modules and "robosuite.macros_private" not in sys.modules:
        found = importlib.util.find_spec("robosuite")  # locates the package without importing it
        locations = list(found.submodule_search_locations or []) if found else []
        if found and not any((Path(loc) / "macros_private.py").exists() for loc in locations):
            stand_in = types.ModuleType("robosuite.macros_private")
            setattr(stand_in, "CONSOLE_LOGGING_LEVEL", "ERROR")  # noqa: B010 (a module built at run time)
            sys.modules["robosuite.macros_private"] = stand_in
    for name in ("robosuite_logs", "robosuite"):
        logging.getLogger(name).setLevel(logging.ERROR)


class RobosuiteArm:
    """robosuite env built from a task spec; reset(seed, episode) re-seeds before every reset.

    The model (e.g. Lift's cube size) is drawn once from `seed` at construction; with
    hard_reset=False it stays for all episodes, so build the arm with the run seed you reset with.
    """

    def __init__(self, spec: TaskSpec, horizon: int | None = None, control_rate_hz: float | None = None,
                 seed: int = 0, render: bool = False) -> None:
        if spec.env.suite != "robosuite":
            raise ValueError(f"task {spec.name}: env.suite is {spec.env.suite!r}; the sim arm runs robosuite only")
        if spec.env.name not in OBJECT_PREFIX:
            raise ValueError(f"task {spec.name}: env.name {spec.env.name!r} is not supported; "
                             f"use one of {sorted(OBJECT_PREFIX)}")
        if spec.env.controller != "OSC_POSE":
            raise ValueError(f"task {spec.name}: controller {spec.env.controller!r} is not supported; use OSC_POSE")
        _quiet_robosuite()
        import robosuite as suite
        from robosuite.controllers import load_composite_controller_config

        _quiet_robosuite()
        self.spec = spec
        self.horizon = int(horizon or spec.horizon)
        self.control_rate_hz = float(control_rate_hz or spec.control_rate_hz)
        cfg = load_composite_controller_config(controller="BASIC", robot=spec.env.robot)
        kwargs = dict(
            robots=spec.env.robot, controller_configs=cfg, has_renderer=False, has_offscreen_renderer=render,
            use_camera_obs=False, use_object_obs=True, reward_shaping=spec.env.reward_shaping,
            control_freq=self.control_rate_hz, horizon=self.horizon, hard_reset=False,
            ignore_done=True,  # the node counts the horizon itself
            # The model itself is random too (Lift's cube size is drawn at load): fix it per run seed.
            seed=model_seed(seed),
        )
        kwargs.update(spec.env.options)
        self.env = suite.make(spec.env.name, **kwargs)
        robot = self.env.robots[0]
        self.joint_names = list(robot.robot_joints) + list(robot.gripper["right"].joints)
        self.prefix = OBJECT_PREFIX[spec.env.name]
        self.action_dim = int(self.env.action_dim)
        if self.action_dim != spec.act_dim:
            raise ValueError(f"task {spec.name}: the env takes {self.action_dim}-D actions, the spec's command "
                             f"has {spec.act_dim} fields")
        self._obs: dict[str, Any] = {}
        self._shaped = 0.0

    def reset(self, seed: int, episode: int) -> ArmState:
        """Reset to episode `episode` of run seed `seed` (bit-identical every time)."""
        rng = np.random.default_rng(episode_seed(seed, episode))
        # Placement samplers and robot init noise hold references to env.rng: seed it in place.
        self.env.rng.bit_generator.state = rng.bit_generator.state
        self.env.reset()
        # PickPlaceCan's first observation has zeros in the object-relative keys otherwise.
        self._obs = self.env._get_observations(force_update=True)
        self._shaped = 0.0
        return self.state(reward=0.0, shaped_reward=0.0)

    def step(self, action: np.ndarray) -> ArmState:
        obs, shaped, _done, _info = self.env.step(np.asarray(action, dtype=np.float64))
        self._obs = obs
        success = bool(self.env._check_success())
        return self.state(reward=1.0 if success else 0.0, shaped_reward=float(shaped))

    def state(self, reward: float = 0.0, shaped_reward: float = 0.0) -> ArmState:
        import robosuite.utils.transform_utils as T

        o, p = self._obs, self.prefix
        eef_pos = np.asarray(o["robot0_eef_pos"], dtype=np.float64)
        eef_quat = np.asarray(o["robot0_eef_quat"], dtype=np.float64)
        obj_pos = np.asarray(o[f"{p}_pos"], dtype=np.float64)
        obj_quat = np.asarray(o[f"{p}_quat"], dtype=np.float64)
        if f"{p}_to_robot0_eef_pos" in o:
            rel_pos = np.asarray(o[f"{p}_to_robot0_eef_pos"], dtype=np.float64)
            rel_quat = np.asarray(o[f"{p}_to_robot0_eef_quat"], dtype=np.float64)
        else:  # same formula robosuite's PickPlace uses
            world_in_eef = T.pose_inv(T.pose2mat((eef_pos, eef_quat)))
            rel_pos, rel_quat = T.mat2pose(T.pose_in_A_to_pose_in_B(T.pose2mat((obj_pos, obj_quat)), world_in_eef))
        key = f"gripper_to_{p}_pos"
        eef_to_obj = np.asarray(o[key], dtype=np.float64) if key in o else obj_pos - eef_pos
        return ArmState(
            joint_names=self.joint_names,
            joint_pos=np.concatenate([o["robot0_joint_pos"], o["robot0_gripper_qpos"]]).astype(np.float64),
            joint_vel=np.concatenate([o["robot0_joint_vel"], o["robot0_gripper_qvel"]]).astype(np.float64),
            eef_pos=eef_pos, eef_quat=eef_quat, obj_pos=obj_pos, obj_quat=obj_quat, eef_to_obj=eef_to_obj,
            obj_in_eef_pos=np.asarray(rel_pos, dtype=np.float64), obj_in_eef_quat=np.asarray(rel_quat, dtype=np.float64),
            reward=float(reward), shaped_reward=float(shaped_reward),
            success=bool(self.env._check_success()), obs=dict(o),
        )

    def frame(self, width: int, height: int, camera: str = "frontview") -> np.ndarray:
        """The scene as an RGB image, upright (needs render=True: fdq_ros/sim/video.py)."""
        image = self.env.sim.render(width=width, height=height, camera_name=camera)
        return np.ascontiguousarray(np.flipud(image))

    def close(self) -> None:
        self.env.close()




def state_messages(s: ArmState, stamp_ns: int, episode: int, step: int, terminated: bool, truncated: bool,
                   topics: Iterable[str] | None = None, out: dict[str, Any] | None = None) -> dict[str, Any]:
    """The messages the sim arm publishes for one state, by topic (all of SIM_TOPICS by default, task
    state last: when it arrives, the step is complete). The one state -> message mapping: the node
    publishes these and the in-process rollout reads the same ones. `out`: messages of an earlier call,
    refilled in place instead of rebuilt."""

    t, old = stamp_ns, out or {}
    make = {
        CLOCK: lambda: cv.make_clock(t, out=old.get(CLOCK)),
        JOINT_STATES: lambda: cv.make_joint_state(t, s.joint_names, s.joint_pos, s.joint_vel, frame_id="world",
                                                  out=old.get(JOINT_STATES)),
        EEF_POSE: lambda: cv.make_pose_stamped(t, "world", s.eef_pos, s.eef_quat, out=old.get(EEF_POSE)),
        OBJECT_POSE: lambda: cv.make_pose_stamped(t, "world", s.obj_pos, s.obj_quat, out=old.get(OBJECT_POSE)),
        EEF_TO_OBJECT: lambda: cv.make_vector3_stamped(t, "world", s.eef_to_obj, out=old.get(EEF_TO_OBJECT)),
        OBJECT_IN_EEF: lambda: cv.make_pose_stamped(t, "robot0_eef", s.obj_in_eef_pos, s.obj_in_eef_quat,
                                                    out=old.get(OBJECT_IN_EEF)),
    }
    msgs = {topic: make[topic]() for topic in (SIM_TOPICS if topics is None else topics) if topic != TASK_STATE}
    values = (s.reward, s.shaped_reward, float(s.success), float(episode), float(step), float(terminated),
              float(truncated))
    msgs[TASK_STATE] = cv.make_joint_state(t, TASK_STATE_NAMES, values, out=old.get(TASK_STATE))
    return msgs
