"""Bags shaped like a real robot cell's recording (not like our simulator's), with known ground truth.

`bag_builder.py` writes what our sim publishes: every topic stamped with the same sim-time tick,
success and episode on one stamped JointState. A real cell's logger does none of that, and the
converter and `fdq-inspect` must cope with what it does instead. `write_robot_bag(path, ...)`
writes such a recording of a Lift-like task (a Panda-like arm moves to a cube, closes its gripper,
lifts the cube) and returns a `GroundTruth` with the exact value of every signal at every control
tick, so tests can check what a tool makes of the bag against what really happened.

Topics (what a real cell publishes, and the quirk each one carries on purpose):

| topic | type | rate | quirk (why) |
|---|---|---|---|
| `/joint_states` | sensor_msgs/JointState | 20 Hz | 7 arm joints `panda_joint1..7` + 2 fingers `panda_finger_joint1/2`, position + velocity. Header stamp = tick + Gaussian jitter (sigma 2 ms, clipped at 3 sigma): a driver stamps when it samples, never exactly on the control tick. Logged 1 ms + abs(N(0, 0.3 ms)) after its stamp (transport). |
| `/eef_pose` | geometry_msgs/PoseStamped | 20 Hz | frame `world`; its own jitter (same law), logged 1.5 ms + abs(N(0, 0.3 ms)) late. |
| `/vision/cube_pose` | geometry_msgs/PoseStamped | **10 Hz** | a camera tracker: its own clock phase (not on the ticks), stamped at capture (sigma 1 ms), logged **30 ms** (+ N(0, 1 ms), clipped at 3 ms) after it (image processing), **3% of captures dropped** (exactly round(3% of the captures), chosen at random). Slower than the control loop, late and lossy: what a vision pipeline is. |
| `/cmd` | sensor_msgs/JointState | 20 Hz | the 7-D command, axes `dx dy dz dax day daz gripper` in `position[0..6]` in [-1, 1] (as `config/lift.yaml`'s command); stamped exactly at the tick whose state it answers, logged 4 ms + abs(N(0, 0.5 ms)) later (compute time). With `command_rate_hz` (a multiple of 20 Hz, e.g. 100): a teleop-like stream, below. |
| `/success` | **std_msgs/Bool** | 20 Hz | no header: only the log time (tick + 3 ms + abs(N(0, 0.3 ms))) places it. Published at every tick of an episode, True at the success tick. Task managers publish plain flags. |
| `/episode` | **std_msgs/UInt32** | once per episode | no header; **published once, at each episode start** (logged 10 ms before tick 0): a counter, not a per-step signal. |
| `/tf`, `/tf_static` | tf2_msgs/TFMessage | 20 Hz / once per bag | only with `tf=True`: `world -> panda_link0` and `world -> camera_link` static, `panda_link0 -> panda_hand` dynamic, stamped with the joint states' stamp. |
| `/task_state` | sensor_msgs/JointState | 20 Hz | only with `task_state=True`: names `success`, `episode` in `position[0..1]`, stamped exactly at each tick (when /success is), logged like /success. Not what a real cell does: the stamped variant our task-spec schema can name, so converter tests can take the unstamped signals out of the picture and see the alignment quirks alone. |

Episodes. Control ticks are t_k = t_start + k * 50 ms. At tick k the state is observed and the
command k answering it is published; the kinematic model below moves the arm under command k over
[t_k, t_k+1). A **successful** episode ends at the tick K where the cube is lifted: `/success` is
True at K, and the logger **stops publishing observations at the success step**: no observation is
stamped at or after tick K (joint states, eef pose, tf: ticks 0..K-1; captures before t_K), and
there is no command K. So the last, terminal transition (command K-1) has no next observation: the
exact case real loggers produce. A **failed** episode (the gripper closes beside the cube) runs to
the horizon H: observations at ticks 0..H, commands 0..H-1, `/success` False at ticks 0..H.
Between episodes the logger pauses for `reset_s` (the cell resets; nothing is recorded).

Layouts: `single` (one bag, all episodes) or `per_episode` (a folder with one bag per episode,
`episode_000...`); storage `mcap` (a bare .mcap file written by mcap_ros2's Writer, the schemas
registered from the ROS 2 Jazzy .msg definitions) or `sqlite3` (a rosbag2 directory written by
rosbags' Writer). Log times are wall-clock nanoseconds (starting 2023-11-14 22:13:20 UTC).

The kinematic model (exact, so the truth is exact at any instant): eef velocity = 0.25 m/s times
command[0:3], yaw rate = 1 rad/s times command[5] (dax, day are ignored: the tool points down),
finger opening g in [0, 0.04] m moves at -0.1 m/s times command[6] (+1 closes) and stops at the
cube's half width (0.02 m) when the cube is between the fingers. The cube (4 cm, on the table at
z = 0.82) is attached at the first tick where the fingers touch it, then moves with the hand.
Success: cube z > 0.86. Joint positions are a fixed linear map of (eef position, yaw) (a stand-in
for the arm's inverse kinematics), velocities its derivative; fingers are (g, g). The command is a
noisy proportional controller (approach above the cube, descend, close, lift).

Commands faster than the control rate (`command_rate_hz=100`: n = 5 sub-commands per tick).
The 20 Hz action a_k of tick k (what moves the model over [t_k, t_k+1), and the truth's
`actions[k]`) is sent as n sub-commands stamped t_k + j * 50 ms / n, j = 0..n-1 (`commands[k, j]`;
each logged like the 20 Hz command): with `command_kind='absolute'` they scatter around a_k in
+e/-e pairs (the last one is a_k itself for odd n), staying in [-1, 1], so their **mean** is a_k;
with `command_kind='delta'` they are parts of a_k (about a_k / n each, plus noise) whose **sum** is
a_k; a list of 7 kinds mixes them per axis (a teleop device: delta arm axes, an absolute gripper
button). Exactly, not within rounding: the actions and the sub-commands are then multiples of
QUANTUM = 2**-20 (the controller's output is rounded to it), so every partial sum in stamp order is
exact in float64 and n * a_k / n is a_k; float32 holds them exactly too. The sub-commands take
their own generator, so the other topics' timing is drawn as without the option (the rounded
actions move the arm by up to 2**-21 of a command per tick, so an episode may end a tick earlier or
later). A rate of 20 Hz (or None) is the plain 20 Hz stream: the same bytes as without it.

Everything is deterministic per `seed` (numpy's default_rng): same seed, same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)

# -- timing --------------------------------------------------------------------------------------
RATE_HZ = 20.0
PERIOD_NS = 50_000_000
DT = PERIOD_NS / 1e9
T0_NS = 1_700_000_000 * 1_000_000_000  # 2023-11-14 22:13:20 UTC: wall-clock stamps, as a real cell
STAMP_JITTER_NS = 2_000_000  # sigma of the sensors' header stamps around the tick
JITTER_CLIP = 3.0  # sigmas
VISION_PERIOD_NS = 100_000_000  # 10 Hz
VISION_LATENCY_NS = 30_000_000  # capture -> log
VISION_LATENCY_JITTER_NS = 1_000_000
VISION_DROP = 0.03
EPISODE_LEAD_NS = 10_000_000  # /episode is logged this long before tick 0
QUANTUM = 2.0**-20  # actions and sub-commands of a faster command stream are multiples of this
RESET_S = 3.0
# transport delays (log - stamp): fixed part, sigma of the |Gaussian| part
DELAY_NS = {
    "/joint_states": (1_000_000, 300_000),
    "/eef_pose": (1_500_000, 300_000),
    "/tf": (1_200_000, 300_000),
    "/cmd": (4_000_000, 500_000),
    "/success": (3_000_000, 300_000),
    "/task_state": (3_000_000, 300_000),
}

# -- topics ----------------------------------------------------------------------------------------
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
COMMAND_NAMES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/eef_pose": "geometry_msgs/msg/PoseStamped",
    "/vision/cube_pose": "geometry_msgs/msg/PoseStamped",
    "/cmd": "sensor_msgs/msg/JointState",
    "/success": "std_msgs/msg/Bool",
    "/episode": "std_msgs/msg/UInt32",
}
TF_TOPICS = {"/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage"}
TASK_STATE_TOPICS = {"/task_state": "sensor_msgs/msg/JointState"}
TASK_STATE_NAMES = ["success", "episode"]
UNSTAMPED = ("/success", "/episode")
NOMINAL_RATE_HZ = {"/joint_states": 20.0, "/eef_pose": 20.0, "/vision/cube_pose": 10.0, "/cmd": 20.0,
                   "/success": 20.0, "/tf": 20.0}
_POSE_FIELDS = ["pose.position.x", "pose.position.y", "pose.position.z",
                "pose.orientation.x", "pose.orientation.y", "pose.orientation.z", "pose.orientation.w"]
# The values the truth holds per topic, in this column order: the field paths a task spec would name.
FIELDS: dict[str, list[str]] = {
    "/joint_states": [f"position[{i}]" for i in range(9)] + [f"velocity[{i}]" for i in range(9)],
    "/eef_pose": _POSE_FIELDS,
    "/vision/cube_pose": _POSE_FIELDS,
    "/cmd": [f"position[{i}]" for i in range(7)],
    "/success": ["data"],
    "/episode": ["data"],
    "/task_state": ["position[0]", "position[1]"],
    "/tf": ["transforms[0].transform.translation.x", "transforms[0].transform.translation.y",
            "transforms[0].transform.translation.z", "transforms[0].transform.rotation.x",
            "transforms[0].transform.rotation.y", "transforms[0].transform.rotation.z",
            "transforms[0].transform.rotation.w"],
}

# -- the cell --------------------------------------------------------------------------------------
V_MAX = 0.25  # m/s at |command| = 1
W_MAX = 1.0  # rad/s
G_RATE = 0.1  # m/s finger speed at |gripper| = 1
G_OPEN = 0.04
CUBE_HALF = 0.02
TABLE_Z = 0.80
CUBE_Z0 = TABLE_Z + CUBE_HALF
SUCCESS_Z = CUBE_Z0 + 0.04
NEAR = 0.012  # the cube is between the fingers when the hand is this close (per axis)
MISS_OFFSET = 0.035  # a failing episode closes the gripper this far beside the cube (x)
BASE_POS = np.array([-0.56, 0.0, 0.912])  # world -> panda_link0
CAMERA_POS = np.array([0.5, 0.0, 1.6])
P_REF = np.array([-0.1, 0.0, 1.0])
Q_REF = np.array([0.0, 0.2, 0.0, -2.4, 0.0, 2.6, 0.8])
_IK = np.random.default_rng(12345).uniform(-1.5, 1.5, size=(7, 3))  # fixed "inverse kinematics"
_IK_YAW = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@dataclass
class _State:
    """The cell at one instant."""

    p: np.ndarray  # eef position (world)
    yaw: float
    g: float  # finger opening per finger
    cube: np.ndarray
    cube_yaw: float
    attached: bool = False
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_offset: float = 0.0
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # velocities (for joint velocity)
    yaw_rate: float = 0.0
    g_rate: float = 0.0

    def copy(self) -> _State:
        return _State(self.p.copy(), self.yaw, self.g, self.cube.copy(), self.cube_yaw, self.attached,
                      self.offset.copy(), self.yaw_offset, self.v.copy(), self.yaw_rate, self.g_rate)


def _near(s: _State) -> bool:
    return s.attached or bool(np.all(np.abs(s.p - s.cube) < NEAR))


def _advance(s: _State, action: np.ndarray | None, tau: float) -> _State:
    """The state `tau` seconds (0 <= tau <= one period) after `s` under `action` (None: at rest)."""
    out = s.copy()
    if action is None:
        out.v[:] = 0.0
        out.yaw_rate = out.g_rate = 0.0
        return out
    v = V_MAX * action[:3]
    w = W_MAX * action[5]
    r = -G_RATE * action[6]
    lo = CUBE_HALF if _near(s) else 0.0
    g_free = s.g + r * tau
    out.p = s.p + v * tau
    out.yaw = s.yaw + w * tau
    out.g = float(min(max(g_free, lo), G_OPEN))
    out.v, out.yaw_rate = v, w
    out.g_rate = r if (r < 0 and g_free > lo) or (r > 0 and g_free < G_OPEN) else 0.0
    if s.attached:
        out.cube = out.p + s.offset
        out.cube_yaw = out.yaw + s.yaw_offset
    return out


def _policy(s: _State, miss: bool, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """A proportional controller: above the cube, down, close, lift (beside the cube when `miss`)."""
    a = np.zeros(7)
    target_xy = s.cube[:2] + (np.array([MISS_OFFSET, 0.0]) if miss else 0.0)
    if s.attached:
        target = np.array([s.p[0], s.p[1], CUBE_Z0 + 0.12])
        grip = 1.0
    elif np.linalg.norm(s.p[:2] - target_xy) > 0.008:
        target = np.array([*target_xy, s.cube[2] + 0.08])
        grip = -1.0
    elif s.p[2] - s.cube[2] > 0.006:
        target = np.array([*target_xy, s.cube[2]])
        grip = -1.0
    else:
        target = s.p.copy()
        grip = 1.0
    a[:3] = 0.6 * (target - s.p) / (V_MAX * DT)
    a[5] = 0.6 * (s.cube_yaw - s.yaw) / (W_MAX * DT)
    a[6] = grip
    a[:6] += rng.normal(0.0, sigma, 6)
    a[3:5] = rng.normal(0.0, sigma, 2)
    return np.clip(a, -1.0, 1.0)


def _quat_eef(yaw: float) -> np.ndarray:
    """Tool pointing down (180 deg about x), then yaw about world z; x, y, z, w."""
    return np.array([math.cos(yaw / 2), math.sin(yaw / 2), 0.0, 0.0])


def _quat_z(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _values(topic: str, s: _State, *, success: bool = False, episode: int = 0,
            action: np.ndarray | None = None) -> np.ndarray:
    """The values a message of `topic` carries for state `s`, in FIELDS[topic] order."""
    if topic == "/joint_states":
        q = Q_REF + _IK @ (s.p - P_REF) + _IK_YAW * s.yaw
        qd = _IK @ s.v + _IK_YAW * s.yaw_rate
        return np.concatenate([q, [s.g, s.g], qd, [s.g_rate, s.g_rate]])
    if topic == "/eef_pose":
        return np.concatenate([s.p, _quat_eef(s.yaw)])
    if topic == "/vision/cube_pose":
        return np.concatenate([s.cube, _quat_z(s.cube_yaw)])
    if topic == "/tf":
        return np.concatenate([s.p - BASE_POS, _quat_eef(s.yaw)])
    if topic == "/cmd":
        assert action is not None
        return np.asarray(action, dtype=np.float64)
    if topic == "/success":
        return np.array([float(success)])
    if topic == "/episode":
        return np.array([float(episode)])
    if topic == "/task_state":
        return np.array([float(success), float(episode)])
    raise KeyError(topic)


# -- ground truth -----------------------------------------------------------------------------------


@dataclass
class Message:
    """One message as written: its stamp (None: no header), log time and values (FIELDS order)."""

    topic: str
    stamp_ns: int | None
    log_ns: int
    values: np.ndarray
    episode: int  # index into GroundTruth.episodes


@dataclass
class EpisodeTruth:
    """One episode: its ticks, what happened at each, and the messages that describe it."""

    index: int  # position in the recording (0, 1, ...)
    episode_id: int  # the value published on /episode
    bag: Path
    ticks_ns: np.ndarray  # control ticks k = 0..last: last = success tick K, or horizon H
    actions: np.ndarray  # (commands, 7): command k answers the state at tick k
    success: bool
    success_step: int | None  # K (the tick where /success is True), None for a failure
    states: list[_State] = field(repr=False, default_factory=list)  # the cell at each tick
    messages: dict[str, list[Message]] = field(repr=False, default_factory=dict)
    dropped: dict[str, list[int]] = field(default_factory=dict)  # topic -> stamps not published
    # (commands, n, 7): the n sub-commands sent for each action (command_rate_hz); None: one per tick
    commands: np.ndarray | None = field(repr=False, default=None)
    command_kind: str | tuple[str, ...] = "absolute"  # how `commands` make an action: absolute (mean), delta (sum), per axis

    @property
    def steps(self) -> int:
        """Commands (transitions) in the episode."""
        return len(self.actions)

    @property
    def last_observed_tick(self) -> int:
        """The last tick with observations: K - 1 for a success (the logger stopped), H otherwise."""
        return len(self.ticks_ns) - 2 if self.success else len(self.ticks_ns) - 1

    def truth(self, topic: str) -> np.ndarray:
        """(ticks, len(FIELDS[topic])): the exact value of the topic's fields at every tick (as if
        sampled exactly on the tick, whether or not a message was published there)."""
        actions = list(self.actions)
        rows = []
        for k, t in enumerate(self.ticks_ns.tolist()):
            s = _state_at(self.states, actions, self.ticks_ns, t)
            action = actions[k] if k < len(actions) else np.zeros(7)
            rows.append(_values(topic, s, success=self.success_step == k, episode=self.episode_id,
                                action=action))
        return np.array(rows)

    def zoh(self, topic: str, lag_ns: int = 0, time: str = "stamp") -> np.ndarray:
        """(ticks, len(FIELDS[topic])): for each tick t, the values of the latest message of `topic`
        with time <= t + lag_ns (`time`: 'stamp' = header stamp, 'log' = receive time; unstamped
        topics always use the log time), NaN where there is none yet. What a zero-order hold
        aligner with that rule must produce."""
        msgs = self.messages.get(topic, [])
        dim = len(FIELDS[topic])
        out = np.full((len(self.ticks_ns), dim), np.nan)
        if not msgs:
            return out
        times = np.array([m.log_ns if (time == "log" or m.stamp_ns is None) else m.stamp_ns for m in msgs])
        order = np.argsort(times, kind="stable")
        times = times[order]
        values = np.array([msgs[i].values for i in order])
        idx = np.searchsorted(times, self.ticks_ns + lag_ns, side="right") - 1
        ok = idx >= 0
        out[ok] = values[idx[ok]]
        return out

    def age_ns(self, topic: str, lag_ns: int = 0, time: str = "stamp") -> np.ndarray:
        """For each tick, tick - time of the message `zoh` picks (-1 where none)."""
        msgs = self.messages.get(topic, [])
        times = np.sort(np.array([m.log_ns if (time == "log" or m.stamp_ns is None) else m.stamp_ns
                                  for m in msgs], dtype=np.int64))
        idx = np.searchsorted(times, self.ticks_ns + lag_ns, side="right") - 1
        return np.where(idx >= 0, self.ticks_ns - times[np.maximum(idx, 0)], -1)


@dataclass
class GroundTruth:
    """What `write_robot_bag` wrote: the bags, the episodes, every message with its values."""

    bags: list[Path]
    episodes: list[EpisodeTruth]
    topics: dict[str, str]  # topic -> type, as written
    layout: str
    storage: str
    seed: int

    @property
    def successes(self) -> list[bool]:
        return [e.success for e in self.episodes]

    def messages(self, topic: str) -> list[Message]:
        """Every message written on `topic`, in episode order (tf_static not included)."""
        return [m for e in self.episodes for m in e.messages.get(topic, [])]

    def count(self, topic: str) -> int:
        if topic == "/tf_static":
            return len(self.bags) if "/tf_static" in self.topics else 0
        return len(self.messages(topic))

    def dropped(self, topic: str) -> list[int]:
        return [s for e in self.episodes for s in e.dropped.get(topic, [])]

    def column(self, topic: str, path: str) -> int:
        """The column of field `path` in truth()/zoh() arrays of `topic`."""
        return FIELDS[topic].index(path)


# -- simulation -----------------------------------------------------------------------------------


def _simulate(rng: np.random.Generator, succeed: bool, horizon: int, sigma: float,
              quantum: float | None = None) -> tuple[list[_State], list[np.ndarray], int | None]:
    """States at ticks 0..K (success) or 0..H, actions 0..K-1 or 0..H-1, the success tick.
    quantum: round every action to a multiple of it (exact sums of sub-commands); None: not."""
    s = _State(
        p=P_REF + rng.uniform(-0.02, 0.02, 3),
        yaw=0.0,
        g=G_OPEN,
        cube=np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), CUBE_Z0]),
        cube_yaw=float(rng.uniform(-0.5, 0.5)),
    )
    states, actions = [], []
    for k in range(horizon + 1):
        states.append(s)
        if s.cube[2] > SUCCESS_Z:
            return states, actions, k
        if k == horizon:
            break
        a = _policy(s, not succeed, rng, sigma)
        if quantum is not None:
            a = np.round(a / quantum) * quantum
        actions.append(a)
        s = _advance(s, a, DT)
        if not s.attached and _near(s) and s.g <= CUBE_HALF + 1e-4:
            s.attached = True
            s.offset = s.cube - s.p
            s.yaw_offset = s.cube_yaw - s.yaw
    return states, actions, None


def _state_at(states: list[_State], actions: list[np.ndarray], ticks: np.ndarray, t: int) -> _State:
    """The cell at any instant t (exact: piecewise motion under the held command)."""
    k = int(np.searchsorted(ticks, t, side="right") - 1)
    if k < 0:
        return _advance(states[0], None, 0.0)  # at rest before the episode starts
    action = actions[k] if k < len(actions) else None
    return _advance(states[k], action, (t - int(ticks[k])) / 1e9)


def _split_action(a: np.ndarray, n: int, kind: str | tuple[str, ...], rng: np.random.Generator) -> np.ndarray:
    """(n, 7) sub-commands whose mean (`absolute`) or sum (`delta`) is exactly `a` (per axis for a
    tuple of kinds), a multiple of QUANTUM: every value is one too, so the float64 sums in stamp
    order are exact."""
    kinds = [kind] * a.size if isinstance(kind, str) else list(kind)
    out = {}
    if "absolute" in kinds:  # pairs a + e, a - e (and a itself for odd n), within [-1, 1]
        subs = np.repeat(a[None, :], n, axis=0)
        room = 1.0 - np.abs(a)
        for j in range(0, n - 1, 2):
            e = np.floor(rng.uniform(0.0, 1.0, a.shape) * room / QUANTUM) * QUANTUM
            subs[j] += e
            subs[j + 1] -= e
        out["absolute"] = subs
    if "delta" in kinds:
        parts = np.round((a / n + rng.normal(0.0, 0.02, (n - 1, a.size))) / QUANTUM) * QUANTUM
        out["delta"] = np.vstack([parts, a - parts.sum(axis=0)])
    return np.stack([out[k][:, i] for i, k in enumerate(kinds)], axis=1)


def _jitter(rng: np.random.Generator, sigma: int) -> int:
    return int(round(float(np.clip(rng.normal(), -JITTER_CLIP, JITTER_CLIP)) * sigma))


def _delay(rng: np.random.Generator, topic: str) -> int:
    fixed, sigma = DELAY_NS[topic]
    return fixed + int(round(abs(float(rng.normal())) * sigma))


def _episode_messages(rng: np.random.Generator, ep: EpisodeTruth, states: list[_State],
                      actions: list[np.ndarray], tf: bool, task_state: bool, camera_phase_ns: int,
                      sensor_lead_ns: int = 0, crng: np.random.Generator | None = None) -> None:
    ticks = ep.ticks_ns
    last_obs = ep.last_observed_tick
    msgs: dict[str, list[Message]] = {t: [] for t in ["/episode", "/joint_states", "/eef_pose", "/cmd",
                                                       "/success", "/vision/cube_pose"]}
    if tf:
        msgs["/tf"] = []
    if task_state:
        msgs["/task_state"] = []
    i = ep.index
    msgs["/episode"].append(Message("/episode", None, int(ticks[0]) - EPISODE_LEAD_NS,
                                    np.array([float(ep.episode_id)]), i))
    lead = [int(ticks[0]) - j * PERIOD_NS for j in range(sensor_lead_ns // PERIOD_NS, 0, -1)]
    for k, t in [(-1, t) for t in lead] + list(enumerate(ticks.tolist())):
        if k < 0:  # the sensors run (and are logged) before the episode's first command
            for topic in ("/joint_states", "/eef_pose"):
                stamp = t + _jitter(rng, STAMP_JITTER_NS)
                s = _state_at(states, actions, ticks, stamp)
                msgs[topic].append(Message(topic, stamp, stamp + _delay(rng, topic), _values(topic, s), i))
                if tf and topic == "/joint_states":  # tf comes from the joint states, lead included
                    msgs["/tf"].append(Message("/tf", stamp, stamp + _delay(rng, "/tf"), _values("/tf", s), i))
            continue
        if k <= last_obs:
            for topic in ("/joint_states", "/eef_pose"):
                stamp = t + _jitter(rng, STAMP_JITTER_NS)
                s = _state_at(states, actions, ticks, stamp)
                msgs[topic].append(Message(topic, stamp, stamp + _delay(rng, topic), _values(topic, s), i))
                if tf and topic == "/joint_states":
                    msgs["/tf"].append(Message("/tf", stamp, stamp + _delay(rng, "/tf"), _values("/tf", s), i))
        if k < len(actions) and ep.commands is None:
            msgs["/cmd"].append(Message("/cmd", t, t + _delay(rng, "/cmd"), np.asarray(actions[k]), i))
        elif k < len(actions):  # n sub-commands; the first takes the 20 Hz command's draw, the rest crng's
            assert crng is not None
            n = ep.commands.shape[1]
            for j, sub in enumerate(ep.commands[k]):
                stamp = t + j * PERIOD_NS // n
                delay = _delay(rng if j == 0 else crng, "/cmd")
                msgs["/cmd"].append(Message("/cmd", stamp, stamp + delay, sub.copy(), i))
        log = t + _delay(rng, "/success")
        msgs["/success"].append(Message("/success", None, log, np.array([float(ep.success_step == k)]), i))
        if task_state:
            msgs["/task_state"].append(Message("/task_state", t, log, np.array(
                [float(ep.success_step == k), float(ep.episode_id)]), i))
    # The camera runs on its own clock; captures inside the recorded part of the episode.
    end = int(ticks[last_obs])
    start = int(ticks[0]) - sensor_lead_ns
    first = start + (camera_phase_ns - start) % VISION_PERIOD_NS
    for c in range(first, end + 1, VISION_PERIOD_NS):
        stamp = c + _jitter(rng, STAMP_JITTER_NS // 2)
        s = _state_at(states, actions, ticks, stamp)
        latency = VISION_LATENCY_NS + _jitter(rng, VISION_LATENCY_JITTER_NS)
        msgs["/vision/cube_pose"].append(Message("/vision/cube_pose", stamp, stamp + latency,
                                                 _values("/vision/cube_pose", s), i))
    ep.messages = msgs


# -- messages (plain dicts: mcap_ros2 encodes them; rosbags gets classes built from them) ----------


def _time(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(ns: int, frame: str) -> dict:
    return {"stamp": _time(ns), "frame_id": frame}


def _pose(v: np.ndarray) -> dict:
    return {"position": {"x": v[0], "y": v[1], "z": v[2]},
            "orientation": {"x": v[3], "y": v[4], "z": v[5], "w": v[6]}}


def _transform(stamp: int, parent: str, child: str, xyz: Sequence[float], quat: Sequence[float]) -> dict:
    return {"header": _header(stamp, parent), "child_frame_id": child,
            "transform": {"translation": {"x": xyz[0], "y": xyz[1], "z": xyz[2]},
                          "rotation": {"x": quat[0], "y": quat[1], "z": quat[2], "w": quat[3]}}}


def _message_dict(m: Message) -> dict:
    v = [float(x) for x in m.values]
    if m.topic == "/joint_states":
        return {"header": _header(m.stamp_ns, "panda_link0"), "name": JOINT_NAMES,
                "position": v[:9], "velocity": v[9:], "effort": []}
    if m.topic in ("/eef_pose", "/vision/cube_pose"):
        return {"header": _header(m.stamp_ns, "world"), "pose": _pose(v)}
    if m.topic == "/cmd":
        return {"header": _header(m.stamp_ns, ""), "name": COMMAND_NAMES, "position": v,
                "velocity": [], "effort": []}
    if m.topic == "/success":
        return {"data": bool(v[0] > 0.5)}
    if m.topic == "/episode":
        return {"data": int(v[0])}
    if m.topic == "/task_state":
        return {"header": _header(m.stamp_ns, ""), "name": TASK_STATE_NAMES, "position": v,
                "velocity": [], "effort": []}
    if m.topic == "/tf":
        return {"transforms": [_transform(m.stamp_ns, "panda_link0", "panda_hand", v[:3], v[3:])]}
    raise KeyError(m.topic)


def _tf_static(stamp: int) -> dict:
    return {"transforms": [
        _transform(stamp, "world", "panda_link0", BASE_POS, [0.0, 0.0, 0.0, 1.0]),
        _transform(stamp, "world", "camera_link", CAMERA_POS, [1.0, 0.0, 0.0, 0.0]),
    ]}


def _to_rosbags(msgtype: str, value: Any) -> Any:
    """A plain dict -> the rosbags message object of `msgtype` (for rosbags' serializer)."""
    from rosbags.interfaces import Nodetype

    cls = TS.types[msgtype]
    kwargs = {}
    for name, (nodetype, details) in TS.fielddefs[msgtype][1]:
        v = value[name]
        if nodetype == Nodetype.NAME:
            kwargs[name] = _to_rosbags(details, v)
        elif nodetype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (etype, edetails), _bound = details
            if etype == Nodetype.NAME:
                kwargs[name] = [_to_rosbags(edetails, x) for x in v]
            elif edetails[0] == "string":
                kwargs[name] = list(v)
            else:
                kwargs[name] = np.asarray(v, dtype=np.float64 if edetails[0] == "float64" else None)
        else:
            kwargs[name] = v
    return cls(**kwargs)


# -- writing ----------------------------------------------------------------------------------------


class _BagOut:
    """One output bag (mcap_ros2 bare file or rosbags rosbag2 directory) taking plain dicts."""

    def __init__(self, path: Path, storage: str, topics: dict[str, str]) -> None:
        self.path, self.storage, self.topics = path, storage, topics
        if storage == "mcap":
            from mcap_ros2.writer import Writer as McapWriter

            self._stream = path.open("wb")
            self._writer = McapWriter(self._stream, chunk_size=64 * 1024)
            self._schemas = {}
            for msgtype in sorted(set(topics.values())):
                text, _md5 = TS.generate_msgdef(msgtype, ros_version=2)
                self._schemas[msgtype] = self._writer.register_msgdef(msgtype, text)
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
            self._writer.write_message(topic, self._schemas[msgtype], msg, log_time=log_ns,
                                       publish_time=log_ns)
        else:
            self._writer.write(self._conns[topic], log_ns, TS.serialize_cdr(_to_rosbags(msgtype, msg), msgtype))

    def close(self) -> None:
        if self.storage == "mcap":
            self._writer.finish()
            self._stream.close()
        else:
            self._writer.close()


def write_robot_bag(
    path: str | Path,
    episodes: int = 4,
    seed: int = 0,
    layout: str = "single",
    *,
    storage: str = "mcap",
    horizon: int = 80,
    outcomes: Sequence[bool] | None = None,
    tf: bool = False,
    task_state: bool = False,
    noise: float = 0.05,
    reset_s: float = RESET_S,
    first_episode_id: int = 0,
    sensor_lead_s: float = 0.0,
    command_rate_hz: float | None = None,
    command_kind: str | Sequence[str] = "absolute",
) -> GroundTruth:
    """Write a real-cell-like recording (module docstring) and return its ground truth.

    path: the bag for `layout='single'` (a .mcap file for storage 'mcap', `.mcap` is appended if
    missing; a rosbag2 directory for 'sqlite3'), or the folder that receives one bag per episode
    (`episode_000.mcap` / `episode_000/`) for `layout='per_episode'`.
    outcomes: which episodes succeed (default: every third episode fails, starting with the third).
    sensor_lead_s: the sensors (joint states, eef pose, camera) are logged from this long before an
    episode's first tick, as a logger that starts recording before the first command does; 0: from
    the first tick on (then the first steps of an episode have no fresh camera frame yet).
    command_rate_hz: send each tick's action as command_rate_hz / 20 sub-commands (a multiple of
    20 Hz) whose mean (`command_kind='absolute'`) or sum (`'delta'`) is exactly the action (module
    docstring; a list of 7 kinds: per axis); None or 20: one command per tick.
    """
    if layout not in ("single", "per_episode"):
        raise ValueError(f"layout must be 'single' or 'per_episode', got {layout!r}")
    path = Path(path)
    outcomes = list(outcomes) if outcomes is not None else [i % 3 != 2 for i in range(episodes)]
    if len(outcomes) != episodes:
        raise ValueError(f"{len(outcomes)} outcomes for {episodes} episodes")
    kinds = [command_kind] if isinstance(command_kind, str) else list(command_kind)
    if not set(kinds) <= {"absolute", "delta"} or len(kinds) not in (1, len(COMMAND_NAMES)):
        raise ValueError(f"command_kind must be 'absolute', 'delta' or one of them per axis, got {command_kind!r}")
    command_kind = command_kind if isinstance(command_kind, str) else tuple(command_kind)
    n_sub = 1 if command_rate_hz is None else int(round(command_rate_hz / RATE_HZ))
    if command_rate_hz is not None and (n_sub < 1 or abs(n_sub * RATE_HZ - command_rate_hz) > 1e-9):
        raise ValueError(f"command_rate_hz must be a multiple of {RATE_HZ:g} Hz, got {command_rate_hz}")
    quantum = QUANTUM if n_sub > 1 else None
    crng = np.random.default_rng([seed, 100]) if n_sub > 1 else None  # the sub-commands' own draws
    rng = np.random.default_rng(seed)
    topics = dict(TOPICS, **(TF_TOPICS if tf else {}), **(TASK_STATE_TOPICS if task_state else {}))
    camera_phase = int(rng.integers(0, VISION_PERIOD_NS))

    # Simulate every episode and lay its ticks on the recording's clock.
    eps: list[EpisodeTruth] = []
    sims = []
    t = T0_NS + EPISODE_LEAD_NS
    for i in range(episodes):
        states, actions, k_success = _simulate(rng, outcomes[i], horizon, noise, quantum)
        ticks = t + PERIOD_NS * np.arange(len(states), dtype=np.int64)
        ep = EpisodeTruth(i, first_episode_id + i, path, ticks, np.array(actions).reshape(-1, 7),
                          k_success is not None, k_success, states, command_kind=command_kind)
        if crng is not None:
            ep.commands = np.array([_split_action(a, n_sub, command_kind, crng) for a in actions]
                                   ).reshape(-1, n_sub, 7)
        eps.append(ep)
        sims.append((states, actions))
        t = int(ticks[-1]) + int(round(reset_s * 1e9))
    for ep, (states, actions) in zip(eps, sims, strict=True):
        _episode_messages(rng, ep, states, actions, tf, task_state, camera_phase, round(sensor_lead_s * 1e9),
                          crng)

    # 3% of all captures dropped (exactly), chosen at random over the whole recording.
    captured = [(e.index, j) for e in eps for j in range(len(e.messages["/vision/cube_pose"]))]
    n_drop = int(round(VISION_DROP * len(captured)))
    drop = {captured[j] for j in rng.choice(len(captured), size=n_drop, replace=False).tolist()}
    for e in eps:
        kept, lost = [], []
        for j, m in enumerate(e.messages["/vision/cube_pose"]):
            (lost if (e.index, j) in drop else kept).append(m)
        e.messages["/vision/cube_pose"] = kept
        e.dropped["/vision/cube_pose"] = [m.stamp_ns for m in lost]

    # Write.
    if layout == "single":
        if storage == "mcap" and path.suffix != ".mcap":
            path = path.with_name(path.name + ".mcap")
        path.parent.mkdir(parents=True, exist_ok=True)
        groups = [(path, eps)]
    else:
        path.mkdir(parents=True, exist_ok=True)
        groups = [(path / (f"episode_{e.index:03d}" + (".mcap" if storage == "mcap" else "")), [e]) for e in eps]
    for bag_path, members in groups:
        out = _BagOut(bag_path, storage, topics)
        records: list[tuple[int, int, str, dict]] = []
        if tf:
            first_log = min(m.log_ns for e in members for ms in e.messages.values() for m in ms)
            records.append((first_log - 1, 0, "/tf_static", _tf_static(first_log - 1)))
        for e in members:
            e.bag = bag_path
            for ms in e.messages.values():
                records.extend((m.log_ns, n, m.topic, _message_dict(m)) for n, m in enumerate(ms))
        records.sort(key=lambda r: (r[0], r[2], r[1]))
        try:
            for log_ns, _n, topic, msg in records:
                out.write(topic, log_ns, msg)
        finally:
            out.close()
    return GroundTruth([g for g, _ in groups], eps, topics, layout, storage, seed)
