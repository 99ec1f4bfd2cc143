"""Task spec loading/validation and the numpy <-> message conversions (rclpy and rosbags objects)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from fdq_ros.spec import codec as cv
from fdq_ros.spec.observation import ObservationReader, StampedObservations
from fdq_ros.spec.task_spec import (
    TaskSpecError,
    load_task_spec,
    parse_task_spec,
    validate_field_path,
)
from helpers import yaml_bomb

REPO = Path(__file__).resolve().parents[2]


def _raw(name: str = "lift") -> dict:
    return yaml.safe_load((REPO / "config" / f"{name}.yaml").read_text())


def _write(tmp_path: Path, data: dict, name: str = "spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def test_lift_and_can_load_with_robomimic_dims():
    lift, can = load_task_spec("lift"), load_task_spec("can")
    assert (lift.obs_dim, lift.act_dim) == (19, 7)
    assert (can.obs_dim, can.act_dim) == (23, 7)
    assert lift.feature_names[:3] == ["robot0_eef_pos[0]", "robot0_eef_pos[1]", "robot0_eef_pos[2]"]
    assert lift.feature_names[-1] == "gripper_to_cube_pos[2]"
    assert len(can.feature_names) == 23 and len(set(can.feature_names)) == 23
    assert lift.action_names == ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]


def test_the_spec_owns_the_observation_layout():
    """feature_slices: each feature's block in spec order; observation_layout: per topic, where its read goes."""
    lift = load_task_spec("lift")
    assert lift.feature_slices == {
        "robot0_eef_pos": slice(0, 3), "robot0_eef_quat": slice(3, 7), "robot0_gripper_qpos": slice(7, 9),
        "cube_pos": slice(9, 12), "cube_quat": slice(12, 16), "gripper_to_cube_pos": slice(16, 19)}
    assert lift.feature_slices is lift.feature_slices  # computed once
    layout = lift.observation_layout
    assert list(layout) == list(lift.observation_topics)
    assert layout["/fdq/eef_pose"].index == tuple(range(7)) and layout["/fdq/eef_pose"].dest == slice(0, 7)
    assert [f.name for f in layout["/fdq/object_pose"].features] == ["cube_pos", "cube_quat"]
    # a topic whose features are not adjacent in the vector: an index array
    raw = _raw()
    obs = {f["name"]: f for f in raw["observation"]}
    raw["observation"] = [obs["robot0_eef_pos"], obs["cube_pos"], obs["robot0_eef_quat"],
                          obs["robot0_gripper_qpos"], obs["cube_quat"], obs["gripper_to_cube_pos"]]
    mixed = parse_task_spec(raw)
    eef = mixed.observation_layout["/fdq/eef_pose"]
    assert eef.index == (0, 1, 2, 6, 7, 8, 9) and eef.dim == 7
    np.testing.assert_array_equal(eef.dest, [0, 1, 2, 6, 7, 8, 9])
    for spec in (lift, mixed, load_task_spec("can")):
        names = spec.feature_names
        assert sorted(i for t in spec.observation_layout.values() for i in t.index) == list(range(spec.obs_dim))
        for f in spec.observation:
            assert names[spec.feature_slices[f.name]] == f.feature_names
    assert lift.control_rate_hz == 20.0 and lift.horizon == 400 and lift.dt == pytest.approx(0.05)
    assert "/fdq/command" in lift.topics() and "/clock" in lift.topics()
    assert lift.source.endswith("lift.yaml")


def test_load_by_path_and_roundtrip_through_dict(tmp_path):
    spec = load_task_spec(REPO / "config" / "lift.yaml")
    again = parse_task_spec(spec.to_dict(), source="dataset attrs")
    assert again == spec and again.fingerprint() == spec.fingerprint()
    assert load_task_spec("can").fingerprint() != spec.fingerprint()


def test_int_accepted_where_float_expected(tmp_path):
    data = _raw()
    data["control_rate_hz"] = 20
    spec = load_task_spec(_write(tmp_path, data))
    assert isinstance(spec.control_rate_hz, float) and spec.control_rate_hz == 20.0


@pytest.mark.parametrize("mutate, expect", [
    (lambda d: d["observation"][0].__setitem__("type", "geometry_msgs/msg/PoseStampd"), "unknown message type"),
    (lambda d: d["observation"][0].__setitem__("type", "geometry_msgs/PoseStamped"), "must be spelled"),
    (lambda d: d["observation"][0]["fields"].__setitem__(1, "pose.position.yy"), "has no field 'yy'"),
    (lambda d: d["observation"][0]["fields"].__setitem__(1, "pose.position"), "not a number"),
    (lambda d: d["observation"][2]["fields"].__setitem__(0, "name[0]"), "not a number"),
    (lambda d: d["observation"][0]["fields"].__setitem__(0, "header.frame_id"), "not a number"),
    (lambda d: d["observation"][0]["fields"].__setitem__(0, "pose[0].x"), "not an array"),
    (lambda d: d["observation"][2]["fields"].__setitem__(0, "position"), "is an array"),
    (lambda d: d["observation"][0].__setitem__("dim", 4), "says 4 but 3 fields"),
    (lambda d: d["command"].__setitem__("low", 1.0), "low must be < high"),
    (lambda d: d["command"].__setitem__("high", [1.0, 1.0]), "has 2 values but the command has 7"),
    (lambda d: d["command"].__setitem__("safe_command", [2.0] * 7), "outside [low, high]"),
    (lambda d: d["command"].__setitem__("names", ["a", "b"]), "2 names for 7 fields"),
    (lambda d: d["command"].__setitem__("topic", "/fdq/eef_pose"), "also an observation topic"),
    (lambda d: d.pop("horizon"), "horizon: missing"),
    (lambda d: d.__setitem__("name", "../../evil"), "is not a task name"),
    (lambda d: d.__setitem__("name", ".hidden"), "is not a task name"),
    (lambda d: d.__setitem__("horizon", 0), "must be >= 1"),
    (lambda d: d.__setitem__("horzion", 10), "unknown key"),
    # An unstamped signal is placed by its receive time; asking for its header stamp is the error.
    (lambda d: (d.__setitem__("success", {"topic": "/fdq/success", "type": "std_msgs/msg/Float64", "field": "data"}),
                d["alignment"].__setitem__("topics", {"/fdq/success": {"stamp": "header"}})), "no header stamp"),
    (lambda d: d["alignment"].__setitem__("topics", {"/fdq/eef_pose": {"max_age_s": 60.0}}), "the longest episode"),
    (lambda d: d["alignment"].__setitem__("topics", {"/nope": {"max_age_s": 0.1}}), "not a topic of this spec"),
    (lambda d: d["alignment"].__setitem__("topics", {"/fdq/eef_pose": {"max_age": 0.1}}), "use stamp, max_age_s"),
    (lambda d: d.__setitem__("episode", {"source": "file"}), "one bag is one episode"),
    (lambda d: d["alignment"].__setitem__("step_source", "random"), "use one of"),
    (lambda d: d["alignment"].__setitem__("tolerance_s", 0.5), "tolerance_s"),
    (lambda d: d["observation"][1].__setitem__("name", "robot0_eef_pos"), "repeats"),
    (lambda d: d["extra_topics"].append({"topic": "/fdq/eef_pose", "type": "sensor_msgs/msg/Imu"}),
     "one topic has one type"),
])
def test_validation_errors_name_file_entry_and_fix(tmp_path, mutate, expect):
    data = copy.deepcopy(_raw())
    mutate(data)
    path = _write(tmp_path, data, "broken.yaml")
    with pytest.raises(TaskSpecError) as err:
        load_task_spec(path)
    msg = str(err.value)
    assert expect in msg
    assert "broken.yaml" in msg


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(TaskSpecError, match="no such task.*lift"):
        load_task_spec("no_such_task")
    with pytest.raises(TaskSpecError, match="file not found"):
        load_task_spec(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(TaskSpecError, match="bad.yaml: not valid YAML"):
        load_task_spec(bad)


def test_an_alias_bomb_in_a_spec_file_is_refused_before_it_expands(tmp_path):
    """10^6 leaves in 400 bytes: refused in one line (before, the conversion expanded it: 29 s and a
    35 MB dataset; at 10^9 leaves a MemoryError at 7.6 GB)."""
    text = yaml.safe_dump(_raw(), sort_keys=False) + yaml_bomb(6)
    assert len(text) < 8000
    path = tmp_path / "bomb.yaml"
    path.write_text(text)
    with pytest.raises(TaskSpecError) as err:
        load_task_spec(path)
    assert "bomb.yaml" in str(err.value) and "aliases expand to more than" in str(err.value)
    assert "\n" not in str(err.value)
    # a spec using a few anchors (shared bounds) is still a spec
    data = _raw()
    shared = yaml.safe_dump(data, sort_keys=False).replace("low:", "low: &bound", 1)
    assert "&bound" in shared
    (tmp_path / "anchored.yaml").write_text(shared)
    assert load_task_spec(tmp_path / "anchored.yaml").name == data["name"]


def test_a_recursive_or_huge_yaml_is_refused(tmp_path):
    from fdq_core.safe_yaml import YamlBudgetError, load_yaml

    with pytest.raises(YamlBudgetError, match="refers to itself"):
        load_yaml("a: &a [*a]\n", "loop.yaml")
    with pytest.raises(YamlBudgetError, match="more than the 1,048,576 a configuration may have"):
        load_yaml("a: " + "x" * (1 << 20) + "\n", "big.yaml")
    assert load_yaml("a: &x [1, 2]\nb: *x\n", "ok.yaml") == {"a": [1, 2], "b": [1, 2]}


def test_validate_field_path_against_definitions():
    assert validate_field_path("sensor_msgs/msg/JointState", "position[12]") == "float64"
    assert validate_field_path("geometry_msgs/msg/PoseWithCovarianceStamped", "pose.covariance[35]") == "float64"
    with pytest.raises(ValueError, match="36 elements"):
        validate_field_path("geometry_msgs/msg/PoseWithCovarianceStamped", "pose.covariance[36]")
    assert validate_field_path("std_msgs/msg/Header", "stamp.sec") == "int32"


# ------------------------------------------------------------------------------------------
# conversions
# ------------------------------------------------------------------------------------------


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _to_rosbags(msg, msgtype: str):
    """An rclpy message -> the rosbags-deserialised object (through raw CDR made by rosbags)."""
    ts = _typestore()
    T = ts.types

    def conv(obj, typename):
        fields = ts.fielddefs[typename][1]
        kwargs = {}
        for name, (nodetype, details) in fields:
            value = getattr(obj, name)
            if nodetype == 2:  # NAME
                kwargs[name] = conv(value, details)
            elif nodetype in (3, 4) and details[0][1][0] != "string":
                kwargs[name] = np.asarray(list(value), dtype=np.float64)
            elif nodetype in (3, 4):
                kwargs[name] = list(value)
            else:
                kwargs[name] = value
        return T[typename](**kwargs)

    raw = ts.serialize_cdr(conv(msg, msgtype), msgtype)
    return ts.deserialize_cdr(raw, msgtype)


def _state_messages(stamp: int):
    joint_names = [f"robot0_joint{i}" for i in range(1, 8)] + [
        "gripper0_right_finger_joint1", "gripper0_right_finger_joint2"]
    return {
        "/fdq/eef_pose": cv.make_pose_stamped(stamp, "world", [0.1, 0.2, 0.3], [0.0, 0.0, 0.6, 0.8]),
        "/fdq/joint_states": cv.make_joint_state(stamp, joint_names, np.arange(9) / 10, np.zeros(9)),
        "/fdq/object_pose": cv.make_pose_stamped(stamp, "world", [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]),
        "/fdq/eef_to_object": cv.make_vector3_stamped(stamp, "world", [0.9, 1.8, 2.7]),
    }


def test_observation_from_rclpy_and_rosbags_messages_is_identical():
    spec = load_task_spec("lift")
    types = spec.observation_topics
    msgs = _state_messages(1_500_000_000)
    ex = ObservationReader(spec)
    a = ex.assemble(msgs)
    b = ex.assemble({t: _to_rosbags(m, types[t]) for t, m in msgs.items()})
    expected = [0.1, 0.2, 0.3, 0.0, 0.0, 0.6, 0.8, 0.7, 0.8, 1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.9, 1.8, 2.7]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, expected)
    assert cv.header_stamp_ns(_to_rosbags(msgs["/fdq/eef_pose"], types["/fdq/eef_pose"])) == 1_500_000_000


def test_topic_readers_fill_the_layout_like_the_observation_reader():
    """topic_reader (the converter's and the policy node's reader) + observation_layout give the
    ObservationReader's vector, also when a topic's features are not adjacent in it."""
    from fdq_ros.spec.extractor import topic_reader

    raw = _raw()
    obs = {f["name"]: f for f in raw["observation"]}
    raw["observation"] = [obs["cube_pos"], obs["robot0_eef_pos"], obs["robot0_gripper_qpos"], obs["cube_quat"],
                          obs["gripper_to_cube_pos"], obs["robot0_eef_quat"]]
    for spec in (load_task_spec("lift"), parse_task_spec(raw)):
        types = spec.observation_topics
        msgs = _state_messages(7)
        for m in (msgs, {t: _to_rosbags(x, types[t]) for t, x in msgs.items()}):
            out = np.full(spec.obs_dim, np.nan)
            for topic, layout in spec.observation_layout.items():
                out[layout.dest] = topic_reader(spec, topic, what=topic).extract(m[topic])
            np.testing.assert_array_equal(out, ObservationReader(spec).assemble(m))


def test_named_array_order_is_checked():
    """Names, not positions: a reordered joint list reads the same joints; a missing one is an error."""
    spec = load_task_spec("lift")
    msgs = _state_messages(5)
    expected = ObservationReader(spec).assemble(msgs)
    js = msgs["/fdq/joint_states"]
    js.name, js.position = list(reversed(js.name)), list(reversed(js.position))
    np.testing.assert_array_equal(ObservationReader(spec).assemble(msgs), expected)
    js.name = [n.replace("finger_joint1", "finger_jointX") for n in js.name]
    with pytest.raises(cv.MessageFieldError, match="joint 'gripper0_right_finger_joint1' missing"):
        ObservationReader(spec).assemble(msgs)
    short = cv.make_joint_state(5, ["robot0_joint1"], [0.0])
    with pytest.raises(cv.MessageFieldError):
        ObservationReader(spec).read("/fdq/joint_states", short)


def test_command_roundtrip_and_validation():
    spec = load_task_spec("lift")
    action = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.5, -1.0])
    msg = cv.make_command(spec, action, 42)
    assert list(msg.name) == spec.action_names and cv.header_stamp_ns(msg) == 42
    np.testing.assert_array_equal(cv.command_to_array(msg, spec), action)
    np.testing.assert_array_equal(cv.command_to_array(_to_rosbags(msg, spec.command.type), spec), action)
    ok, problem = cv.validate_command(action, spec)
    assert problem is None and np.array_equal(ok, action)
    clipped, problem = cv.validate_command(action * 3, spec)
    assert "clipped" in problem and clipped.max() <= 1.0 and clipped.min() >= -1.0
    assert cv.validate_command(action[:3], spec)[0] is None
    assert cv.validate_command(np.full(7, np.nan), spec)[0] is None
    short = cv.make_joint_state(42, ["dx"], [0.1])
    with pytest.raises(cv.InvalidCommand, match="1 values, expected 7"):
        cv.command_to_array(short, spec)
    nan = cv.make_command(spec, action, 42)
    nan.position[2] = float("nan")
    with pytest.raises(cv.InvalidCommand, match="NaN"):
        cv.command_to_array(nan, spec)
    reordered = cv.make_command(spec, action, 42)  # axes picked by name, in any order
    reordered.name, reordered.position = list(reversed(reordered.name)), list(reversed(reordered.position))
    np.testing.assert_array_equal(cv.command_to_array(reordered, spec), action)
    renamed = cv.make_command(spec, action, 42)
    renamed.name = [*renamed.name[:-1], "grip"]
    with pytest.raises(cv.InvalidCommand, match="axis names .* differ .*joint 'gripper' missing"):
        cv.command_to_array(renamed, spec)


def test_one_command_reader_serves_many_messages():
    spec = load_task_spec("lift")
    read = cv.CommandReader(spec)
    rng = np.random.default_rng(0)
    for k in range(3):
        action = rng.uniform(-1, 1, 7)
        np.testing.assert_array_equal(read(cv.make_command(spec, action, k)), action)
    with pytest.raises(cv.InvalidCommand, match="1 values, expected 7"):
        read(cv.make_joint_state(42, ["dx"], [0.1]))
    np.testing.assert_array_equal(read(cv.make_command(spec, np.zeros(7), 9)), np.zeros(7))


def test_refilled_messages_equal_fresh_ones():
    """out= fills a message from an earlier call again: every field as a fresh build, names and frames too."""
    rng = np.random.default_rng(1)
    pose = vec = joints = clock = None
    for stamp, frame, names in ((5, "world", ["a", "b"]), (2_000_000_007, "robot0_eef", ["c", "d"])):
        p, q, v = rng.normal(size=3), rng.normal(size=4), rng.normal(size=3).astype(np.float32)
        pos, vel = rng.normal(size=2), [1, 2]  # ints must become floats
        pose = cv.make_pose_stamped(stamp, frame, p, q, out=pose)
        assert pose == cv.make_pose_stamped(stamp, frame, p, q)
        vec = cv.make_vector3_stamped(stamp, frame, v, out=vec)
        assert vec == cv.make_vector3_stamped(stamp, frame, v)
        joints = cv.make_joint_state(stamp, names, pos, vel, frame_id=frame, out=joints)
        assert joints == cv.make_joint_state(stamp, names, pos, vel, frame_id=frame)
        clock = cv.make_clock(stamp, out=clock)
        assert clock == cv.make_clock(stamp)
    joints = cv.make_joint_state(1, ["a"], [0.5], out=joints)  # fewer joints, no velocity
    assert list(joints.name) == ["a"] and list(joints.velocity) == []
    with pytest.raises(ValueError, match="negative"):
        cv.make_clock(-1, out=clock)


def test_signals_message_and_extraction():
    spec = load_task_spec("lift")
    values = {"reward": 1.0, "shaped_reward": 0.25, "success": 1.0, "episode": 7.0, "step": 12.0,
              "terminated": 1.0, "truncated": 0.0}
    msg = cv.make_signals_message(spec, "/fdq/task_state", values, 99)
    assert list(msg.name) == ["reward", "shaped_reward", "success", "episode", "step", "terminated", "truncated"]
    rb = _to_rosbags(msg, "sensor_msgs/msg/JointState")
    assert cv.extract_signal(rb, spec.episode) == 7.0
    assert cv.extract_signal(msg, spec.reward.signal) == 1.0
    assert cv.extract_signal(rb, spec.signals["shaped_reward"]) == 0.25
    with pytest.raises(ValueError, match="no value for signal"):
        cv.make_signals_message(spec, "/fdq/task_state", {"reward": 1.0}, 99)


def test_assembler_joins_topics_on_stamp():
    spec = load_task_spec("lift")
    asm = StampedObservations(spec)
    first, second = _state_messages(100), _state_messages(200)
    results = []
    for topic in asm.topics[:-1]:
        results.append(asm.add(topic, first[topic]))
    results.append(asm.add(asm.topics[0], second[asm.topics[0]]))  # newer stamp on one topic only
    assert results == [None] * len(results)
    out = asm.add(asm.topics[-1], first[asm.topics[-1]])
    assert out is None  # topics disagree (one is already at t=200)
    for topic in asm.topics[1:]:
        out = asm.add(topic, second[topic])
    assert out is not None and out[0] == 200 and out[1].shape == (19,)


def test_a_derived_block_is_the_same_on_the_sim_path_and_the_converters():
    """ObservationReader (behaviour policies, in-process evaluation) and the converter's / policy
    node's assembler (fdq_ros.spec.observation) compute a `difference` block identically, in order."""
    from fdq_ros.spec.extractor import topic_reader
    from fdq_ros.spec.observation import observation_assembler

    raw = _raw()
    raw["observation"].insert(0, {"name": "eef_minus_cube", "difference": ["robot0_eef_pos", "cube_pos"]})
    spec = parse_task_spec(raw)
    msgs = _state_messages(9)
    parts = [topic_reader(spec, t, what=t).extract(msgs[t]) for t in spec.observation_layout]
    assembled = np.asarray(observation_assembler(spec)(parts))
    sim = ObservationReader(spec).assemble(msgs)
    np.testing.assert_array_equal(assembled, sim)
    got = spec.feature_slices
    np.testing.assert_array_equal(sim[got["eef_minus_cube"]], sim[got["robot0_eef_pos"]] - sim[got["cube_pos"]])
    assert not np.allclose(sim[got["eef_minus_cube"]], 0.0)
