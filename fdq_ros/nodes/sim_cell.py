"""The sim arm's cell profile: the robosuite arm behind a real cell's interfaces (issue 37).

Why: a dataset made on the /fdq/* topics (one stamp for everything, one JointState command) proves
little about a real cell, where a 100 Hz driver, a slow and late object tracker, a one-shot success
flag and an arm and a gripper commanded on topics of their own must be put together by the
converter and the policy node. This node publishes exactly that (config/cell_lift.yaml reads it).

One clock places every message: a sim-time base at the driver rate. Each tick (10 ms of sim time)
publishes, in this order, the tracker frames due, `/joint_states` and the driver's end-effector pose
(stamped with the tick), `/task/done` at the success tick, and `/clock` LAST: a node on sim time
(the recorder, the controller) has every message of a tick before its clock reaches it.

The control instants are the controller's. A command stamped s (the observation instant its
controller answered) is executed over [s, s + dt] from the first tick at or after s: the physics
step (robosuite's, one control period) runs from the state shown at s and its result is shown from
tick s + dt on, where the controller's next instant reads it. So step s of a converted dataset is
exactly the command executed next, whatever the controller's timer phase: the cell learns the phase
from the first command of the run and never needs to agree on it beforehand. Until the next command
the last one is held (zero-order hold, as a servo), the safe command once stale (realtime).

- lockstep: the ticks run as fast as the machine allows; at each controller instant sim time stands
  still until its command (and every `gates` callable: a recorder that has everything so far) is in;
  after `stale_command_s` of wall time it goes on and counts it `late` (the step then holds the last
  command). Before the phase is known (the run's first episode) each tick waits a short probe.
- realtime: a wall timer runs the ticks at driver_rate_hz * realtime_factor and never waits.

Episodes: the episode ends at the tick its last step's result is shown (success, or the horizon);
the controller answers that state once more (not executed: lockstep waits for it, so it is logged
with its episode), then the cell resets so that the tracker's first frame of the new episode (taken
at the reset, never dropped, out `tracker_latency_s` later) is out exactly at the controller's next
instant: no instant falls between the end and the first complete observation of the next episode.
`boundary_hooks` get the reset's sim time (the recorder starts the next episode's bag there);
`episode_hooks` get each finished episode's record.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool  # type: ignore[import-untyped]

from fdq_ros.nodes.commands import CommandSubscriber
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.sim.arm import CLOCK, ArmState, RobosuiteArm
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec

JOINT_STATES = "/joint_states"
EEF_POSE = "/franka_robot_state_broadcaster/current_pose"
TRACKER = "/tracker/object_pose"
DONE = "/task/done"
CELL_TOPICS = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    EEF_POSE: "geometry_msgs/msg/PoseStamped",
    TRACKER: "geometry_msgs/msg/PoseStamped",
    DONE: "std_msgs/msg/Bool",
}
CELL_JOINTS = tuple([f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"])
POLL_S = 0.005  # lockstep: how often a waiting instant re-checks its command and gates (wall seconds)
PROBE_S = 0.05  # lockstep, phase not known yet: how long each tick waits for a first command


class Executed(NamedTuple):
    """One physics step as the cell ran it (`record_executed`)."""

    episode: int  # episode index
    step: int  # step index in the episode
    stamp_ns: int | None  # the command's stamp (the observation it answered); None: a held or safe command
    action: np.ndarray  # what was executed (clipped to the spec's bounds)


def check_cell_spec(spec: TaskSpec) -> None:
    """Fail at start if the spec reads a topic the cell profile does not publish."""
    for topic, msgtype in spec.observation_topics.items():
        if CELL_TOPICS.get(topic) != msgtype:
            raise ValueError(f"task spec {spec.source}: observation topic {topic} ({msgtype}) is not published by "
                             f"the sim arm's cell profile; it publishes {CELL_TOPICS}")
    if spec.success.topic != DONE:
        raise ValueError(f"task spec {spec.source}: the cell profile reports success on {DONE} (std_msgs/Bool)")
    if spec.episode is not None:
        raise ValueError(f"task spec {spec.source}: the cell profile has no episode topic: use episode: {{source: bag}}")


class SimCellNode(Node):
    """The sim arm in the cell profile: driver, tracker and task manager out, split command in."""

    def __init__(self, spec: TaskSpec | None = None, config: Any = None, **kwargs: Any) -> None:
        from fdq_ros.nodes.sim_arm import SimArmConfig, StartGate

        super().__init__("sim_arm", **node_kwargs(config, kwargs))
        self.config = c = load_config(self, SimArmConfig)
        self.spec = spec if spec is not None else load_task_spec(c.task)
        check_cell_spec(self.spec)
        self.mode, self.seed, self.max_episodes = c.mode, c.seed, c.max_episodes
        self.exit_when_done = c.exit_when_done
        self.reset_on_success = self.spec.success_ends_episode if c.reset_on_success is None else c.reset_on_success
        self.arm = RobosuiteArm(self.spec, horizon=c.horizon or None, control_rate_hz=c.control_rate_hz or None,
                                seed=c.seed)
        self.horizon = self.arm.horizon
        self.tick_ns = int(round(1e9 / c.driver_rate_hz))
        self.tps = int(round(c.driver_rate_hz / self.arm.control_rate_hz))  # ticks per control step
        if abs(self.tps * self.tick_ns - 1e9 / self.arm.control_rate_hz) > 1:
            raise ValueError(f"sim_arm: driver_rate_hz {c.driver_rate_hz:g} must be a multiple of the control rate "
                             f"{self.arm.control_rate_hz:g} Hz")
        self.latency_ns = int(round(c.tracker_latency_s * 1e9))
        self.lead_ticks = -(-self.latency_ns // self.tick_ns)  # a reset's first tracker frame is out this late
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self._pubs = {CLOCK: self.create_publisher(Clock, CLOCK, qos),
                      JOINT_STATES: self.create_publisher(JointState, JOINT_STATES, qos),
                      EEF_POSE: self.create_publisher(PoseStamped, EEF_POSE, qos),
                      TRACKER: self.create_publisher(PoseStamped, TRACKER, qos),
                      DONE: self.create_publisher(Bool, DONE, qos)}
        self.commands = CommandSubscriber(self, self.spec, qos, self._on_action, self._on_reject)
        self.counts = {"received_actions": 0, "applied": 0, "held": 0, "late": 0, "stale": 0, "rejected": 0,
                       "ignored": 0, "after_end": 0, "gate_timeouts": 0, "steps": 0, "tracker_frames": 0,
                       "tracker_dropped": 0}
        self.published = {t: 0 for t in self._pubs}
        self.episode_hooks: list[Callable[[dict[str, Any]], None]] = []
        self.boundary_hooks: list[Callable[[int, int], None]] = []  # (reset sim time ns, episode)
        self.gates: list[Callable[[], bool]] = []  # lockstep: an instant is left only once all are true
        self.executed: list[Executed] = []  # every physics step, when record_executed
        self.record_executed = False
        self.episode = c.first_episode - 1
        self.episodes_done = self.successes = 0
        self.episode_results: list[dict[str, Any]] = []
        self.started = self.finished = False
        self._init_run_state()
        # as a program (`ros2 run`): start once the controller and the listeners are up (StartGate)
        self._start_gate = StartGate(self, self._pubs, self.spec, c.wait_for_subscribers, c.start_settle_s)
        self._start_timer = self.create_timer(0.02, self._maybe_start) if c.wait_for_subscribers else None
        self.get_logger().info(
            f"sim arm (cell profile): task {self.spec.name}, mode {self.mode}, seed {self.seed}, horizon "
            f"{self.horizon}, control {self.arm.control_rate_hz:g} Hz, driver {c.driver_rate_hz:g} Hz"
            + (f", realtime x{c.realtime_factor:g}" if self.mode == "realtime" else ""))

    def _init_run_state(self) -> None:
        self.tick = 0  # the next tick to publish
        self.state: ArmState | None = None  # the state shown (changes only at a step's tick)
        self.phase: int | None = None  # the controller's instants, as a tick modulo tps (learned)
        self._stage = "idle"  # idle | lead (reset, no command yet) | run | tail (ended, reset due)
        self._control = 0  # the instant in force: tick of the last step (or of the episode's first command)
        self._step_tick = 0  # run: tick of the next physics step
        self._reset_tick = 0  # tail: tick of the next reset
        self._instant: int | None = None  # lockstep: the published instant whose command is awaited
        self._answered = True
        self._pending: tuple[np.ndarray, int | None] | None = None  # the newest command (action, stamp)
        self._last_action = self.spec.command.safe_command.copy()
        self._wait_since: float | None = None
        self._last_time = time.monotonic()  # wall time of the newest command (realtime: staleness)
        self._ticking = False
        self._frame_j = 0  # index of the next tracker capture of this episode
        self._first_frame = True
        self._outbox: list[tuple[int, Any]] = []  # (publish tick, tracker message)
        self._drop_rng = np.random.default_rng(0)
        self._tick_timer: Any = None
        self.step_in_episode = 0
        self._return = self._shaped = 0.0

    # -- running ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Reset to the first episode (at tick 1) and start the driver's ticks."""
        if self.started:
            return
        self.started = True
        if self._start_timer is not None:
            self._start_timer.cancel()
        c = self.config
        self.tick, self._stage, self._reset_tick = 1, "tail", 1
        # lockstep: the ticks run from the command callback; the timer re-checks a waiting instant
        period = POLL_S if self.mode == "lockstep" else 1.0 / (c.driver_rate_hz * c.realtime_factor)
        self._tick_timer = self.create_timer(period, self._on_timer)
        self._on_timer()

    def _maybe_start(self) -> None:
        if not self.started and self._start_gate.ready():
            self.start()

    def poke(self) -> None:
        """Re-check a waiting instant now (a gate's owner calls it when its condition may have changed)."""
        if self.started and self.mode == "lockstep":
            self._on_timer()

    def _on_timer(self) -> None:
        """One tick (realtime); lockstep: ticks until an instant waits for its command."""
        if self._ticking:
            return
        self._ticking = True
        try:
            for _ in range(1 if self.mode == "realtime" else 1 << 30):
                if self.finished or not self._may_tick():
                    return
                self._do_tick()
                self.tick += 0 if self.finished else 1  # finished: that tick was not published
        finally:
            self._ticking = False

    def _may_tick(self) -> bool:
        """Lockstep: the tick after an instant waits (sim time stands still) for its command and gates."""
        if self.mode != "lockstep" or self._instant is None or self._instant != self.tick - 1:
            return True
        if self._answered and all(gate() for gate in self.gates):
            self._instant = self._wait_since = None
            return True
        now = time.monotonic()
        if self._wait_since is None:
            self._wait_since = now
        probing = self.phase is None
        if now - self._wait_since < (min(PROBE_S, self.config.stale_command_s) if probing else self.config.stale_command_s):
            return False
        if not self._answered and not probing and self._stage == "run":
            self.counts["late"] += 1
        elif self._answered:
            self.counts["gate_timeouts"] += 1
        self._instant = self._wait_since = None
        return True

    def _do_tick(self) -> None:
        """Publish tick `self.tick`: a reset or a physics step first where one is due."""
        tick = self.tick
        t = tick * self.tick_ns
        if self._stage == "tail" and tick >= self._reset_tick:
            if self.max_episodes and self.episodes_done >= self.max_episodes:
                self.finished = True
                return
            self._begin_episode()
        self._take_frames(t, before_step=True)
        end = self._control_step() if self._stage == "run" and tick == self._step_tick else None
        self._take_frames(t, before_step=False)
        self._publish_tick(t, done=bool(end))
        if end is not None:
            self._end_episode(bool(end))
        if self._is_instant(tick):
            self._instant, self._answered = tick, False

    def _is_instant(self, tick: int) -> bool:
        """Whether the controller answers this tick: the first tick that shows a step's result (or the
        end); in the lead the ticks in phase once the tracker's first frame is out (all, phase unknown)."""
        if self._stage == "lead":
            return tick >= self._reset_tick + self.lead_ticks and (self.phase is None or tick % self.tps == self.phase)
        return self._stage in ("run", "tail") and tick == self._control

    def _control_step(self) -> bool | None:
        """The physics step due now; True: success ends the episode, False: the horizon, None: it goes on."""
        stamp: int | None = None
        if self._pending is not None:
            (action, stamp), self._pending = self._pending, None
            self.counts["applied"] += 1
        elif self.mode == "realtime" and time.monotonic() - self._last_time > self.config.stale_command_s:
            action = self.spec.command.safe_command
            self.counts["stale"] += 1
        else:
            action = self._last_action
            self.counts["held"] += 1
        self._last_action = action
        if self.record_executed:
            self.executed.append(Executed(self.episode, self.step_in_episode, stamp, np.array(action, dtype=np.float64)))
        self.state = self.arm.step(action)
        self.counts["steps"] += 1
        self.step_in_episode += 1
        self._return += self.state.reward
        self._shaped += self.state.shaped_reward
        self._control, self._step_tick = self.tick, self.tick + self.tps
        if self.state.success and self.reset_on_success:
            return True
        return False if self.step_in_episode >= self.horizon else None

    def _begin_episode(self) -> None:
        """Reset the sim at this tick: the lead until the controller's first command of the episode."""
        self.episode += 1
        self.state = self.arm.reset(self.seed, self.episode)
        self.step_in_episode = 0
        self._return = self._shaped = 0.0
        self._reset_tick = self.tick
        self._stage = "lead"
        self._pending = None
        self._last_action = self.spec.command.safe_command.copy()
        self._last_time = time.monotonic()
        self.commands.clear()
        self._frame_j = 0
        self._drop_rng = np.random.default_rng(np.random.SeedSequence([self.seed & 0xFFFFFFFF, self.episode, 0x7AC]))
        self._first_frame = True
        for hook in self.boundary_hooks:
            hook(self.tick * self.tick_ns, self.episode)

    def _end_episode(self, success: bool) -> None:
        """The episode ended at this tick; the reset comes so that the tracker's first frame of the next
        episode is out at the controller's next instant (module docstring)."""
        self._stage = "tail"
        gap = -self.lead_ticks % self.tps
        self._reset_tick = self.tick + (gap or self.tps)
        self.episodes_done += 1
        self.successes += int(success)
        rec = {"episode": self.episode, "success": bool(success), "steps": self.step_in_episode,
               "return": self._return, "shaped_return": self._shaped, "end_ns": self.tick * self.tick_ns}
        self.episode_results.append(rec)
        for hook in self.episode_hooks:
            hook(rec)

    # -- commands ---------------------------------------------------------------------------------

    def _on_action(self, action: np.ndarray, stamp: int | None) -> None:
        """A complete command: its instant is the first tick at or after its stamp (module docstring)."""
        self.counts["received_actions"] += 1
        shown = self.tick - 1  # the newest tick published
        at = shown if stamp is None else -(-stamp // self.tick_ns)
        if self._stage == "tail" and at >= self._control:
            self.counts["after_end"] += 1  # answers the final state: the episode is over, not executed
            self._answer(at)
            return
        if self._stage == "lead" and at >= self._reset_tick + self.lead_ticks:
            first = True
        elif self._stage == "run" and at >= self._control:
            first = False
        else:  # another episode's, before this episode's first complete observation, or an older state's
            self.counts["ignored"] += 1
            return
        clipped, problem = cv.validate_command(action, self.spec)
        if clipped is None:
            self._on_reject(problem or "invalid command")
            return
        if first:
            self.phase, self._stage, self._control = at % self.tps, "run", at
            self._step_tick = max(at + self.tps, shown + 1)
            if at + self.tps <= shown:
                self.counts["late"] += 1
            self._instant = None
        self._pending = (clipped, stamp)
        self._last_time = time.monotonic()
        self._answer(at)

    def _answer(self, at: int) -> None:
        if self._instant is not None and at >= self._instant:
            self._answered = True
        if self.mode == "lockstep" and self.started:
            self._on_timer()  # sim time runs on to the next instant

    def _on_reject(self, why: str) -> None:
        self.counts["rejected"] += 1
        self.get_logger().warning(f"command refused: {why} ({self.counts['rejected']} so far)",
                                  throttle_duration_sec=self.config.log_throttle_s)

    # -- publishing -------------------------------------------------------------------------------

    def _capture_ns(self, j: int) -> int:
        """Capture time of this episode's tracker frame j (phase-locked to the reset)."""
        return self._reset_tick * self.tick_ns + round(j * 1e9 / self.config.tracker_rate_hz)

    def _take_frames(self, t: int, before_step: bool) -> None:
        """The tracker's captures up to t (before the step: those before t; after it: the one at t)."""
        s = self.state
        if s is None or self._stage == "tail":
            return
        while True:
            c = self._capture_ns(self._frame_j)
            if not (c < t if before_step else c <= t):
                return
            self._frame_j += 1
            if self._drop_rng.random() < self.config.tracker_drop and not self._first_frame:
                self.counts["tracker_dropped"] += 1
                continue
            self._first_frame = False
            self.counts["tracker_frames"] += 1
            msg = cv.make_pose_stamped(c, "world", s.obj_pos, s.obj_quat)
            self._outbox.append((-(-(c + self.latency_ns) // self.tick_ns), msg))

    def _publish_tick(self, t: int, done: bool) -> None:
        s = self.state
        assert s is not None
        while self._outbox and self._outbox[0][0] <= self.tick:
            self._send(TRACKER, self._outbox.pop(0)[1])
        self._send(JOINT_STATES, cv.make_joint_state(t, CELL_JOINTS, s.joint_pos, s.joint_vel))
        self._send(EEF_POSE, cv.make_pose_stamped(t, "world", s.eef_pos, s.eef_quat))
        if done:
            self._send(DONE, Bool(data=True))
        self._send(CLOCK, cv.make_clock(t))

    def _send(self, topic: str, msg: Any) -> None:
        self._pubs[topic].publish(msg)
        self.published[topic] += 1

    def destroy_node(self) -> None:
        try:
            self.arm.close()
        finally:
            super().destroy_node()


def cell_nodes(spec: TaskSpec, graph: Any, sim_config: Any, policy: Any,
               recorder_config: Any = None) -> tuple[Any, Any, Any]:
    """The cell profile's nodes on `graph` (fdq_ros.nodes.runtime.NodeGraph): the sim arm (the clock),
    the policy node serving `policy` on sim time (timer mode: the cell learns its instants from the
    command stamps) and, given a RecorderConfig, a recorder on sim time, which the lock-step sim waits
    for at each instant (`recorder_gate`) and which starts a bag at each reset when it records episode bags."""
    from rclpy.parameter import Parameter

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.nodes.recorder import RecorderNode

    sim_time = [Parameter("use_sim_time", value=True)]
    sim = graph.add(SimCellNode(spec, sim_config, context=graph.context))
    controller = graph.add(PolicyNode(
        spec, policy=policy, config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0), context=graph.context,
        parameter_overrides=sim_time))
    recorder = None if recorder_config is None else graph.add(
        RecorderNode(spec, recorder_config, context=graph.context, parameter_overrides=sim_time))
    if recorder is not None:
        sim.gates.append(recorder_gate(sim, controller, recorder))
        recorder.message_hooks.append(sim.poke)
        if recorder.episode_bags:
            sim.boundary_hooks.append(lambda t_ns, episode: recorder.split(t_ns, f"episode_{episode:06d}"))
    return sim, controller, recorder


def recorder_gate(sim: Any, controller: Any, recorder: Any) -> Callable[[], bool]:
    """Lockstep: true once the recorder holds every message sent so far, so that an unstamped one (the
    gripper, /task/done) is logged at the sim time it was sent in, not a tick or more later."""
    topics = [t for t in sim.published if t in recorder.topics]
    parts = [p.topic for p in controller.spec.command.parts]

    def caught_up() -> bool:
        counts = recorder.counts
        if any(counts[t] < sim.published[t] for t in topics):
            return False
        sent = controller.counts["commands"] + controller.counts["safe_commands"]
        return all(counts[p] >= sent for p in parts)

    return caught_up


def cell_connected(sim: Any, controller: Any, recorder: Any) -> bool:
    """Every sim topic the spec reads reaches the controller (and the recorder); every command part
    reaches the sim (and the recorder)."""
    wanted = set(controller.spec.observation_topics)
    rec = set(recorder.topics) if recorder is not None else set()
    for topic, pub in sim._pubs.items():
        if pub.get_subscription_count() < (topic in wanted) + (topic in rec) + (topic == "/clock") * (1 + bool(rec)):
            return False
    return all(p.get_subscription_count() >= 1 + (t in rec) for t, p in controller.commands.publishers.items())
