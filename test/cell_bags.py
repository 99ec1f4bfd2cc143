"""A folder of per-episode bags shaped like most real arm cells, with exact ground truth (issue 37).

`robot_bags.py` writes a cell whose command is one stamped JointState and whose end effector has a
topic of its own. Most real cells look different: a ROS 2 driver re-publishing joint states at
100 Hz, the end-effector pose only in tf, an object tracker slower than the controller and late, the
arm commanded by MoveIt Servo's `TwistStamped` and the gripper by a plain `std_msgs/Float64`, a task
manager that says "done" once, and one bag per episode. `write_cell_bags(folder, ...)` writes such a
recording of the same Lift-like task (robot_bags' kinematic model and controller, reused) and returns
a `CellTruth` holding every message as written and, per episode, the ticks, the exact 7-D actions and
the value the zero-order hold rule must give for any observation block at every tick.

Topics (every bag has all of them registered, also those without a message in it):

| topic | type | rate | what it is, and its quirk |
|---|---|---|---|
| `/joint_states` | sensor_msgs/JointState | 100 Hz | the driver: 7 arm joints `fr3_joint1..7` + 2 fingers `fr3_finger_joint1/2`, position, velocity, effort. Stamped on the driver's own 10 ms clock (one phase for the folder, not the control ticks') with N(0, 0.5 ms) jitter clipped at 1 ms; logged 1 ms + abs(N(0, 0.2 ms)) later. |
| `/tf` | tf2_msgs/TFMessage | 100 Hz | robot_state_publisher: one transform `base_link -> tool0` per joint state, stamped with the joint state's (true) capture time, logged 1.2 ms + abs(N(0, 0.2 ms)) after it. The ONLY place the end-effector pose is. |
| `/tf_static` | tf2_msgs/TFMessage | once per bag | `world -> base_link` (translation BASE_POS, identity rotation), the first message of every bag (transient-local: a late-joining recorder gets it first), stamped and logged at the bag's start. |
| `/tracker/object_pose` | geometry_msgs/PoseStamped | 15 Hz | an object tracker on its own clock phase (one for the folder), frame `world`: stamped at capture (N(0, 0.3 ms) around its 66.7 ms grid), logged 40 ms + N(0, 0.5 ms) clipped at 1 ms later, exactly round(5%) of all captures of the folder dropped (chosen at random). |
| `/servo_node/delta_twist_cmds` | geometry_msgs/TwistStamped | 20 Hz | the arm command (MoveIt Servo, `unitless` command type: each axis in [-1, 1]), frame `base_link`: `twist.linear.x/y/z`, `twist.angular.x/y/z` = action[0:6], stamped exactly at the tick whose state it answers, logged 4 ms + abs(N(0, 0.5 ms)) later. |
| `/gripper/command` | std_msgs/Float64 | 20 Hz | the gripper command = action[6] (+1 closes, -1 opens), no header: logged 5 ms + abs(N(0, 0.5 ms)) after the tick, so a spec pairs it with the arm by receive time (within `tolerance_s` after the arm's stamp). |
| `/task/done` | std_msgs/Bool | once, on success | the task manager: one True per successful episode, logged 3 ms + abs(N(0, 0.3 ms)) after the success tick K. **A failed episode publishes nothing there** (the topic is in the bag, with no message). |

No episode topic: one bag is one episode (`episode: {source: bag}`).

Episodes. Each bag is one episode. The recorder starts LEAD_S (0.5 s) before the first command (the
sensors stream, the arm at rest), the control ticks are t_k = t_0 + k * 50 ms, the command k
answers the state at tick k and moves the arm over [t_k, t_k+1) (robot_bags' model, with the actions
quantised to multiples of QUANTUM = 2**-20, so float32 holds every action exactly). A successful
episode has commands 0..K-1 and `/task/done` True at tick K (the cube lifted); a failed one runs to
the horizon H (commands 0..H-1). After the last command the arm rests and the sensors go on for
TAIL_S (0.25 s) before the recorder stops, so the last transition has its next observation. The next
bag starts RESET_S plus U(0, 1 s) after the previous one ended (so the ticks' phase against the
driver's and the tracker's clocks differs from bag to bag). Log times are wall-clock nanoseconds (from
2023-11-14 22:13:20 UTC), stamps on the same clock.

Lying stamps (`lying_stamps=N`): in every bag, N messages of `lying_topic` (the tracker, or
`/joint_states`) carry a header stamp `lying_offset_s` (1.0 s) off their true capture time, the
sign alternating (+, -, +, ...: a clock stepping forward, then back); their values and log times are
the true ones (the tf of a lying joint state keeps the true stamp). They are chosen among the kept
messages logged between the first and the last tick, at least 5 messages from the topic's first one
in the bag and never two in a row, with their own random generator: the rest of the folder is the
same bytes as with `lying_stamps=0`. `CellMessage.lying` marks them. The hold rule the truth applies
to them (`lying_placed`): `'drop'` (never held: the converter's rule, fdq_ros/convert/stamps.py, for
a stamp further than `alignment.max_stamp_skew_s` from the topic's typical latency), `'log'` or
`'log+delay'` (placed at their receive time), or `'stamp'` (trusted: a converter without the rule).

Exactness. Observations are float64 in the bags, stored float32 by the converter: the truth holds
the float64 values written, so `expected(...).astype(np.float32)` is what a dataset must hold. The
tool0 pose in `world` is composed from `world -> base_link` (identity rotation) and `base_link ->
tool0`, whose quaternion is written as scipy normalises it (a fixed point of normalisation): the
composition then changes no bit and equals `BASE_POS + t` (float64) and the edge's quaternion.

Everything is deterministic per `seed` (numpy's default_rng): same arguments, same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import robot_bags as rb
from scipy.spatial.transform import Rotation

TS = rb.TS

# -- timing ------------------------------------------------------------------------------------------
RATE_HZ = rb.RATE_HZ  # 20 Hz control
PERIOD_NS = rb.PERIOD_NS
T0_NS = rb.T0_NS
QUANTUM = rb.QUANTUM
LEAD_S = 0.5  # the recorder starts this long before the first command
TAIL_S = 0.25  # and stops this long after the last tick
RESET_S = 3.0  # between one bag's end and the next bag's start (plus U(0, 1 s))
JS_PERIOD_NS = 10_000_000  # the driver's 100 Hz clock
JS_JITTER_NS = 500_000  # sigma of its stamps around that clock
JS_JITTER_CLIP_NS = 1_000_000
TRACKER_RATE_HZ = 15
TRACKER_STAMP_JITTER_NS = 300_000  # capture-time jitter (clipped at 3 sigma)
TRACKER_LATENCY_NS = 40_000_000  # capture -> log
TRACKER_LATENCY_JITTER_NS = 500_000  # N(0, this) clipped at +-1 ms
TRACKER_LATENCY_CLIP_NS = 1_000_000
TRACKER_DROP = 0.05
LYING_OFFSET_S = 1.0
NEVER = np.iinfo(np.int64).max  # where a dropped (lying) message is placed: no tick reaches it
# transport delays (log - stamp, or log - tick for the unstamped): fixed part, sigma of the |Gaussian|
DELAY_NS = {
    "/joint_states": (1_000_000, 200_000),
    "/tf": (1_200_000, 200_000),
    "/servo_node/delta_twist_cmds": (4_000_000, 500_000),
    "/gripper/command": (5_000_000, 500_000),
    "/task/done": (3_000_000, 300_000),
}

# -- topics ----------------------------------------------------------------------------------------
JOINT_STATES, TF, TF_STATIC = "/joint_states", "/tf", "/tf_static"
TRACKER = "/tracker/object_pose"
ARM = "/servo_node/delta_twist_cmds"
GRIPPER = "/gripper/command"
DONE = "/task/done"
TOPICS = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    TRACKER: "geometry_msgs/msg/PoseStamped",
    ARM: "geometry_msgs/msg/TwistStamped",
    GRIPPER: "std_msgs/msg/Float64",
    DONE: "std_msgs/msg/Bool",
}
UNSTAMPED = (GRIPPER, DONE)
NOMINAL_RATE_HZ = {JOINT_STATES: 100.0, TF: 100.0, TRACKER: 15.0, ARM: 20.0, GRIPPER: 20.0}
JOINT_NAMES = [f"fr3_joint{i}" for i in range(1, 8)] + ["fr3_finger_joint1", "fr3_finger_joint2"]
WORLD, BASE, TOOL = "world", "base_link", "tool0"
BASE_POS = rb.BASE_POS  # world -> base_link translation (rotation: identity)
ARM_FIELDS = ["twist.linear.x", "twist.linear.y", "twist.linear.z",
              "twist.angular.x", "twist.angular.y", "twist.angular.z"]
ACTION_NAMES = ["linear_x", "linear_y", "linear_z", "angular_x", "angular_y", "angular_z", "gripper"]
TRANSFORM_FIELDS = ["translation.x", "translation.y", "translation.z",
                    "rotation.x", "rotation.y", "rotation.z", "rotation.w"]
_POSE_FIELDS = ["pose.position.x", "pose.position.y", "pose.position.z",
                "pose.orientation.x", "pose.orientation.y", "pose.orientation.z", "pose.orientation.w"]
# The values the truth holds per topic, in this column order: the field paths a task spec names.
FIELDS: dict[str, list[str]] = {
    JOINT_STATES: [f"{k}[{i}]" for k in ("position", "velocity", "effort") for i in range(9)],
    TF: [f"transforms[0].transform.{p}" for p in TRANSFORM_FIELDS],
    TRACKER: _POSE_FIELDS,
    ARM: ARM_FIELDS,
    GRIPPER: ["data"],
    DONE: ["data"],
}

CELL_SPEC_TEXT = """\
# The hand-written task spec of the cell test/cell_bags.py writes (issue 37's multi-part command).
schema_version: 1
name: cell_twist
env: {suite: none, name: CellLift}
control_rate_hz: 20.0
horizon: 80
success_ends_episode: true
alignment:
  stamp: header
  tolerance_s: 0.025
  step_source: command
  step_part: arm                                       # the arm's TwistStamped makes the steps
  topics:
    /joint_states: {max_age_s: 0.025}                  # 100 Hz, 1 ms jitter
    /tf: {max_age_s: 0.025}                            # base_link -> tool0 at 100 Hz
    /tracker/object_pose: {delay_s: 0.041, max_age_s: 0.25}  # 15 Hz, 40+-1 ms late, 5% dropped
    /gripper/command: {stamp: log, max_age_s: 0.1}     # unstamped, logged ~5 ms after the arm's tick
    /task/done: {stamp: log, delay_s: -0.01}           # unstamped, logged ~3 ms after the success tick
observation:
  - name: joint_pos
    topic: /joint_states
    type: sensor_msgs/msg/JointState
    fields: ["position[0]", "position[1]", "position[2]", "position[3]", "position[4]", "position[5]",
             "position[6]", "position[7]", "position[8]"]
    names: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7,
            fr3_finger_joint1, fr3_finger_joint2]
  - name: tool0_pos
    tf: {parent: world, child: tool0}
    fields: [translation.x, translation.y, translation.z]
  - name: tool0_quat
    tf: {parent: world, child: tool0}
    fields: [rotation.x, rotation.y, rotation.z, rotation.w]
  - name: object_pos
    topic: /tracker/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
command:
  - name: arm
    topic: /servo_node/delta_twist_cmds
    type: geometry_msgs/msg/TwistStamped
    fields: [twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z]
    low: -1.0
    high: 1.0
  - name: gripper
    topic: /gripper/command
    type: std_msgs/msg/Float64
    fields: [data]
    low: -1.0
    high: 1.0
reward: {source: success}
success: {topic: /task/done, type: std_msgs/msg/Bool, field: data}
episode: {source: bag}
"""


# -- ground truth -----------------------------------------------------------------------------------


@dataclass
class CellMessage:
    """One message as written: header stamp (None: no header), log time, values (FIELDS order)."""

    topic: str
    stamp_ns: int | None
    log_ns: int
    values: np.ndarray
    capture_ns: int | None = None  # the true capture time (== stamp_ns unless lying)
    lying: bool = False  # the header stamp is lying_offset_s off the capture time


@dataclass
class Timing:
    """How a hold places one topic's messages (a TopicTiming's numbers, in ns)."""

    stamp: str = "header"  # or "log"
    delay_ns: int = 0
    max_age_ns: int | None = None  # None: no limit

    @classmethod
    def of(cls, spec: Any, topic: str) -> Timing:
        """The timing a parsed TaskSpec gives `topic`."""
        t = spec.timing(topic)
        return cls(t.stamp, round(t.delay_s * 1e9), round(t.max_age_s * 1e9))


@dataclass
class CellEpisode:
    """One episode = one bag: its ticks, actions, outcome and messages."""

    index: int
    bag: Path
    ticks_ns: np.ndarray  # control ticks 0..K (success) or 0..H
    actions: np.ndarray  # (steps, 7): linear xyz, angular xyz, gripper; multiples of QUANTUM
    success: bool
    success_step: int | None  # K: the tick /task/done reports; None for a failure
    start_ns: int  # the recorder's start (the /tf_static message)
    end_ns: int  # its stop (no message logged after)
    states: list[rb._State] = field(repr=False, default_factory=list)  # the cell at each tick
    messages: dict[str, list[CellMessage]] = field(repr=False, default_factory=dict)
    dropped: dict[str, list[int]] = field(default_factory=dict)  # topic -> captures not published

    @property
    def steps(self) -> int:
        """Commands (transitions) in the episode."""
        return len(self.actions)

    def lying(self, topic: str) -> list[CellMessage]:
        return [m for m in self.messages.get(topic, []) if m.lying]

    def placed_ns(self, topic: str, timing: Timing, lying_placed: str = "drop") -> np.ndarray:
        """Where the hold places each message of `topic` (in message order): header stamp or log
        time, plus the delay; a lying message by `lying_placed`: 'drop' (never: NEVER), 'log',
        'log+delay' or 'stamp'."""
        out = []
        for m in self.messages.get(topic, []):
            if m.stamp_ns is None or timing.stamp == "log":
                out.append(m.log_ns + timing.delay_ns)
            elif m.lying and lying_placed == "drop":
                out.append(NEVER)
            elif m.lying and lying_placed != "stamp":
                out.append(m.log_ns + (timing.delay_ns if lying_placed == "log+delay" else 0))
            else:
                out.append(m.stamp_ns + timing.delay_ns)
        return np.array(out, dtype=np.int64)

    def held_index(self, topic: str, timing: Timing, at_ns: np.ndarray | None = None,
                   lying_placed: str = "drop") -> np.ndarray:
        """For each tick (or time in `at_ns`): the index (message order) of the latest message placed
        at or before it, no older than timing.max_age_ns; -1 where none is, -2 where it is stale."""
        at = self.ticks_ns if at_ns is None else np.asarray(at_ns, dtype=np.int64)
        placed = self.placed_ns(topic, timing, lying_placed)
        if placed.size == 0:
            return np.full(len(at), -1, dtype=np.int64)
        order = np.argsort(placed, kind="stable")
        j = np.searchsorted(placed[order], at, side="right") - 1
        idx = np.where(j >= 0, order[np.maximum(j, 0)], -1)
        if timing.max_age_ns is not None:
            stale = (j >= 0) & (at - placed[np.maximum(idx, 0)] > timing.max_age_ns)
            idx = np.where(stale, -2, idx)
        return idx

    def held(self, topic: str, fields: Sequence[str], timing: Timing, lying_placed: str = "drop") -> np.ndarray:
        """(ticks, len(fields)): the held message's values at each tick (the zero-order hold), NaN
        where there is none or it is too old."""
        cols = [FIELDS[topic].index(f) for f in fields]
        msgs = self.messages.get(topic, [])
        idx = self.held_index(topic, timing, lying_placed=lying_placed)
        out = np.full((len(idx), len(cols)), np.nan)
        for k, i in enumerate(idx.tolist()):
            if i >= 0:
                out[k] = msgs[i].values[cols]
        return out

    def tf_pose(self, parent: str, child: str, timing: Timing) -> np.ndarray:
        """(ticks, 7): the pose of `child` in `parent` (TRANSFORM_FIELDS order) from the held
        `base_link -> tool0` transform (the only dynamic edge) and the static `world -> base_link`."""
        edge = self.held(TF, FIELDS[TF], timing)
        if (parent, child) == (BASE, TOOL):
            return edge
        if (parent, child) == (WORLD, TOOL):
            out = edge.copy()
            out[:, :3] = BASE_POS + edge[:, :3]  # identity rotation: what the composition computes
            return out
        raise NotImplementedError(f"tf chain {parent} -> {child}: the cell's truth has world/base_link -> tool0")

    def expected(self, spec: Any, lying_placed: str = "drop") -> np.ndarray:
        """(ticks, spec.obs_dim) float64: the observation a converter must build at every tick from a
        parsed TaskSpec (its blocks in spec order, each held under the spec's timing of its topic),
        NaN in the blocks it cannot (none yet, or too old). `.astype(np.float32)` is the dataset's."""
        blocks: dict[str, np.ndarray] = {}
        for f in spec.observation:
            if f.kind == "topic":
                blocks[f.name] = self.held(f.topic, f.fields, Timing.of(spec, f.topic), lying_placed)
            elif f.kind == "tf":
                pose = self.tf_pose(*f.tf, Timing.of(spec, TF))
                blocks[f.name] = pose[:, [TRANSFORM_FIELDS.index(p) for p in f.fields]]
        for f in spec.observation:
            if f.kind == "difference":
                a, b = f.difference
                blocks[f.name] = blocks[a] - blocks[b]
        return np.concatenate([blocks[f.name] for f in spec.observation], axis=1)

    def truth(self, topic: str) -> np.ndarray:
        """(ticks, len(FIELDS[topic])): the exact value of a sensor topic at every tick (as if sampled
        exactly on it)."""
        actions = list(self.actions)
        return np.array([_sensor_values(topic, rb._state_at(self.states, actions, self.ticks_ns, t))
                         for t in self.ticks_ns.tolist()])


@dataclass
class CellTruth:
    """What `write_cell_bags` wrote: the folder, one bag and one episode each, every message."""

    folder: Path
    bags: list[Path]
    episodes: list[CellEpisode]
    storage: str
    seed: int
    lying_topic: str
    topics: dict[str, str] = field(default_factory=lambda: dict(TOPICS))

    @property
    def successes(self) -> list[bool]:
        return [e.success for e in self.episodes]

    @property
    def steps(self) -> int:
        return sum(e.steps for e in self.episodes)

    def messages(self, topic: str) -> list[CellMessage]:
        """Every message written on `topic`, episode by episode (/tf_static: one per bag, not here)."""
        return [m for e in self.episodes for m in e.messages.get(topic, [])]

    def count(self, topic: str) -> int:
        return len(self.bags) if topic == TF_STATIC else len(self.messages(topic))

    def dropped(self, topic: str) -> list[int]:
        return [c for e in self.episodes for c in e.dropped.get(topic, [])]

    def lying(self, topic: str | None = None) -> list[CellMessage]:
        return [m for e in self.episodes for m in e.lying(topic or self.lying_topic)]

    @property
    def by_tick(self) -> dict[int, tuple[CellEpisode, int]]:
        """tick (ns) -> (episode, k): ticks are unique over the folder."""
        return {int(t): (e, k) for e in self.episodes for k, t in enumerate(e.ticks_ns.tolist())}


# -- values ------------------------------------------------------------------------------------------


def _normalised(q: np.ndarray) -> np.ndarray:
    """The quaternion(s) as scipy normalises them: composing with identities changes no bit."""
    return Rotation.from_quat(q).as_quat()


def _sensor_values(topic: str, s: rb._State) -> np.ndarray:
    """The values a sensor message of `topic` carries for state `s`, in FIELDS[topic] order."""
    if topic == JOINT_STATES:
        qv = rb._values("/joint_states", s)  # 9 positions, 9 velocities
        effort = np.concatenate([3.0 * np.sin(qv[:7]), [-20.0 * s.g_rate] * 2])
        return np.concatenate([qv, effort])
    if topic == TF:
        return np.concatenate([s.p - BASE_POS, _normalised(rb._quat_eef(s.yaw))])
    if topic == TRACKER:
        return rb._values("/vision/cube_pose", s)
    raise KeyError(topic)


def _clipped(rng: np.random.Generator, sigma: int, clip: int) -> int:
    return int(round(float(np.clip(rng.normal() * sigma, -clip, clip))))


def _delay(rng: np.random.Generator, topic: str) -> int:
    fixed, sigma = DELAY_NS[topic]
    return fixed + int(round(abs(float(rng.normal())) * sigma))


def _episode_messages(rng: np.random.Generator, ep: CellEpisode, js_phase: int, tracker_phase: int) -> None:
    """Every message of one episode's bag (tf_static aside), true stamps, in topic lists."""
    ticks, actions, states = ep.ticks_ns, list(ep.actions), ep.states
    msgs: dict[str, list[CellMessage]] = {t: [] for t in (JOINT_STATES, TF, TRACKER, ARM, GRIPPER, DONE)}
    start, end = ep.start_ns, ep.end_ns

    def state(t: int) -> rb._State:
        return rb._state_at(states, actions, ticks, t)

    # The driver: 100 Hz on its own clock; robot_state_publisher's tf from each joint state.
    first = start + (js_phase - start) % JS_PERIOD_NS
    for c in range(first, end, JS_PERIOD_NS):
        stamp = c + _clipped(rng, JS_JITTER_NS, JS_JITTER_CLIP_NS)
        log = stamp + _delay(rng, JOINT_STATES)
        if log >= end:
            break
        s = state(stamp)
        msgs[JOINT_STATES].append(CellMessage(JOINT_STATES, stamp, log, _sensor_values(JOINT_STATES, s), stamp))
        msgs[TF].append(CellMessage(TF, stamp, stamp + _delay(rng, TF), _sensor_values(TF, s), stamp))
    # The commands: the arm stamped at the tick, the gripper unstamped, both logged a few ms later.
    for k, a in enumerate(actions):
        t = int(ticks[k])
        msgs[ARM].append(CellMessage(ARM, t, t + _delay(rng, ARM), a[:6].copy(), t))
        msgs[GRIPPER].append(CellMessage(GRIPPER, None, t + _delay(rng, GRIPPER), a[6:].copy(), t))
    if ep.success_step is not None:
        t = int(ticks[ep.success_step])
        msgs[DONE].append(CellMessage(DONE, None, t + _delay(rng, DONE), np.array([1.0]), t))
    # The tracker: 15 Hz on its own clock, logged 40 ms after capture (kept only if logged in time).
    j = -((-(start - tracker_phase) * TRACKER_RATE_HZ) // 1_000_000_000)  # first capture at or after start
    while True:
        c = tracker_phase + (j * 1_000_000_000) // TRACKER_RATE_HZ
        stamp = c + _clipped(rng, TRACKER_STAMP_JITTER_NS, 3 * TRACKER_STAMP_JITTER_NS)
        log = stamp + TRACKER_LATENCY_NS + _clipped(rng, TRACKER_LATENCY_JITTER_NS, TRACKER_LATENCY_CLIP_NS)
        if log >= end:
            break
        if stamp >= start:
            msgs[TRACKER].append(CellMessage(TRACKER, stamp, log, _sensor_values(TRACKER, state(stamp)), stamp))
        j += 1
    ep.messages = msgs


# -- messages (plain dicts: mcap_ros2 encodes them; rosbags gets classes built from them) ------------


def _message_dict(m: CellMessage) -> dict:
    v = [float(x) for x in m.values]
    if m.topic == JOINT_STATES:
        return {"header": rb._header(m.stamp_ns, ""), "name": JOINT_NAMES,
                "position": v[:9], "velocity": v[9:18], "effort": v[18:]}
    if m.topic == TF:
        return {"transforms": [rb._transform(m.stamp_ns, BASE, TOOL, v[:3], v[3:])]}
    if m.topic == TRACKER:
        return {"header": rb._header(m.stamp_ns, WORLD), "pose": rb._pose(v)}
    if m.topic == ARM:
        return {"header": rb._header(m.stamp_ns, BASE),
                "twist": {"linear": {"x": v[0], "y": v[1], "z": v[2]},
                          "angular": {"x": v[3], "y": v[4], "z": v[5]}}}
    if m.topic == GRIPPER:
        return {"data": v[0]}
    if m.topic == DONE:
        return {"data": bool(v[0] > 0.5)}
    raise KeyError(m.topic)


def _tf_static(stamp: int) -> dict:
    return {"transforms": [rb._transform(stamp, WORLD, BASE, BASE_POS, [0.0, 0.0, 0.0, 1.0])]}


class _BagOut:
    """One bag: a bare .mcap (mcap_ros2) or a rosbag2 sqlite3 directory (rosbags), every topic
    registered up front (as a recorder does on discovery), so a topic without messages is listed."""

    def __init__(self, path: Path, storage: str, topics: dict[str, str]) -> None:
        self.storage, self.topics = storage, topics
        if storage == "mcap":
            from mcap_ros2.writer import Writer as McapWriter

            self._stream = path.open("wb")
            self._writer = McapWriter(self._stream, chunk_size=256 * 1024)
            self._schemas = {}
            for msgtype in sorted(set(topics.values())):
                text, _md5 = TS.generate_msgdef(msgtype, ros_version=2)
                self._schemas[msgtype] = self._writer.register_msgdef(msgtype, text)
            for topic, msgtype in topics.items():  # mcap_ros2 registers channels lazily: do it now
                self._writer._channel_ids[topic] = self._writer._writer.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype].id)
        elif storage == "sqlite3":
            from rosbags.rosbag2 import StoragePlugin, Writer

            self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
            self._writer.open()
            self._conns = {t: self._writer.add_connection(t, ty, typestore=TS) for t, ty in topics.items()}
        else:
            raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")

    def write(self, topic: str, log_ns: int, msg: dict) -> None:
        msgtype = self.topics[topic]
        if self.storage == "mcap":
            self._writer.write_message(topic, self._schemas[msgtype], msg, log_time=log_ns, publish_time=log_ns)
        else:
            self._writer.write(self._conns[topic], log_ns, TS.serialize_cdr(rb._to_rosbags(msgtype, msg), msgtype))

    def close(self) -> None:
        if self.storage == "mcap":
            self._writer.finish()
            self._stream.close()
        else:
            self._writer.close()


# -- the writer --------------------------------------------------------------------------------------


def _choose_lying(rng: np.random.Generator, ep: CellEpisode, topic: str, n: int, offset_ns: int) -> None:
    """Make n messages of `topic` in this episode lie (see the module docstring)."""
    if n <= 0:
        return
    msgs = ep.messages[topic]
    t0, t1 = int(ep.ticks_ns[0]), int(ep.ticks_ns[-1])
    eligible = [i for i, m in enumerate(msgs) if i >= 5 and t0 <= m.log_ns <= t1]
    chosen: list[int] = []
    for i in rng.permutation(eligible).tolist():
        if all(abs(i - c) > 1 for c in chosen):
            chosen.append(i)
        if len(chosen) == n:
            break
    if len(chosen) < n:
        raise ValueError(f"episode {ep.index}: only {len(chosen)} of {topic}'s messages can lie, asked {n}")
    for r, i in enumerate(sorted(chosen)):
        m = msgs[i]
        m.stamp_ns = m.capture_ns + (offset_ns if r % 2 == 0 else -offset_ns)
        m.lying = True


def write_cell_bags(
    folder: str | Path,
    episodes: int = 10,
    seed: int = 0,
    storage: str = "mcap",
    lying_stamps: int = 0,
    *,
    lying_topic: str = TRACKER,
    lying_offset_s: float = LYING_OFFSET_S,
    outcomes: Sequence[bool] | None = None,
    horizon: int = 80,
    noise: float = 0.05,
) -> CellTruth:
    """Write a cell-shaped folder of per-episode bags (module docstring) and return its truth.

    folder: receives `episode_000.mcap`, ... (storage 'mcap': bare MCAP files, mcap_ros2's writer)
    or `episode_000/`, ... (storage 'sqlite3': rosbag2 directories, rosbags' writer).
    lying_stamps: per bag, that many messages of `lying_topic` (TRACKER or JOINT_STATES) stamped
    `lying_offset_s` off their capture time, the sign alternating.
    outcomes: which episodes succeed (default: every third fails, starting with the third).
    """
    if lying_topic not in (TRACKER, JOINT_STATES):
        raise ValueError(f"lying_topic must be {TRACKER} or {JOINT_STATES}, got {lying_topic!r}")
    folder = Path(folder)
    outcomes = list(outcomes) if outcomes is not None else [i % 3 != 2 for i in range(episodes)]
    if len(outcomes) != episodes:
        raise ValueError(f"{len(outcomes)} outcomes for {episodes} episodes")
    rng = np.random.default_rng(seed)
    lie_rng = np.random.default_rng([seed, 37])  # the liars' own draws: the rest is the same bytes
    js_phase = int(rng.integers(0, JS_PERIOD_NS))
    tracker_phase = int(rng.integers(0, 1_000_000_000 // TRACKER_RATE_HZ))
    lead, tail, reset = (round(x * 1e9) for x in (LEAD_S, TAIL_S, RESET_S))

    eps: list[CellEpisode] = []
    start = T0_NS
    suffix = ".mcap" if storage == "mcap" else ""
    for i in range(episodes):
        states, actions, k_success = rb._simulate(rng, outcomes[i], horizon, noise, QUANTUM)
        ticks = start + lead + PERIOD_NS * np.arange(len(states), dtype=np.int64)
        end = int(ticks[-1]) + tail
        eps.append(CellEpisode(i, folder / f"episode_{i:03d}{suffix}", ticks,
                               np.array(actions, dtype=np.float64).reshape(-1, 7), k_success is not None,
                               k_success, start, end, states))
        start = end + reset + int(rng.integers(0, 1_000_000_000))  # the cell's reset takes 3-4 s
    for ep in eps:
        _episode_messages(rng, ep, js_phase, tracker_phase)

    # 5% of all captures dropped (exactly), chosen at random over the whole folder.
    captured = [(e.index, j) for e in eps for j in range(len(e.messages[TRACKER]))]
    n_drop = int(round(TRACKER_DROP * len(captured)))
    drop = {captured[j] for j in rng.choice(len(captured), size=n_drop, replace=False).tolist()}
    for e in eps:
        kept, lost = [], []
        for j, m in enumerate(e.messages[TRACKER]):
            (lost if (e.index, j) in drop else kept).append(m)
        e.messages[TRACKER] = kept
        e.dropped[TRACKER] = [m.capture_ns for m in lost]
    offset = round(lying_offset_s * 1e9)
    for e in eps:
        _choose_lying(lie_rng, e, lying_topic, lying_stamps, offset)

    folder.mkdir(parents=True, exist_ok=True)
    for e in eps:
        records: list[tuple[int, str, int, dict]] = [(e.start_ns, "", 0, _tf_static(e.start_ns))]
        for topic, ms in e.messages.items():
            records.extend((m.log_ns, topic, n, _message_dict(m)) for n, m in enumerate(ms))
        records.sort(key=lambda r: (r[0], r[1], r[2]))
        out = _BagOut(e.bag, storage, TOPICS)
        try:
            for log_ns, topic, _n, msg in records:
                out.write(topic or TF_STATIC, log_ns, msg)
        finally:
            out.close()
    return CellTruth(folder, [e.bag for e in eps], eps, storage, seed, lying_topic)


def cell_spec(text: str = CELL_SPEC_TEXT, **changes: Any) -> Any:
    """CELL_SPEC_TEXT (or another spec text) parsed, top-level keys replaced by `changes`."""
    import yaml

    from fdq_ros.spec.task_spec import parse_task_spec

    data = yaml.safe_load(text)
    data.update(changes)
    return parse_task_spec(data, "cell_twist (test)")


__all__ = ["ACTION_NAMES", "ARM", "BASE_POS", "CELL_SPEC_TEXT", "DONE", "FIELDS", "GRIPPER", "JOINT_NAMES",
           "JOINT_STATES", "TF", "TF_STATIC", "TOPICS", "TRACKER", "CellEpisode", "CellMessage", "CellTruth",
           "Timing", "cell_spec", "write_cell_bags"]
