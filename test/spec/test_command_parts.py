"""Commands over several topics (`command:` as a list of parts): the spec, the codec for every command
type a real cell uses, and the converter pairing the parts per step against a bag's known truth."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest
import yaml

from fdq_ros.convert.align import AlignConfig, PartStream, Step, StepAligner
from fdq_ros.convert.converter import convert_bags
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import TaskSpecError, load_task_spec, parse_task_spec

SPLIT = yaml.safe_load(bb.TINY_SPEC)
SPLIT["command"] = [
    {"name": "arm", "topic": "/cmd", "type": "sensor_msgs/msg/JointState", "fields": ["position[0]"],
     "names": ["dx"], "low": -1.0, "high": 1.0},
    {"name": "gripper", "topic": "/grip", "type": "std_msgs/msg/Float64", "fields": ["data"],
     "low": -1.0, "high": 1.0, "safe_command": 0.5},
]


def split_spec(**changes):
    data = copy.deepcopy(SPLIT)
    for key, value in changes.items():
        data[key] = value
    return parse_task_spec(data, "split (test)")


# -- the spec ------------------------------------------------------------------------------------------


def test_a_one_part_list_is_the_one_topic_spec_with_its_fingerprint():
    one = yaml.safe_load(bb.TINY_SPEC)
    listed = copy.deepcopy(one)
    listed["command"] = [dict(one["command"], name="arm")]
    a, b = parse_task_spec(one), parse_task_spec(listed)
    assert a.fingerprint() == b.fingerprint()
    assert a.action_names == b.action_names == ["dx", "dy"]


def test_the_action_is_the_parts_in_order_with_their_bounds_and_axis_names():
    spec = split_spec()
    cmd = spec.command
    assert [p.name for p in cmd.parts] == ["arm", "gripper"] and cmd.dim == spec.act_dim == 2
    assert [p.slice for p in cmd.parts] == [slice(0, 1), slice(1, 2)]
    assert spec.action_names == ["dx", "gripper"]  # names, else the part's name for a bare `data`
    np.testing.assert_array_equal(cmd.safe_command, [0.0, 0.5])
    assert spec.topics()["/grip"] == "std_msgs/msg/Float64"
    assert spec.timing("/grip").stamp == "log"  # unstamped: placed at its receive time
    assert cmd.topic == "/cmd" and cmd.step.name == "arm"
    assert split_spec().fingerprint() == spec.fingerprint() != load_task_spec("lift").fingerprint()
    swapped = copy.deepcopy(SPLIT)
    swapped["command"].reverse()
    assert parse_task_spec(swapped).fingerprint() != spec.fingerprint()  # the order is the action's


@pytest.mark.parametrize("fields, axes", [
    (["twist.linear.x", "twist.angular.z"], ["linear_x", "angular_z"]),
])
def test_axis_names_come_from_the_field_paths(fields, axes):
    data = copy.deepcopy(SPLIT)
    data["command"][0] = {"name": "arm", "topic": "/servo", "type": "geometry_msgs/msg/TwistStamped",
                          "fields": fields, "low": -1.0, "high": 1.0}
    assert parse_task_spec(data).action_names == [*axes, "gripper"]


@pytest.mark.parametrize("change, message", [
    (lambda c: c[0].update(type="geometry_msgs/msg/TwistStamped", fields=["twist.linear.x"]),
     "command[0] (arm).names: geometry_msgs/msg/TwistStamped has no name array"),
    (lambda c: c[1].update(names=["g"]), "command[1] (gripper).names: std_msgs/msg/Float64 has no name array"),
    (lambda c: c[1].update(topic="/cmd"), "command[1] (gripper).type: topic /cmd is given type std_msgs/msg/Float64"),
    (lambda c: c[1].update(topic="/cmd", type="sensor_msgs/msg/JointState", fields=["position[1]"]),
     "command[1] (gripper).topic: /cmd is already command[0]'s"),
    (lambda c: c[1].update(topic="/eef"), "command[1] (gripper).topic: /eef is also an observation topic"),
    (lambda c: c[1].update(name="arm"), "command[1].name: 'arm' repeats"),
    (lambda c: c[1].update(fields=["value"]), "command[1] (gripper).fields[0]: std_msgs/msg/Float64 has no field"),
    (lambda c: c[1].update(aggregate="mean"), "command[1] (gripper).aggregate: mean needs alignment.step_source"),
    (lambda c: c[1].pop("name"), "command[1].name: missing"),
    (lambda c: c.clear(), "command: is an empty list"),
])
def test_bad_parts_are_refused_in_one_line_naming_the_part(change, message):
    data = copy.deepcopy(SPLIT)
    change(data["command"])
    with pytest.raises(TaskSpecError) as err:
        parse_task_spec(data, "split (test)")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_step_part_names_a_part():
    data = copy.deepcopy(SPLIT)
    data["alignment"]["step_part"] = "gripper"
    assert parse_task_spec(data).command.step.topic == "/grip"
    data["alignment"]["step_part"] = "wrist"
    with pytest.raises(TaskSpecError, match=r"alignment.step_part: 'wrist' is no command part -> use one of"):
        parse_task_spec(data)


# -- the codec: every command type a cell uses ---------------------------------------------------------

PARTS = {
    "geometry_msgs/msg/Twist": ["linear.x", "linear.y", "angular.z"],
    "geometry_msgs/msg/TwistStamped": ["twist.linear.x", "twist.linear.y", "twist.angular.z"],
    "std_msgs/msg/Float64": ["data"],
    "std_msgs/msg/Float64MultiArray": ["data[0]", "data[1]", "data[2]"],
    "sensor_msgs/msg/JointState": ["position[0]", "position[1]", "position[2]"],
    "trajectory_msgs/msg/JointTrajectory": ["points[0].positions[0]", "points[0].positions[1]",
                                            "points[0].positions[2]"],
}


@pytest.mark.parametrize("msgtype", list(PARTS))
def test_each_command_type_is_built_and_read_back_exactly(msgtype):
    from rosbags.typesys import Stores, get_typestore

    fields = PARTS[msgtype]
    part = {"name": "part", "topic": "/part", "type": msgtype, "fields": fields, "low": -2.0, "high": 2.0}
    if msgtype.endswith(("JointState", "JointTrajectory")):
        part["names"] = [f"j{i}" for i in range(len(fields))]
    data = copy.deepcopy(SPLIT)
    data["command"] = [data["command"][0], part]
    spec = parse_task_spec(data)
    action = np.array([0.25, *np.linspace(-1.5, 1.5, len(fields))])
    messages = dict((p.topic, m) for p, m in cv.command_messages(spec, action, 1_234_000_000))
    msg = messages["/part"]
    reader = cv.CommandReader(spec.command.parts[1])
    np.testing.assert_array_equal(reader(msg), action[1:])
    assert repr(cv.CommandBuilder(spec.command.parts[1], period_s=spec.dt)(action[1:], 1_234_000_000)) == repr(msg)
    if hasattr(msg, "header"):
        assert cv.header_stamp_ns(msg) == 1_234_000_000
    if msgtype.endswith("JointTrajectory"):
        assert list(msg.joint_names) == ["j0", "j1", "j2"]
        assert msg.points[0].time_from_start.nanosec == 100_000_000  # due one control period ahead (10 Hz)
    from rclpy.serialization import serialize_message

    store = get_typestore(Stores.ROS2_JAZZY)  # the message's CDR read back by rosbags, as the converter reads
    msgdef = store.get_msgdef(msgtype)  # (rclpy's buffer may carry trailing bytes: decode the message only)
    back, _end = msgdef.deserialize_cdr_le(bytes(serialize_message(msg))[4:], 0, msgdef.cls, store)
    np.testing.assert_array_equal(reader(back), action[1:])


def test_a_part_with_wrong_names_or_length_is_refused():
    spec = split_spec()
    msg = cv.make_command(spec.command.parts[0], [0.5], 7)
    msg.name = ["dy"]
    with pytest.raises(cv.InvalidCommand, match="axis names"):
        cv.CommandReader(spec.command.parts[0])(msg)
    with pytest.raises(ValueError, match="2 parts"):
        cv.make_command(spec, [0.1, 0.2], 7)  # a multi-part command is built part by part


# -- pairing -----------------------------------------------------------------------------------------------


def _aligner(**kw) -> StepAligner:
    base = dict(topics=["obs"], scalar_names=["x"], obs_order=None, period_ns=100, tolerance_ns=30,
                reward_topic=False, settle_ns=10_000,
                other_parts=[PartStream("/grip", 1, max_age_ns=30)], step_position=0)
    base.update(kw)
    return StepAligner(AlignConfig(**base))


def _feed(al: StepAligner, ticks: int, grip_lag: int, skip: set[int] = frozenset()) -> list[Step]:
    for k in range(ticks):
        t = 1000 + 100 * k
        al.add_feature(0, t, t, (float(k),))
        al.success.add(t, t, 0.0)
        al.add_episode(t, t, 0.0)
        al.add_command(t + 2, t + 2, (k / 10,))
        if k not in skip:
            al.add_part(0, t + grip_lag, t + grip_lag, (-k / 10,))
        al.advance(t + grip_lag)
    al.finish()
    return [e for e in al.events if isinstance(e, Step)]


def test_a_part_published_after_the_step_part_pairs_with_its_step():
    steps = _feed(_aligner(), 6, grip_lag=12)
    assert [s.action for s in steps] == [(k / 10, -k / 10) for k in range(6)]


def test_a_missing_part_makes_the_step_unusable_never_an_older_value():
    steps = _feed(_aligner(), 6, grip_lag=12, skip={3})
    assert [s.action_problem for s in steps] == [None, None, None, "stale:/grip", None, None]
    steps = _feed(_aligner(step_position=1), 3, grip_lag=12)  # the step part second in the action
    assert [s.action for s in steps] == [(-k / 10, k / 10) for k in range(3)]


# -- the converter on a bag --------------------------------------------------------------------------------


def _split_records(drop: int | None = None) -> list[bb.Record]:
    """The standard recording with its 2-D command split: dx on /cmd (stamped), dy on /grip, an
    unstamped Float64 logged 2 ms after the arm command (as a gripper driver's topic)."""
    out = []
    for k, rec in enumerate(r for r in bb.standard_recording()):
        if rec.topic != "/cmd":
            out.append(rec)
            continue
        dx, dy = rec.msg.position
        stamp = rec.msg.header.stamp.sec * 10**9 + rec.msg.header.stamp.nanosec
        out.append(bb.Record(rec.log, "/cmd", bb.joint_state(stamp, ["dx"], [dx])))
        if k != drop:
            out.append(bb.Record(rec.log + 2_000_000, "/grip", bb.TS.types["std_msgs/msg/Float64"](data=float(dy))))
    return sorted(out)


def _write(path: Path, records: list[bb.Record], storage: str = "mcap") -> Path:
    return bb.write_rosbags(path, records, storage, types=dict(bb.TYPES, **{"/grip": "std_msgs/msg/Float64"}))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_converter_pairs_an_unstamped_gripper_with_the_arm_exactly(tmp_path: Path, storage: str):
    bag = _write(tmp_path / "split", _split_records(), storage)
    out = tmp_path / "split.hdf5"
    report = convert_bags([bag], split_spec(), out)
    expected = bb.expected_standard()
    with h5py.File(out) as f:
        np.testing.assert_array_equal(f["actions"][()], expected["actions"])
        np.testing.assert_array_equal(f["observations"][()], expected["observations"])
        assert json.loads(f.attrs["action_names"]) == ["dx", "gripper"]
    assert report.dropped == {"next_stale:/eef": 1, "stale:/eef": 1}  # as the one-topic recording


def test_a_step_whose_gripper_message_is_lost_is_dropped_and_named(tmp_path: Path):
    records = _split_records()
    lost = next(k for k, r in enumerate(records) if r.topic == "/grip")
    del records[lost]
    bag = _write(tmp_path / "lost", records)
    report = convert_bags([bag], split_spec(), tmp_path / "lost.hdf5")
    assert report.dropped.get("missing:/grip") == 1
