"""Tiny bags for converter tests: a 3-feature task spec and a lock-step recording of it.

The recording follows the sim's timing contract (docs/task_spec.md): at each step stamp t_k every
state topic and /task_state are published, the command answering them is stamped t_k (here with a
+4 ms jitter, /js with a -10 ms sensor lag), sim time skips one period at each reset. Values are
simple functions of (episode, k) so expected datasets can be written down by hand.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_000_000_000  # sim time of the first state (ns)
PERIOD = 100_000_000  # 10 Hz
CMD_JITTER = 4_000_000
JS_LAG = -10_000_000

TINY_SPEC = """\
schema_version: 1
name: tiny
env: {suite: none, name: Tiny}
control_rate_hz: 10.0
horizon: 50
success_ends_episode: true
alignment: {stamp: header, tolerance_s: 0.03, step_source: command}
observation:
  - {name: pos, topic: /eef, type: geometry_msgs/msg/PoseStamped, fields: [pose.position.x, pose.position.y]}
  - {name: grip, topic: /js, type: sensor_msgs/msg/JointState, fields: ["position[1]"], names: [finger]}
  - {name: quat_w, topic: /eef, type: geometry_msgs/msg/PoseStamped, fields: [pose.orientation.w]}
command:
  topic: /cmd
  type: sensor_msgs/msg/JointState
  fields: ["position[0]", "position[1]"]
  names: [dx, dy]
  low: -1.0
  high: 1.0
reward: {source: topic, topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[0]", name: reward}
success: {topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[1]", name: success}
episode: {topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[2]", name: episode}
"""

TYPES = {
    "/eef": "geometry_msgs/msg/PoseStamped",
    "/js": "sensor_msgs/msg/JointState",
    "/cmd": "sensor_msgs/msg/JointState",
    "/task_state": "sensor_msgs/msg/JointState",
}


def write_spec(directory: Path, text: str = TINY_SPEC) -> Path:
    path = directory / "tiny.yaml"
    path.write_text(text)
    return path


# -- values (what the expected datasets are computed from) -------------------------------------


def obs_value(episode: int, k: int) -> np.ndarray:
    """[pos.x, pos.y, grip, quat_w] of state k in `episode` (spec order)."""
    return np.array([100.0 * episode + k, 0.5 * k, -0.25 * k, 1.0 + 0.125 * k])


def action_value(episode: int, k: int) -> np.ndarray:
    return np.array([0.1 * k - 0.5 * episode, -0.05 * k])


def reward_value(k: int, success: bool) -> float:
    return 1.0 if success else 0.125 * k


# -- messages ----------------------------------------------------------------------------------


def _time(ns: int):
    return TS.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns: int):
    return TS.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id="world")


def pose(ns: int, x: float, y: float, w: float):
    t = TS.types
    return t["geometry_msgs/msg/PoseStamped"](
        header=_header(ns),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=w),
        ),
    )


def joint_state(ns: int, names: list[str], position: Iterable[float]):
    pos = np.asarray(list(position), dtype=np.float64)
    return TS.types["sensor_msgs/msg/JointState"](
        header=_header(ns), name=list(names), position=pos,
        velocity=np.zeros(0), effort=np.zeros(0),
    )


@dataclass(order=True)
class Record:
    log: int
    topic: str = field(compare=False)
    msg: object = field(compare=False)


@dataclass
class Episode:
    states: int  # states published (k = 0 .. states-1)
    commands: int  # commands (k = 0 .. commands-1)
    success_at: int | None = None  # state index where success = 1
    drop: set[tuple[str, int]] = field(default_factory=set)  # (topic, k) not published
    nan_at: set[int] = field(default_factory=set)  # states whose pos.x is NaN


def recording(episodes: list[Episode]) -> list[Record]:
    """Records in log-time order, following the timing contract."""
    records: list[Record] = []
    t = T0
    for e_index, ep in enumerate(episodes):
        for k in range(ep.states):
            stamp = t + k * PERIOD
            log = stamp + 1_000_000
            o = obs_value(e_index, k)
            if k in ep.nan_at:
                o[0] = math.nan
            success = ep.success_at == k
            if ("/eef", k) not in ep.drop:
                records.append(Record(log, "/eef", pose(stamp, o[0], o[1], o[3])))
            if ("/js", k) not in ep.drop:
                records.append(Record(log + 1, "/js", joint_state(stamp + JS_LAG, ["arm", "finger"], [0.0, o[2]])))
            if ("/task_state", k) not in ep.drop:
                values = [reward_value(k, success) if k else 0.0, float(success), float(e_index)]
                records.append(Record(log + 2, "/task_state", joint_state(stamp, ["reward", "success", "episode"], values)))
            if k < ep.commands and ("/cmd", k) not in ep.drop:
                records.append(Record(log + 5_000_000, "/cmd",
                                      joint_state(stamp + CMD_JITTER, ["dx", "dy"], action_value(e_index, k))))
        t += (ep.states + 1) * PERIOD  # reset: one more period
    return sorted(records)


def standard_recording() -> list[Record]:
    """The hand-checked bag: jitter, a dropped /eef message, two episodes (one success)."""
    return recording([
        Episode(states=5, commands=4, success_at=4),
        Episode(states=5, commands=4, drop={("/eef", 2)}),
    ])


def expected_standard() -> dict[str, np.ndarray]:
    """The dataset `standard_recording` must convert to, written out by hand."""
    rows = [  # (episode, k, terminal, timeout)
        (0, 0, False, False), (0, 1, False, False), (0, 2, False, False), (0, 3, True, False),
        # episode 1: /eef at k=2 is missing, so transitions 1 (next obs stale) and 2 (obs stale) drop
        (1, 0, False, False), (1, 3, False, True),
    ]
    return {
        "observations": np.array([obs_value(e, k) for e, k, _, _ in rows], dtype=np.float32),
        "actions": np.array([action_value(e, k) for e, k, _, _ in rows], dtype=np.float32),
        "rewards": np.array([reward_value(k + 1, e == 0 and k + 1 == 4) for e, k, _, _ in rows], dtype=np.float32),
        "next_observations": np.array([obs_value(e, k + 1) for e, k, _, _ in rows], dtype=np.float32),
        "terminals": np.array([r[2] for r in rows]),
        "timeouts": np.array([r[3] for r in rows]),
        "episode_ids": np.array([0, 0, 0, 0, 1, 1]),
    }


# -- writers -----------------------------------------------------------------------------------


def write_rosbags(path: Path, records: list[Record], storage: str = "mcap",
                  types: dict[str, str] | None = None) -> Path:
    """A rosbag2 directory written by rosbags (storage 'mcap' or 'sqlite3')."""
    types = types or TYPES
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=TS) for topic, msgtype in types.items()}
        for rec in records:
            writer.write(conns[rec.topic], rec.log, TS.serialize_cdr(rec.msg, types[rec.topic]))
    return path


def _plain(value: object) -> object:
    """rosbags message -> dicts and lists (mcap_ros2's encoder takes no numpy arrays)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__ if k != "__msgtype__"}
    return value


def write_mcap_ros2(path: Path, records: list[Record], chunk_size: int = 1 << 20,
                    types: dict[str, str] | None = None) -> Path:
    """A bare .mcap written by the independent mcap_ros2 writer (no metadata.yaml)."""
    from mcap_ros2.writer import Writer as McapWriter

    types = types or TYPES
    with path.open("wb") as stream:
        writer = McapWriter(stream, chunk_size=chunk_size)
        schemas = {}
        for msgtype in sorted(set(types.values())):
            text, _ = TS.generate_msgdef(msgtype, ros_version=2)
            schemas[msgtype] = writer.register_msgdef(msgtype, text)
        for rec in records:
            writer.write_message(rec.topic, schemas[types[rec.topic]], _plain(rec.msg), log_time=rec.log, publish_time=rec.log)
        writer.finish()
    return path
