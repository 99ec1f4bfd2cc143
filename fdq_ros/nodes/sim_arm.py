"""Simulated Panda arm (robosuite Lift / PickPlaceCan) that behaves on topics like a real arm.

Why a node and not a gym env: the recorder, converter and policy node are exercised over the same
topics, QoS and stamps that a real robot would give them. Two modes:

- lockstep: one control step per command received, then the new state is published. As fast as
  the simulator allows and deterministic (for data collection and evaluation).
- realtime: a wall-clock timer at the control rate steps with the last command (stale commands
  are warned about and replaced by the spec's safe command).

Everything is stamped with sim time, also published on /clock. Topic semantics and timing:
docs/task_spec.md. The simulator itself, without ROS, is `fdq_ros.sim.arm.RobosuiteArm`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from fdq_core.config_cli import check_finite
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.nodes.runtime import run_node
from fdq_ros.sim.arm import (
    CLOCK,
    EEF_POSE,
    EEF_TO_OBJECT,
    JOINT_STATES,
    OBJECT_IN_EEF,
    OBJECT_POSE,
    RESET_SERVICE,
    SIM_TOPICS,
    TASK_STATE,
    TASK_STATE_NAMES,
    ArmState,
    RobosuiteArm,
    state_messages,
)
from fdq_ros.spec.codec import (
    CommandReader,
    FieldExtractor,
    InvalidCommand,
    header_stamp_ns,
    make_joint_state,
    validate_command,
)
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec


def _check_spec_against_sim(spec: TaskSpec) -> None:
    """Fail at start if the spec names a topic the sim does not publish, or a misplaced signal."""

    for topic, msgtype in spec.observation_topics.items():
        if SIM_TOPICS.get(topic) != msgtype:
            raise ValueError(f"task spec {spec.source}: observation topic {topic} ({msgtype}) is not published "
                             f"by the sim arm; it publishes {SIM_TOPICS}")
    probe = make_joint_state(0, TASK_STATE_NAMES, np.arange(len(TASK_STATE_NAMES), dtype=float))
    if spec.episode is None:
        raise ValueError(f"task spec {spec.source}: the sim arm publishes an episode signal on {TASK_STATE}; "
                         "give the spec one (episode: {topic: ..., field: ...})")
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


@dataclass
class SimArmConfig:
    """The sim arm node's parameters (`ros2 run fdq_ros sim_arm --ros-args -p name:=value`)."""

    task: str = "lift"  # task name (config/<task>.yaml) or path to a task spec
    # lockstep: one step per command; realtime: wall-clock timer at the control rate holding the last command
    mode: str = field(default="lockstep", metadata={"choices": ("lockstep", "realtime")})
    # run seed: builds the model (Lift's cube size is random) and seeds each episode; episode k of seed s
    # is reproducible on its own
    seed: int = 0
    first_episode: int = 0  # index of the first episode
    horizon: int = 0  # steps per episode before truncation (0: the spec's horizon)
    control_rate_hz: float = 0.0  # control rate in Hz (0: the spec's rate)
    auto_reset: bool = True  # reset automatically when an episode ends (success or horizon)
    max_episodes: int = 0  # stop after this many episodes (0: never)
    # run as a program (`ros2 run`): end the node (exit 0) once max_episodes are done; false: stay up,
    # idle, until stopped
    exit_when_done: bool = True
    # as a program: publish the first state once every observation topic of the spec has this many
    # subscribers, a node publishes every command topic, and no subscriber or publisher has joined for
    # start_settle_s (so a controller or recorder started in any order misses nothing); 0: wait for the
    # reset service (/fdq/reset) or start()
    wait_for_subscribers: int = 1
    start_settle_s: float = 1.0  # seconds the graph must stay unchanged before the first state (see above)
    out_of_bounds: str = field(default="clip", metadata={"choices": ("clip", "reject")})  # what to do with an out-of-bounds command
    # realtime: a command older than this is stale (the safe command is used); cell profile, lockstep: how
    # long a control instant waits for its command before the last one is held (counted late)
    stale_command_s: float = 0.5
    log_throttle_s: float = 2.0  # minimum seconds between repeated warnings
    reset_on_success: bool | None = None  # success terminates the episode (not set: the spec's success_ends_episode)
    # fdq: the /fdq/* topics; cell: a real cell's interfaces (fdq_ros/nodes/sim_cell.py: 100 Hz driver,
    # late tracker, split command); auto: cell when the spec's command has several parts
    profile: str = field(default="auto", metadata={"choices": ("auto", "fdq", "cell")})
    realtime_factor: float = 1.0  # cell profile, realtime: sim seconds per wall second (faster than real time > 1)
    driver_rate_hz: float = 100.0  # cell profile: rate of /joint_states, the eef pose and /clock (sim time)
    tracker_rate_hz: float = 15.0  # cell profile: object tracker frame rate
    tracker_latency_s: float = 0.04  # cell profile: tracker frames are published this long after their capture stamp
    tracker_drop: float = 0.05  # cell profile: share of tracker frames dropped (seeded per episode)

    def __post_init__(self) -> None:
        check_finite(self)
        if self.realtime_factor <= 0 or self.driver_rate_hz <= 0 or self.tracker_rate_hz <= 0 \
                or self.tracker_latency_s < 0 or not 0 <= self.tracker_drop < 1:
            raise ValueError("sim_arm: realtime_factor, driver_rate_hz, tracker_rate_hz must be > 0, "
                             "tracker_latency_s >= 0 and tracker_drop in [0, 1)")
        if self.max_episodes < 0 or self.horizon < 0 or self.control_rate_hz < 0 or self.wait_for_subscribers < 0 \
                or self.start_settle_s < 0:
            raise ValueError("sim_arm: max_episodes, horizon, control_rate_hz, wait_for_subscribers and "
                             "start_settle_s must be >= 0")


class SimArmNode(Node):
    """The sim arm: publishes arm/object state + task state, takes commands, resets, reports success."""

    def __init__(self, spec: TaskSpec | None = None, config: SimArmConfig | None = None, **kwargs: Any) -> None:
        super().__init__("sim_arm", **node_kwargs(config, kwargs))
        self.config = c = load_config(self, SimArmConfig)
        self.mode, self.seed, self.first_episode, self.auto_reset = c.mode, c.seed, c.first_episode, c.auto_reset
        self.max_episodes, self.exit_when_done, self.wait_for_subscribers = \
            c.max_episodes, c.exit_when_done, c.wait_for_subscribers
        self.out_of_bounds, self.stale_command_s, self.log_throttle_s = \
            c.out_of_bounds, c.stale_command_s, c.log_throttle_s
        horizon, rate = c.horizon, c.control_rate_hz
        self.spec = spec if spec is not None else load_task_spec(c.task)
        self.reset_on_success = self.spec.success_ends_episode if c.reset_on_success is None else c.reset_on_success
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
        self._start_gate = StartGate(self, self._pubs, self.spec, c.wait_for_subscribers, c.start_settle_s)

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
        self._rt_timer: Timer | None = None
        self.get_logger().info(
            f"sim arm: task {self.spec.name} ({self.spec.env.name}), mode {self.mode}, seed {self.seed}, "
            f"horizon {self.horizon}, {self.arm.control_rate_hz:g} Hz")

    # -- start / reset ------------------------------------------------------------------------

    def _maybe_start(self) -> None:
        if not self.started and self.wait_for_subscribers and self._start_gate.ready():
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
        self._messages = state_messages(s, self.stamp_ns, self.episode, self.step_in_episode, terminated,
                                        truncated, out=self._messages)
        for topic, msg in self._messages.items():  # task state last: when it arrives, the step is complete
            self._pubs[topic].publish(msg)
            self.published[topic] += 1

    def destroy_node(self) -> None:
        try:
            self.arm.close()
        finally:
            super().destroy_node()


class StartGate:
    """When a sim run as a program (no one calls its reset service) publishes its first state.

    A lock-step sim whose first state is missed never starts (every step answers a state), and a
    recorder that misses it loses the episode's start. So the first state waits until every
    observation topic of the spec has `wait` subscribers, every command topic has a publisher (a
    controller is up), and the graph has stayed unchanged for `settle_s`: a node's subscriptions are
    matched moments after its publisher, so a change still coming in is waited for. The episode
    topic's and /clock's listeners are not required (a policy node reads neither) but count as changes."""

    def __init__(self, node: Node, pubs: dict[str, Any], spec: TaskSpec, wait: int, settle_s: float) -> None:
        self.node, self.wait, self.settle_s = node, wait, settle_s
        self.needed = [pubs[t] for t in spec.observation_topics if t in pubs]
        self.watched = list(pubs.values())
        self.command_topics = [p.topic for p in spec.command.parts]
        self._graph: tuple[int, ...] | None = None
        self._since = 0.0

    def ready(self) -> bool:
        graph = (*(p.get_subscription_count() for p in self.watched),
                 *(self.node.count_publishers(t) for t in self.command_topics))
        now = time.monotonic()
        if graph != self._graph:
            self._graph, self._since = graph, now
        if min((p.get_subscription_count() for p in self.needed), default=self.wait) < self.wait:
            return False
        if min(graph[len(self.watched):], default=1) < 1:
            return False
        return now - self._since >= self.settle_s


def uses_cell_profile(spec: TaskSpec, config: SimArmConfig | None) -> bool:
    """Whether the sim arm speaks a cell's interfaces for this spec (SimArmConfig.profile)."""
    profile = config.profile if config is not None else "auto"
    return profile == "cell" or (profile == "auto" and len(spec.command.parts) > 1)


def make_sim_node(spec: TaskSpec | None = None, config: SimArmConfig | None = None, **kwargs: Any) -> Node:
    """The sim arm for a spec: SimArmNode (/fdq/* topics) or, in the cell profile, SimCellNode."""
    from fdq_ros.nodes.sim_cell import SimCellNode

    resolved = spec if spec is not None else load_task_spec((config or SimArmConfig()).task)
    if uses_cell_profile(resolved, config):
        return SimCellNode(resolved, config, **kwargs)
    return SimArmNode(resolved, config, **kwargs)


def _node_from_parameters() -> Node:
    """`ros2 run`: the profile is read from the parameters, so a probe node reads them first."""
    probe = Node("sim_arm")  # the same name: reads this node's -p parameters
    try:
        config = load_config(probe, SimArmConfig)
    finally:
        probe.destroy_node()
    spec = load_task_spec(config.task)
    return make_sim_node(spec) if not uses_cell_profile(spec, config) else make_sim_node(spec, config)


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros sim_arm --ros-args -p task:=lift -p mode:=realtime`."""

    # ValueError covers bad parameters and TaskSpecError; with max_episodes the node ends after them
    run_node(_node_from_parameters, "sim_arm", args, done=episodes_done, on_exit=say_episodes)


def episodes_done(node: Any) -> bool:
    """Whether a node run as a program ends: its max_episodes are done (and exit_when_done)."""
    return node.finished and node.exit_when_done


def say_episodes(node: Any) -> None:
    if node.finished:
        print(f"sim_arm: {node.episodes_done} episodes done ({node.successes} successes)", file=sys.stderr)


if __name__ == "__main__":
    main()
