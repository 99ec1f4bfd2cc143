"""Simulated Panda arm (robosuite Lift / PickPlaceCan) that behaves on topics like a real arm.

Why a node and not a gym env: the recorder, converter and policy node are exercised over the same
topics, QoS and stamps that a real robot would give them. Two modes:

- lockstep: one control step per command received, then the new state is published. As fast as
  the simulator allows and deterministic (for data collection and evaluation).
- realtime: a wall-clock timer at the control rate steps with the last command (stale commands
  are warned about and replaced by the spec's safe command).

Everything is stamped with sim time, also published on /clock. Topic semantics and timing:
docs/task_spec.md. `RobosuiteArm` is the ROS-free simulator wrapper (also used by benchmarks).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fdq_ros.task_spec import TaskSpec, load_task_spec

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
    import importlib.util
    import sys
    import types

    if "robosuite" not in sys.modules and "robosuite.macros_private" not in sys.modules:
        found = importlib.util.find_spec("robosuite")  # locates the package without importing it
        locations = list(found.submodule_search_locations or []) if found else []
        if found and not any((Path(loc) / "macros_private.py").exists() for loc in locations):
            stand_in = types.ModuleType("robosuite.macros_private")
            stand_in.CONSOLE_LOGGING_LEVEL = "ERROR"
            sys.modules["robosuite.macros_private"] = stand_in
    for name in ("robosuite_logs", "robosuite"):
        logging.getLogger(name).setLevel(logging.ERROR)


class RobosuiteArm:
    """robosuite env built from a task spec; reset(seed, episode) re-seeds before every reset.

    The model (e.g. Lift's cube size) is drawn once from `seed` at construction; with
    hard_reset=False it stays for all episodes, so build the arm with the run seed you reset with.
    """

    def __init__(self, spec: TaskSpec, horizon: int | None = None, control_rate_hz: float | None = None,
                 seed: int = 0) -> None:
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
            robots=spec.env.robot, controller_configs=cfg, has_renderer=False, has_offscreen_renderer=False,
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

    def close(self) -> None:
        self.env.close()


# ----------------------------------------------------------------------------------------------
# The node
# ----------------------------------------------------------------------------------------------

from rclpy.node import Node  # noqa: E402  (the ROS-free part above stays importable first)


def _check_spec_against_sim(spec: TaskSpec) -> None:
    """Fail at start if the spec names a topic the sim does not publish, or a misplaced signal."""
    from fdq_ros.conversions import FieldExtractor, make_joint_state

    for topic, msgtype in spec.observation_topics.items():
        if SIM_TOPICS.get(topic) != msgtype:
            raise ValueError(f"task spec {spec.source}: observation topic {topic} ({msgtype}) is not published "
                             f"by the sim arm; it publishes {SIM_TOPICS}")
    probe = make_joint_state(0, TASK_STATE_NAMES, np.arange(len(TASK_STATE_NAMES)))
    sigs = {"success": spec.success, "episode": spec.episode, **spec.signals}
    if spec.reward.signal is not None:
        sigs["reward"] = spec.reward.signal
    for key, s in sigs.items():
        if s.topic != TASK_STATE or s.type != SIM_TOPICS[TASK_STATE]:
            raise ValueError(f"task spec {spec.source}: signal {key} is on {s.topic} ({s.type}); the sim arm "
                             f"publishes signals on {TASK_STATE} ({SIM_TOPICS[TASK_STATE]})")
        try:
            FieldExtractor([s.field], [s.name] if s.name else None, what=f"signal {key}")(probe)
        except ValueError as exc:
            raise ValueError(f"task spec {spec.source}: {exc}; {TASK_STATE} carries {TASK_STATE_NAMES} "
                             "in position[0..6]") from None


class SimArmNode(Node):
    """The sim arm: publishes arm/object state + task state, takes commands, resets, reports success."""

    def __init__(self, spec: TaskSpec | None = None, **kwargs: Any) -> None:
        super().__init__("sim_arm", **kwargs)
        from geometry_msgs.msg import PoseStamped, Vector3Stamped
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from fdq_ros.ros_params import declare_bool, declare_float, declare_int, declare_str

        task = declare_str(self, "task", "lift", "task name (config/<task>.yaml) or path to a task spec")
        self.mode = declare_str(self, "mode", "lockstep", "lockstep: one step per command; realtime: timer at "
                                "the control rate holding the last command", ("lockstep", "realtime"))
        self.seed = declare_int(self, "seed", 0, "run seed; episode k of seed s is reproducible on its own")
        self.first_episode = declare_int(self, "first_episode", 0, "index of the first episode")
        horizon = declare_int(self, "horizon", 0, "steps per episode before truncation (0: the spec's horizon)")
        rate = declare_float(self, "control_rate_hz", 0.0, "control rate in Hz (0: the spec's rate)")
        self.auto_reset = declare_bool(self, "auto_reset", True, "reset automatically when an episode ends")
        self.max_episodes = declare_int(self, "max_episodes", 0, "stop after this many episodes (0: never)")
        self.wait_for_subscribers = declare_int(
            self, "wait_for_subscribers", 1, "publish the first state once every state topic of the spec has this many "
            "subscribers (so nothing is lost at start); 0: wait for the reset service / start()")
        self.out_of_bounds = declare_str(self, "out_of_bounds", "clip", "what to do with an out-of-bounds command",
                                         ("clip", "reject"))
        self.stale_command_s = declare_float(self, "stale_command_s", 0.5,
                                             "realtime: a command older than this is stale (safe command used)")
        self.log_throttle_s = declare_float(self, "log_throttle_s", 2.0, "minimum seconds between repeated warnings")
        self.spec = spec if spec is not None else load_task_spec(task)
        self.reset_on_success = declare_bool(self, "reset_on_success", self.spec.success_ends_episode,
                                             "success terminates the episode (default: the spec's success_ends_episode)")
        if self.max_episodes < 0 or horizon < 0 or rate < 0 or self.wait_for_subscribers < 0:
            raise ValueError("sim_arm: max_episodes, horizon, control_rate_hz and wait_for_subscribers must be >= 0")
        _check_spec_against_sim(self.spec)

        self.arm = RobosuiteArm(self.spec, horizon=horizon or None, control_rate_hz=rate or None, seed=self.seed)
        self.horizon = self.arm.horizon
        self.dt_ns = int(round(1e9 / self.arm.control_rate_hz))

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.qos = qos
        self._pubs = {
            CLOCK: self.create_publisher(Clock, CLOCK, qos),
            JOINT_STATES: self.create_publisher(JointState, JOINT_STATES, qos),
            EEF_POSE: self.create_publisher(PoseStamped, EEF_POSE, qos),
            OBJECT_POSE: self.create_publisher(PoseStamped, OBJECT_POSE, qos),
            EEF_TO_OBJECT: self.create_publisher(Vector3Stamped, EEF_TO_OBJECT, qos),
            OBJECT_IN_EEF: self.create_publisher(PoseStamped, OBJECT_IN_EEF, qos),
            TASK_STATE: self.create_publisher(JointState, TASK_STATE, qos),
        }
        # Start once the topics the task spec uses have listeners (/clock listeners are optional).
        self._start_topics = [t for t in self._pubs if t in self.spec.topics() and t != CLOCK]
        from fdq_ros.conversions import CommandReader

        self._read_command = CommandReader(self.spec)  # field paths parsed once, not per command
        self._messages: dict[str, Any] = {}  # the last published message per topic, refilled each step
        self.create_subscription(JointState, self.spec.command.topic, self._on_command, qos)
        self.create_service(Trigger, RESET_SERVICE, self._on_reset)

        # after_end: commands answering an episode's last state, which the policy cannot know is the last
        # one; they arrive after the episode ended (the expected case, not counted as stale).
        self.counts = {"received": 0, "applied": 0, "clipped": 0, "rejected": 0, "stale": 0, "after_end": 0,
                       "steps": 0}
        self._ended_stamps: set[int] = set()  # stamps of the last states of ended episodes (recent ones)
        self.published: dict[str, int] = {t: 0 for t in self._pubs}
        self.episode = self.first_episode - 1
        self.episodes_done = 0
        self.successes = 0
        self.episode_results: list[dict[str, Any]] = []
        self.started = False
        self.finished = False
        self.episode_over = True
        self.step_in_episode = 0
        self.stamp_ns = 0
        self._tick_count = 0
        self.state: ArmState | None = None
        self._episode_return = 0.0
        self._latest_cmd: np.ndarray | None = None
        self._latest_cmd_time = 0.0
        self._start_timer = self.create_timer(0.02, self._maybe_start)
        self._rt_timer = None
        self.get_logger().info(
            f"sim arm: task {self.spec.name} ({self.spec.env.name}), mode {self.mode}, seed {self.seed}, "
            f"horizon {self.horizon}, {self.arm.control_rate_hz:g} Hz")

    # -- start / reset ------------------------------------------------------------------------

    def _maybe_start(self) -> None:
        if self.started or self.wait_for_subscribers == 0:
            return
        if min(self._pubs[t].get_subscription_count() for t in self._start_topics) < self.wait_for_subscribers:
            return
        self.start()

    def start(self) -> None:
        """Reset to the first episode and publish its state (called once subscribers are there)."""
        if self.started:
            return
        self.started = True
        self._start_timer.cancel()
        self._reset_and_publish()
        if self.mode == "realtime":
            self._rt_timer = self.create_timer(1.0 / self.arm.control_rate_hz, self._on_realtime_tick)

    def _advance_clock(self) -> None:
        self._tick_count += 1
        self.stamp_ns = self._tick_count * self.dt_ns

    def _reset_and_publish(self) -> None:
        self.episode += 1
        self.state = self.arm.reset(self.seed, self.episode)
        self.step_in_episode = 0
        self._episode_return = 0.0
        self.episode_over = False
        self._latest_cmd = None
        self._advance_clock()  # every reset takes one period: stamps stay unique across episodes
        self._publish(self.state, terminated=False, truncated=False)

    def _on_reset(self, request: Any, response: Any) -> Any:
        if self.finished:
            response.success = False
            response.message = f"max_episodes={self.max_episodes} reached; restart the node to run more"
            return response
        if not self.started:
            self.started = True
            self._start_timer.cancel()
            if self.mode == "realtime":
                self._rt_timer = self.create_timer(1.0 / self.arm.control_rate_hz, self._on_realtime_tick)
        self._reset_and_publish()
        response.success = True
        response.message = f"episode {self.episode} (seed {self.seed}) started at t={self.stamp_ns / 1e9:.3f}s"
        return response

    # -- commands -----------------------------------------------------------------------------

    def _reject(self, why: str, key: str = "rejected") -> None:
        self.counts[key] += 1
        self.get_logger().warning(f"command {key}: {why} ({self.counts[key]} so far)",
                                  throttle_duration_sec=self.log_throttle_s)

    def _on_command(self, msg: Any) -> None:
        from fdq_ros.conversions import InvalidCommand, header_stamp_ns, validate_command

        self.counts["received"] += 1
        try:
            values = self._read_command(msg)
        except (InvalidCommand, ValueError, TypeError) as exc:
            self._reject(str(exc))
            return
        action, problem = validate_command(values, self.spec)
        if action is None:
            self._reject(problem or "invalid")
            return
        if problem is not None:
            if self.out_of_bounds == "reject":
                self._reject(problem)
                return
            self.counts["clipped"] += 1
            self.get_logger().warning(f"command {problem} ({self.counts['clipped']} clipped so far)",
                                      throttle_duration_sec=self.log_throttle_s)
        if self.mode == "realtime":
            self._latest_cmd = action
            self._latest_cmd_time = time.monotonic()
            return
        stamp = header_stamp_ns(msg)
        if stamp != 0 and stamp in self._ended_stamps:
            self.counts["after_end"] += 1
            return
        if self.episode_over or not self.started:
            self._reject("no episode running (episode over or not started): call the reset service", "stale")
            return
        if stamp != 0 and stamp != self.stamp_ns:
            self._reject(f"answers the state at t={stamp / 1e9:.3f}s but the current state is "
                         f"t={self.stamp_ns / 1e9:.3f}s (stamp commands with the observation's stamp)", "stale")
            return
        self._step(action)

    def _on_realtime_tick(self) -> None:
        if self.episode_over or self.finished:
            return
        if self._latest_cmd is None or time.monotonic() - self._latest_cmd_time > self.stale_command_s:
            if self._latest_cmd is not None:
                self.get_logger().warning(
                    f"command stale (> {self.stale_command_s:g}s old): holding the safe command",
                    throttle_duration_sec=self.log_throttle_s)
            action = self.spec.command.safe_command
        else:
            action = self._latest_cmd
        self._step(action)

    def _step(self, action: np.ndarray) -> None:
        self.counts["applied"] += 1
        self.counts["steps"] += 1
        self.state = self.arm.step(action)
        self.step_in_episode += 1
        self._episode_return += self.state.reward
        self._advance_clock()
        terminated = self.state.success and self.reset_on_success
        truncated = (not terminated) and self.step_in_episode >= self.horizon
        self._publish(self.state, terminated=terminated, truncated=truncated)
        if terminated or truncated:
            self._end_episode(terminated)

    def _end_episode(self, success: bool) -> None:
        self.episode_over = True
        if len(self._ended_stamps) >= 16:  # only the latest episodes' answers can still be in flight
            self._ended_stamps.discard(min(self._ended_stamps))
        self._ended_stamps.add(self.stamp_ns)
        self.episodes_done += 1
        self.successes += int(success)
        self.episode_results.append({"episode": self.episode, "success": bool(success),
                                     "steps": self.step_in_episode, "return": self._episode_return})
        if self.max_episodes and self.episodes_done >= self.max_episodes:
            self.finished = True
            self.get_logger().info(f"{self.episodes_done} episodes done ({self.successes} successes)")
            return
        if self.auto_reset:
            self._reset_and_publish()

    # -- publishing ---------------------------------------------------------------------------

    def _publish(self, s: ArmState, terminated: bool, truncated: bool) -> None:
        from fdq_ros import conversions as cv

        t = self.stamp_ns
        old = self._messages  # refilled, not rebuilt: publish serialises at once
        msgs = {
            CLOCK: cv.make_clock(t, out=old.get(CLOCK)),
            JOINT_STATES: cv.make_joint_state(t, s.joint_names, s.joint_pos, s.joint_vel, frame_id="world",
                                              out=old.get(JOINT_STATES)),
            EEF_POSE: cv.make_pose_stamped(t, "world", s.eef_pos, s.eef_quat, out=old.get(EEF_POSE)),
            OBJECT_POSE: cv.make_pose_stamped(t, "world", s.obj_pos, s.obj_quat, out=old.get(OBJECT_POSE)),
            EEF_TO_OBJECT: cv.make_vector3_stamped(t, "world", s.eef_to_obj, out=old.get(EEF_TO_OBJECT)),
            OBJECT_IN_EEF: cv.make_pose_stamped(t, "robot0_eef", s.obj_in_eef_pos, s.obj_in_eef_quat,
                                                out=old.get(OBJECT_IN_EEF)),
        }
        values = (s.reward, s.shaped_reward, float(s.success), float(self.episode), float(self.step_in_episode),
                  float(terminated), float(truncated))
        msgs[TASK_STATE] = cv.make_joint_state(t, TASK_STATE_NAMES, values, out=old.get(TASK_STATE))
        self._messages = msgs
        for topic, msg in msgs.items():  # task state last: when it arrives, the step is complete
            self._pubs[topic].publish(msg)
            self.published[topic] += 1

    def destroy_node(self) -> None:
        try:
            self.arm.close()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros sim_arm --ros-args -p task:=lift -p mode:=realtime`."""
    from fdq_ros.node_main import run_node

    run_node(SimArmNode, "sim_arm", args)  # ValueError covers bad parameters and TaskSpecError


if __name__ == "__main__":
    main()
