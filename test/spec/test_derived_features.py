"""Poses from tf and derived blocks (difference of two features) — converted equal to the recorded
ground truth, assembled bit for bit the same by the policy node, and their bad specs refused.

The bags are test/robot_bags.py's real-cell recordings with `tf=True`: `world -> panda_link0` and
`world -> camera_link` on /tf_static, `panda_link0 -> panda_hand` on /tf at 20 Hz (stamped with the
joint states' stamps). The truth of /tf is the hand pose relative to the base, so the composed
`world -> panda_hand` is the hand pose in the world.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import robot_bags as rb
import yaml
from real_cell import CELL_SPEC, quat_matrix, truth_by_tick

from fdq_ros.convert.converter import BagConversionError, convert_bags
from fdq_ros.spec.task_spec import TaskSpecError, parse_task_spec

POS = ["translation.x", "translation.y", "translation.z"]
QUAT = ["rotation.x", "rotation.y", "rotation.z", "rotation.w"]


def tf_spec(parent: str = "world", child: str = "panda_hand", **edit) -> dict:
    data = yaml.safe_load(CELL_SPEC)
    data["alignment"]["topics"]["/tf"] = {"max_age_s": 0.06}
    data["observation"] += [
        {"name": "hand_pos", "tf": {"parent": parent, "child": child}, "fields": POS},
        {"name": "hand_quat", "tf": {"parent": parent, "child": child}, "fields": QUAT},
        {"name": "hand_to_cube", "difference": ["cube_pos", "hand_pos"]},
    ]
    data.update(edit)
    return data


def read(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in f}


@pytest.fixture(scope="module")
def tf_bag(tmp_path_factory):
    return rb.write_robot_bag(tmp_path_factory.mktemp("tf") / "cell", episodes=8, seed=5, tf=True,
                              sensor_lead_s=0.2)


def test_a_tf_pose_and_a_difference_convert_equal_to_the_truth(tf_bag, tmp_path):
    spec = parse_task_spec(tf_spec(), "tf (test)")
    report = convert_bags(tf_bag.bags, spec, tmp_path / "tf.hdf5")
    data = read(tmp_path / "tf.hdf5")
    steps = sum(len(ep.actions) for ep in tf_bag.episodes)
    assert len(data["stamps_ns"]) >= 0.95 * steps, report.format()
    truth = truth_by_tick(tf_bag)
    errors = []
    for i, t in enumerate(data["stamps_ns"].tolist()):
        base, hand, rot = truth[t]
        obs = data["observations"][i]
        np.testing.assert_array_equal(obs[:8], base)  # the topic blocks are untouched by tf
        errors.append(np.abs(obs[8:11] - hand).max())
        np.testing.assert_allclose(quat_matrix(obs[11:15].astype(np.float64)), rot, atol=1e-6)
        # the derived block: cube minus hand, from the float64 values as read (then stored as float32)
        np.testing.assert_allclose(obs[15:18], base[5:8].astype(np.float64) - hand, atol=2e-7)
    assert max(errors) < 1e-6  # composition rounding only (world -> base -> hand)


def test_a_chain_walked_up_and_down_the_tree(tf_bag, tmp_path):
    """camera_link -> panda_hand: up from the camera to world (inverted), down to the hand."""
    spec = parse_task_spec(tf_spec(parent="camera_link"), "tf camera (test)")
    convert_bags(tf_bag.bags, spec, tmp_path / "cam.hdf5")
    data = read(tmp_path / "cam.hdf5")
    truth = truth_by_tick(tf_bag)
    cam_rot = quat_matrix(np.array([1.0, 0.0, 0.0, 0.0]))  # robot_bags' world -> camera_link
    for i, t in enumerate(data["stamps_ns"].tolist()):
        _base, hand, rot = truth[t]
        obs = data["observations"][i]
        np.testing.assert_allclose(obs[8:11], cam_rot.T @ (hand - rb.CAMERA_POS), atol=1e-6)
        np.testing.assert_allclose(quat_matrix(obs[11:15].astype(np.float64)), cam_rot.T @ rot, atol=1e-6)


def test_tf_in_one_bag_per_episode(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "eps", episodes=3, seed=2, layout="per_episode", tf=True, sensor_lead_s=0.2)
    spec = parse_task_spec(tf_spec(episode={"source": "bag"}), "tf per episode (test)")
    convert_bags(gt.bags, spec, tmp_path / "eps.hdf5")
    data = read(tmp_path / "eps.hdf5")
    assert len(set(data["episode_ids"].tolist())) == 3
    truth = truth_by_tick(gt)
    for i, t in enumerate(data["stamps_ns"].tolist()):
        assert np.abs(data["observations"][i][8:11] - truth[t][1]).max() < 1e-6


def test_a_frame_tf_never_has_is_named_with_the_frames_it_has(tf_bag, tmp_path):
    spec = parse_task_spec(tf_spec(child="panda_gripper"), "tf typo (test)")
    with pytest.raises(BagConversionError, match=r"never connects 'world' and 'panda_gripper'.*frames seen: "
                                           r"camera_link, panda_hand, panda_link0, world"):
        convert_bags(tf_bag.bags, spec, tmp_path / "bad.hdf5")
    assert not (tmp_path / "bad.hdf5").exists()


def test_a_static_only_chain_is_refused(tf_bag, tmp_path):
    spec = parse_task_spec(tf_spec(parent="world", child="camera_link"), "tf static (test)")
    with pytest.raises(BagConversionError, match=r"tf:world->camera_link is made of /tf_static transforms only"):
        convert_bags(tf_bag.bags, spec, tmp_path / "static.hdf5")


def test_a_bag_without_tf_is_refused_by_name(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "notf", episodes=2, seed=1, sensor_lead_s=0.2)
    spec = parse_task_spec(tf_spec(), "tf (test)")
    with pytest.raises(BagConversionError, match=r"needs topic\(s\) \['/tf'\]"):
        convert_bags(gt.bags, spec, tmp_path / "notf.hdf5")


def _feature(**f):
    data = yaml.safe_load(CELL_SPEC)
    data["observation"].append(f)
    return data


@pytest.mark.parametrize("feature, message", [
    ({"name": "d", "difference": ["cube_pos", "nope"]}, r"d\)\.difference: no feature named 'nope'"),
    ({"name": "d", "difference": ["cube_pos", "gripper_qpos"]},
     r"'cube_pos' has 3 values, 'gripper_qpos' 2 -> subtract blocks of the same size"),
    ({"name": "d", "difference": ["cube_pos"]}, r"difference: is \['cube_pos'\] -> name two features"),
    ({"name": "d", "difference": ["cube_pos", "eef_pos"], "topic": "/x"}, r"unknown key\(s\) \['topic'\]"),
    ({"name": "h", "tf": {"parent": "world"}, "fields": POS}, r"h\)\.tf\.child: missing"),
    ({"name": "h", "tf": {"parent": "/world", "child": "hand"}, "fields": POS}, r"bad frame id '/world'"),
    ({"name": "h", "tf": {"parent": "a", "child": "a"}, "fields": POS}, r"parent and child are both 'a'"),
    ({"name": "h", "tf": {"parent": "a", "child": "b"}, "fields": ["translation.w"]},
     r"geometry_msgs/msg/Vector3 has no field 'w'"),
    ({"name": "h", "tf": {"parent": "a", "child": "b"}, "fields": POS, "type": "x"},
     r"a tf feature takes name, tf, fields"),
])
def test_bad_derived_and_tf_features_are_refused_by_entry(feature, message):
    with pytest.raises(TaskSpecError, match=message):
        parse_task_spec(_feature(**feature), "bad (test)")


def test_a_derived_block_of_a_derived_block_is_refused():
    data = _feature(name="d", difference=["cube_pos", "eef_pos"])
    data["observation"].append({"name": "dd", "difference": ["d", "eef_pos"]})
    with pytest.raises(TaskSpecError, match=r"'d' is itself derived"):
        parse_task_spec(data, "bad (test)")


def test_new_feature_kinds_change_the_fingerprint_but_not_older_specs():
    plain = parse_task_spec(yaml.safe_load(CELL_SPEC), "a")
    again = parse_task_spec(yaml.safe_load(CELL_SPEC), "b")
    assert plain.fingerprint() == again.fingerprint()
    one = parse_task_spec(tf_spec(), "tf")
    other = parse_task_spec(tf_spec(parent="camera_link"), "tf camera")
    assert one.fingerprint() != other.fingerprint()
    assert one.topics()["/tf_static"] == "tf2_msgs/msg/TFMessage"  # the recorder records it


def test_the_policy_node_refuses_a_tf_spec_without_tf2_msgs_in_one_line(ros_context):
    from real_cell import RecordingPolicy

    from fdq_ros.nodes.policy import PolicyNode
    from fdq_ros.spec import codec

    spec = parse_task_spec(tf_spec(), "tf (test)")
    try:
        codec.message_class("tf2_msgs/msg/TFMessage")
        pytest.skip("tf2_msgs is installed here")
    except ValueError:
        pass
    with pytest.raises(ValueError, match=r"tf features \(tf:world->panda_hand\) need tf2_msgs/msg/TFMessage"):
        PolicyNode(spec, policy=RecordingPolicy(spec), context=ros_context)


def test_the_policy_node_composes_tf_and_derived_blocks_bit_for_bit(tf_bag, tmp_path, ros_context, monkeypatch):
    """Deployment parity with tf and a derived block: the bag's messages (tf included) delivered to the
    policy node's subscriptions in arrival order leave the converter's observation at every step."""
    from real_cell import RecordingPolicy, replay_to_node, stand_in_for_tf2_msgs

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    stand_in_for_tf2_msgs(monkeypatch)
    spec = parse_task_spec(tf_spec(), "tf (test)")
    convert_bags(tf_bag.bags, spec, tmp_path / "tf.hdf5")
    data = read(tmp_path / "tf.hdf5")
    converted = dict(zip(data["stamps_ns"].tolist(), data["observations"], strict=True))
    node = PolicyNode(spec, policy=RecordingPolicy(spec), context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    try:
        assert {"/tf", "/tf_static"} <= {s.topic_name for s in node.subscriptions}
        assert replay_to_node(node, tf_bag.bags, spec, converted) == len(converted) > 0
        assert node.counts["skipped_observations"] == 0
    finally:
        node.destroy_node()


def test_the_policy_node_ages_a_tf_chain_from_its_stamp_and_refuses_one_off_its_clock(tf_bag, ros_context,
                                                                                      monkeypatch):
    """A tracker on /tf that republishes one frozen transform goes stale (it aged from receive time, and
    commanded on); a transform stamped 60 s from the node's clock is refused and counted."""
    from real_cell import RecordingPolicy, bag_clock, stand_in_for_tf2_msgs
    from rosbags.highlevel import AnyReader

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    stand_in_for_tf2_msgs(monkeypatch)
    spec = parse_task_spec(tf_spec(), "tf (test)")
    last = {}
    with AnyReader(tf_bag.bags[:1]) as reader:
        for conn, _log, raw in reader.messages():
            last[conn.topic] = reader.deserialize(raw, conn.msgtype)
    node = PolicyNode(spec, policy=RecordingPolicy(spec), context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    deliver = {s.topic_name: s.callback for s in node.subscriptions}
    set_clock = bag_clock(node)

    def stamp(msg, t_ns: int) -> None:
        for header in [tr.header for tr in msg.transforms] if hasattr(msg, "transforms") else [msg.header]:
            header.stamp.sec, header.stamp.nanosec = divmod(t_ns, 1_000_000_000)

    def send(t_ns: int, tf_ns: int) -> None:
        set_clock(t_ns)
        for topic, msg in last.items():
            if topic in deliver and topic != "/tf_static":
                if hasattr(msg, "header") or topic == "/tf":
                    stamp(msg, tf_ns if topic == "/tf" else t_ns)
                deliver[topic](msg)

    try:
        chains = [c.stream for c in spec.tf_layout.values()]
        deliver["/tf_static"](last["/tf_static"])
        t0 = 1_000 * 1_000_000_000
        send(t0, t0)
        assert node.stale_topics(t0 * 1e-9) == []
        send(t0 + 1_000_000_000, t0)  # every topic fresh, the tracker's transform frozen at t0
        assert sorted(node.stale_topics((t0 + 1_000_000_000) * 1e-9)) == sorted(set(chains))
        skipped = node.counts["skipped_stamp_skew"]
        send(t0 + 2_000_000_000, t0 + 62_000_000_000)  # a tf clock a minute ahead
        assert node.counts["skipped_stamp_skew"] > skipped
        assert sorted(node.stale_topics((t0 + 2_000_000_000) * 1e-9)) == sorted(set(chains))
    finally:
        node.destroy_node()
