"""Joint values picked by name (not position) and frame ids on stamped features and command parts.

Why: a real arm cell's /joint_states comes from a merged joint_state_broadcaster (arm + gripper, in
its own order), MoveIt Servo rejects a TwistStamped with an empty frame_id, and a pose in a camera
frame is no pose in world. The codec is shared by the converter and the policy node, so these are
checked here on rclpy and rosbags messages alike.
"""

from __future__ import annotations

import copy
from pathlib import Path

import bag_builder as bb
import numpy as np
import pytest
import yaml
from test_task_spec import _state_messages, _to_rosbags

from fdq_ros.spec import codec as cv
from fdq_ros.spec.extractor import TopicExtractor, command_group, topic_reader
from fdq_ros.spec.names import NameLookup
from fdq_ros.spec.observation import ObservationReader
from fdq_ros.spec.task_spec import TaskSpecError, load_task_spec, parse_task_spec

REPO = Path(__file__).resolve().parents[2]
ARM = [f"robot0_joint{i}" for i in range(1, 8)]
FINGERS = ["gripper0_right_finger_joint1", "gripper0_right_finger_joint2"]
JS = "/fdq/joint_states"


def _raw(name: str = "lift") -> dict:
    return yaml.safe_load((REPO / "config" / f"{name}.yaml").read_text())


def _merged(stamp: int, order: list[str]) -> object:
    """A merged broadcaster's JointState: the lift joints (value = 0.1 * spec index) plus extra joints."""
    spec_order = ARM + FINGERS
    value = {n: (spec_order.index(n) / 10 if n in spec_order else 99.0) for n in order}
    return cv.make_joint_state(stamp, order, [value[n] for n in order], [0.0] * len(order))


@pytest.mark.parametrize("kind", ["rclpy", "rosbags"])
def test_joint_state_feature_reads_by_name_in_any_order_with_extra_joints(kind: str) -> None:
    spec = load_task_spec("lift")
    msgs = _state_messages(5)
    expected = ObservationReader(spec).assemble(msgs)
    order = ["base_yaw", *FINGERS[::-1], "tool_changer", *ARM[::-1]]
    msgs[JS] = _merged(5, order)
    if kind == "rosbags":
        msgs = {t: _to_rosbags(m, spec.observation_topics[t]) for t, m in msgs.items()}
    np.testing.assert_array_equal(ObservationReader(spec).assemble(msgs), expected)
    # the reference extractor (the converter's error path, generic layouts) agrees
    layout = spec.observation_layout[JS]
    (fields, names), = layout.groups
    assert cv.FieldExtractor(fields, names, what=JS)(msgs[JS]).tolist() == [0.7, 0.8]


def test_a_missing_joint_makes_the_message_unusable_and_is_named() -> None:
    spec = load_task_spec("lift")
    read = topic_reader(spec, JS, what=JS)
    msg = _merged(5, [*ARM, FINGERS[1], "other"])
    with pytest.raises(cv.MessageFieldError, match=f"{JS}: joint 'gripper0_right_finger_joint1' missing"):
        read(msg)
    with pytest.raises(cv.MessageFieldError, match="joint 'gripper0_right_finger_joint1' missing"):
        cv.FieldExtractor(["position[7]"], [FINGERS[0]], what=JS)(msg)


def test_each_distinct_name_list_is_resolved_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """The converter's hot path: a dict lookup per message, the name list resolved once."""
    calls = []
    original = NameLookup.resolve

    def counting(self: NameLookup, got: tuple[str, ...]) -> tuple[int, ...]:
        calls.append(got)
        return original(self, got)

    monkeypatch.setattr(NameLookup, "resolve", counting)
    spec = load_task_spec("lift")
    read = topic_reader(spec, JS, what=JS)
    a, b = _merged(1, [*FINGERS, *ARM]), _merged(2, ["x", *ARM, *FINGERS])
    for _ in range(50):
        assert read(a) == (0.7, 0.8) and read(b) == (0.7, 0.8)
    in_order = _merged(3, [*ARM, *FINGERS])
    assert read(in_order) == (0.7, 0.8)
    assert len(calls) == 2  # one per distinct out-of-order list; the spec's order is never resolved


def test_messages_in_the_spec_order_read_as_before() -> None:
    """Bit for bit: a message in the spec's order reads msg.position[i] at the spec's index."""
    spec = load_task_spec("lift")
    msg = _state_messages(5)[JS]
    msg.position = [float(np.nextafter(0.1 * i, 1.0)) for i in range(9)]
    assert topic_reader(spec, JS, what=JS)(msg) == (msg.position[7], msg.position[8])


def test_named_signals_and_two_arrays_of_one_topic_read_by_name() -> None:
    spec = load_task_spec("lift")
    state = cv.make_signals_message(spec, spec.success.topic, {
        "reward": 1.0, "success": 1.0, "episode": 4.0,
        **{k: float(i) for i, k in enumerate(spec.signals)}}, 5)
    state.name, state.position = list(reversed(state.name)), list(reversed(state.position))
    assert cv.extract_signal(state, spec.episode) == 4.0
    # position and velocity of the same joints (a generic layout: the reference extractor)
    ex = cv.FieldExtractor(["position[7]", "velocity[8]"], FINGERS, what=JS)
    msg = cv.make_joint_state(1, ["x", *FINGERS[::-1]], [9.0, 2.0, 1.0], [9.0, 20.0, 10.0])
    assert ex(msg).tolist() == [1.0, 20.0]


def _cmd_spec() -> object:
    return load_task_spec("lift")


@pytest.mark.parametrize("kind", ["rclpy", "rosbags"])
def test_named_command_reads_by_name(kind: str) -> None:
    spec = _cmd_spec()
    axes = list(spec.command.names)
    action = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 1.0])
    reader = cv.CommandReader(spec)
    order = ["extra", *axes[::-1]]
    values = [0.0, *action[::-1]]
    msgs = [cv.make_joint_state(1, order, values), cv.make_command(spec, action, 1),
            cv.make_joint_state(1, [], action),  # bare arrays: the spec's order
            cv.make_joint_state(1, [*axes, "extra"], [*action, 7.0])]  # the spec's order, one joint more
    for msg in msgs:
        m = _to_rosbags(msg, "sensor_msgs/msg/JointState") if kind == "rosbags" else msg
        np.testing.assert_array_equal(reader(m), action)
    missing = cv.make_joint_state(1, [*axes[:-1], "grip"], action)
    with pytest.raises(cv.InvalidCommand, match="joint 'gripper' missing"):
        reader(missing)
    short = cv.make_joint_state(1, order, values[:-1])
    with pytest.raises(cv.InvalidCommand, match="position has 7 values for 8 names"):
        reader(short)
    with pytest.raises(cv.InvalidCommand, match="has 1 values, expected 7"):  # too short: as before
        reader(cv.make_joint_state(1, ["dx"], [0.1]))
    with pytest.raises(cv.InvalidCommand, match="has 8 values, expected 7"):  # bare arrays: as before
        reader(cv.make_joint_state(1, [], [*action, 0.0]))


# -- frames ------------------------------------------------------------------------------------


def _framed(frame: str = "world") -> dict:
    raw = _raw()
    for f in raw["observation"]:
        if f["topic"] == "/fdq/eef_pose":
            f["frame_id"] = frame
    return raw


def test_frame_id_keys_are_checked_on_load_and_keep_old_fingerprints() -> None:
    # the shipped specs' fingerprints, computed before frame_id existed: unchanged
    assert load_task_spec("lift").fingerprint() == "777001c0bceea2e9af770e56c8d29ed747f09e404a504093f81b703e0ac9fe2d"
    assert load_task_spec("can").fingerprint() == "7dcc983359abe7b905517cbb707f4822c6a304997d56c31a5c0989551c197f24"
    framed = parse_task_spec(_framed())
    assert framed.observation_layout["/fdq/eef_pose"].frame_id == "world"
    assert framed.fingerprint() != load_task_spec("lift").fingerprint()
    assert parse_task_spec(_framed()).fingerprint() == framed.fingerprint()
    bad = _framed()
    bad["observation"][0]["frame_id"] = "/world"
    with pytest.raises(TaskSpecError, match=r"frame_id: bad frame id '/world'"):
        parse_task_spec(bad)
    clash = _framed()
    clash["observation"][1]["frame_id"] = "camera"
    with pytest.raises(TaskSpecError, match="another feature of /fdq/eef_pose says 'world'"):
        parse_task_spec(clash)
    unstamped = _raw()
    unstamped["command"] = {**unstamped["command"], "type": "std_msgs/msg/Float64MultiArray",
                            "fields": [f"data[{i}]" for i in range(7)], "frame_id": "base_link"}
    unstamped["command"].pop("names")
    with pytest.raises(TaskSpecError, match="Float64MultiArray has no header, so no frame_id"):
        parse_task_spec(unstamped)
    part = _raw()
    part["command"]["frame_id"] = "base_link"
    with_frame = parse_task_spec(part)
    assert with_frame.command.single.frame_id == "base_link"
    assert with_frame.fingerprint() != load_task_spec("lift").fingerprint()


@pytest.mark.parametrize("kind", ["rclpy", "rosbags"])
def test_a_feature_with_frame_id_rejects_messages_in_another_frame(kind: str) -> None:
    spec = parse_task_spec(_framed("world"))
    topic = "/fdq/eef_pose"
    read = topic_reader(spec, topic, what=topic)
    ok = cv.make_pose_stamped(1, "world", [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0])
    wrong = cv.make_pose_stamped(1, "camera_color_optical_frame", [0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0])
    if kind == "rosbags":
        ok, wrong = (_to_rosbags(m, "geometry_msgs/msg/PoseStamped") for m in (ok, wrong))
    assert read(ok)[:3] == (0.1, 0.2, 0.3)
    with pytest.raises(cv.MessageFieldError, match="/fdq/eef_pose: header.frame_id is "
                       "'camera_color_optical_frame', the task spec expects 'world'"):
        read(wrong)
    # without the key the frame is not looked at (as before)
    assert topic_reader(load_task_spec("lift"), topic, what=topic)(wrong)[:3] == (0.1, 0.2, 0.3)


def _servo_spec(frame: str | None) -> object:
    raw = _raw()
    arm = {"name": "arm", "topic": "/servo_node/delta_twist_cmds", "type": "geometry_msgs/msg/TwistStamped",
           "fields": ["twist.linear.x", "twist.linear.y", "twist.linear.z",
                      "twist.angular.x", "twist.angular.y", "twist.angular.z"], "low": -1.0, "high": 1.0}
    if frame is not None:
        arm["frame_id"] = frame
    grip = {"name": "gripper", "topic": "/gripper/command", "type": "sensor_msgs/msg/JointState",
            "fields": ["position[0]"], "names": ["gripper"], "low": -1.0, "high": 1.0, "frame_id": "gripper_link"}
    raw["command"] = [arm, grip]
    return parse_task_spec(copy.deepcopy(raw))


def test_command_parts_are_built_in_their_frame() -> None:
    spec = _servo_spec("base_link")
    action = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -1.0])
    msgs = cv.command_messages(spec, action, 1_000)
    assert [m.header.frame_id for _p, m in msgs] == ["base_link", "gripper_link"]
    for part in spec.command.parts:
        for reuse in (False, True):
            built = cv.CommandBuilder(part, reuse=reuse, period_s=spec.dt)(action[part.slice], 2_000)
            assert built.header.frame_id == part.frame_id
            assert cv.header_stamp_ns(built) == 2_000
    np.testing.assert_array_equal(cv.CommandReader(spec.command.parts[0])(msgs[0][1]), action[:6])
    # without frame_id: the empty frame, as before
    assert cv.command_messages(_servo_spec(None), action, 1)[0][1].header.frame_id == ""


def test_a_joint_trajectory_command_reads_by_joint_names() -> None:
    raw = yaml.safe_load(bb.TINY_SPEC)
    raw["command"] = {"topic": "/traj", "type": "trajectory_msgs/msg/JointTrajectory",
                      "fields": ["points[0].positions[0]", "points[0].positions[1]"], "names": ["j0", "j1"],
                      "low": -1.0, "high": 1.0}
    spec = parse_task_spec(raw)
    msg = cv.make_command(spec, [0.25, -0.5], 1, spec.dt)
    msg.joint_names = ["j9", "j1", "j0"]
    msg.points[0].positions = [0.0, -0.5, 0.25]
    np.testing.assert_array_equal(cv.CommandReader(spec)(msg), [0.25, -0.5])
    msg.joint_names = ["j9", "j1", "jx"]
    with pytest.raises(cv.InvalidCommand, match="joint 'j0' missing"):
        cv.CommandReader(spec)(msg)


def test_command_group_reads_a_command_topic_by_name_like_the_command_reader() -> None:
    """The converter's per-topic reader of a command part (extractor.command_group)."""
    spec = load_task_spec("lift")
    part = spec.command.single
    read = TopicExtractor([command_group(part)], what=part.topic)
    action = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 1.0]
    axes = list(part.names)
    assert read(cv.make_command(spec, action, 1)) == tuple(action)
    assert read(cv.make_joint_state(1, [], action)) == tuple(action)  # bare arrays: the spec's order
    assert read(cv.make_joint_state(1, ["x", *axes[::-1]], [9.0, *action[::-1]])) == tuple(action)
    with pytest.raises(cv.MessageFieldError, match="joint 'gripper' missing"):
        read(cv.make_joint_state(1, axes[:-1], action[:-1]))
    # an observation feature is not bare-ok: a JointState without names is unusable
    with pytest.raises(cv.MessageFieldError):
        topic_reader(spec, JS, what=JS)(cv.make_joint_state(1, [], [0.0] * 9))


def test_a_spec_with_other_joint_names_does_not_match_the_policy() -> None:
    """The fingerprint leaves names out (older policies keep theirs); a swapped pair of joints was
    accepted and fed the policy each other's values (a probe: 0.63 rad off on a 6-joint arm)."""
    from fdq_ros.spec.contract import PolicyMismatchError, check_policy_matches_spec

    trained = load_task_spec("lift")
    meta = {"obs_dim": trained.obs_dim, "act_dim": trained.act_dim, "feature_names": trained.feature_names,
            "task_spec": trained.to_yaml(), "task_spec_fingerprint": trained.fingerprint()}
    check_policy_matches_spec(meta, trained, "policy.pt2")
    raw = _raw()
    feature = next(f for f in raw["observation"] if f.get("names"))
    feature["names"][0], feature["names"][1] = feature["names"][1], feature["names"][0]
    swapped = parse_task_spec(raw, "swapped")
    assert swapped.fingerprint() == trained.fingerprint()  # what let it through
    with pytest.raises(PolicyMismatchError, match=rf"observation {feature['name']}: joint names .* in the spec"):
        check_policy_matches_spec(meta, swapped, "policy.pt2")
