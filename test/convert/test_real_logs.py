"""Bags shaped like a real cell's recording (test/robot_bags.py: jittered stamps, a 10 Hz camera
logged 30 ms late with drops, an unstamped Bool success flag, a once-per-episode UInt32 episode
index, a logger that stops at the success step) convert by a task spec that says so, and every
converted value equals the recorded ground truth."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import robot_bags as rb
from real_cell import (
    RecordingPolicy,
    bag_clock,
    cell_spec,
    expected_observations,
    replay_to_node,
)

from fdq_ros.convert.converter import convert_bags


def read(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in f}


def check_against_truth(gt: rb.GroundTruth, data: dict) -> int:
    """Every converted transition equals the ground truth at its tick; returns how many were checked."""
    by_tick = {int(t): (ep, k) for ep in gt.episodes for k, t in enumerate(ep.ticks_ns.tolist())}
    expected = {id(ep): expected_observations(ep) for ep in gt.episodes}
    for i, stamp in enumerate(data["stamps_ns"].tolist()):
        ep, k = by_tick[stamp]
        obs = expected[id(ep)]
        np.testing.assert_array_equal(data["observations"][i], obs[k])
        np.testing.assert_array_equal(data["actions"][i], ep.actions[k].astype(np.float32))
        terminal = ep.success and k == ep.success_step - 1
        assert bool(data["terminals"][i]) == terminal
        assert data["rewards"][i] == (1.0 if terminal else 0.0)
        if terminal and k + 1 > ep.last_observed_tick:
            # The logger stopped at the success tick: the hold there if a sample newer than the step's
            # arrived (a late-jittered one), else no next observation exists and it is stored as a copy
            # of the observation (terminal: never bootstrapped from).
            nxt = data["next_observations"][i]
            assert np.array_equal(nxt, obs[k + 1]) or np.array_equal(nxt, data["observations"][i])
        else:
            np.testing.assert_array_equal(data["next_observations"][i], obs[k + 1])
    return len(data["stamps_ns"])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_real_cells_bag_converts_almost_whole_and_equal_to_the_truth(tmp_path, storage):
    gt = rb.write_robot_bag(tmp_path / "cell", episodes=12, seed=3, storage=storage, sensor_lead_s=0.2)
    report = convert_bags(gt.bags, cell_spec(), tmp_path / "cell.hdf5")
    data = read(tmp_path / "cell.hdf5")
    steps = sum(ep.steps for ep in gt.episodes)
    assert report.kept >= 0.95 * steps, report.format()
    assert check_against_truth(gt, data) == report.kept
    # Every success is a written terminal although the logger stopped at it (no next observation).
    assert int(data["terminals"].sum()) == sum(gt.successes) == report.successes
    assert int(data["timeouts"].sum()) == len(gt.successes) - sum(gt.successes)
    # The report's synchronisation figures: ages within each hold window; the 10 Hz camera feeding a
    # 20 Hz controller holds the previous frame at about every other step.
    sync = report.bags[0].sync
    assert set(sync) == {"/eef_pose", "/joint_states", "/vision/cube_pose"}
    assert all(s["steps"] == report.steps for s in sync.values())
    assert sync["/joint_states"]["age_ms_max"] <= 60 and sync["/vision/cube_pose"]["age_ms_max"] <= 250
    assert 30 <= sync["/vision/cube_pose"]["age_ms_median"] <= 130
    assert 0.4 * report.steps <= sync["/vision/cube_pose"]["held_steps"] <= 0.6 * report.steps


def test_without_a_lead_only_the_first_steps_of_an_episode_wait_for_the_camera(tmp_path):
    """Logged from the first command on, the camera's first frame of an episode comes up to 130 ms
    in: those steps have no fresh cube pose and are dropped, nothing else is."""
    gt = rb.write_robot_bag(tmp_path / "cell", episodes=12, seed=3)
    convert_bags(gt.bags, cell_spec(), tmp_path / "cell.hdf5")
    data = read(tmp_path / "cell.hdf5")
    check_against_truth(gt, data)
    first_ticks = {int(t) for ep in gt.episodes for t in ep.ticks_ns[:4].tolist()}
    kept = set(data["stamps_ns"].tolist())
    dropped = {int(t) for ep in gt.episodes for t in ep.ticks_ns[: ep.steps].tolist()} - kept
    assert dropped and dropped <= first_ticks, sorted(dropped - first_ticks)[:5]
    assert int(data["terminals"].sum()) == sum(gt.successes)


def test_one_bag_per_episode(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "demos", episodes=5, seed=7, layout="per_episode", sensor_lead_s=0.2)
    assert len(gt.bags) == 5
    report = convert_bags([tmp_path / "demos"], cell_spec(source="bag"), tmp_path / "demos.hdf5")
    data = read(tmp_path / "demos.hdf5")
    assert report.episodes == 5 and sorted(set(data["episode_ids"].tolist())) == [0, 1, 2, 3, 4]
    check_against_truth(gt, data)


def test_a_step_never_uses_a_message_from_after_it(tmp_path):
    """No future leakage: with the camera's 30 ms latency declared, a step holds only frames that had
    arrived by its stamp; a frame captured before the step but arriving after it is not used."""
    gt = rb.write_robot_bag(tmp_path / "cell", episodes=12, seed=0, sensor_lead_s=0.2)  # a camera phase
    convert_bags(gt.bags, cell_spec(), tmp_path / "cell.hdf5")  # with frames arriving after ticks
    data = read(tmp_path / "cell.hdf5")
    frames = sorted((m.stamp_ns, m.log_ns, tuple(m.values[:3])) for m in gt.messages("/vision/cube_pose"))
    stamps = np.array([f[0] for f in frames])
    late = used_future = 0
    for i, t in enumerate(data["stamps_ns"].tolist()):
        cube = tuple(np.float32(v) for v in data["observations"][i][5:8])
        j = int(np.searchsorted(stamps, t, side="right")) - 1  # the newest frame captured by t
        ok = int(np.searchsorted(stamps, t - 30_000_000, side="right")) - 1  # the newest one arrived by t
        future = tuple(np.float32(v) for v in frames[j][2])
        if frames[j][1] > t and future != tuple(np.float32(v) for v in frames[ok][2]):  # the cube moved
            late += 1
            used_future += future == cube
    assert late >= 5  # the bag has such steps (else this test could not fail)
    assert used_future == 0


def test_the_policy_node_assembles_the_converters_observations_bit_for_bit(tmp_path, ros_context):
    """Deployment parity: the bag's messages delivered to the policy node in the order a live node
    would receive them (each at its stamp + the topic's declared delay) leave, at every converted
    step, exactly the converter's observation in the policy's input buffer."""

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    gt = rb.write_robot_bag(tmp_path / "cell", episodes=6, seed=3, sensor_lead_s=0.2)
    spec = cell_spec()
    convert_bags(gt.bags, spec, tmp_path / "cell.hdf5")
    data = read(tmp_path / "cell.hdf5")
    converted = dict(zip(data["stamps_ns"].tolist(), data["observations"], strict=True))

    policy = RecordingPolicy(spec)
    node = PolicyNode(spec, policy=policy, context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    try:
        assert replay_to_node(node, gt.bags, spec, converted) == len(converted) > 0
        assert node.counts["skipped_observations"] == 0
    finally:
        node.destroy_node()


def test_the_policy_node_watchdog_uses_each_topics_hold_window(ros_context):
    """Live, a held input older than its max_age_s is stale (the converter would drop that step);
    topics the spec gives no window keep the node's stale_timeout_s."""

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    spec = cell_spec()
    node = PolicyNode(spec, policy=RecordingPolicy(spec), context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    try:
        assert node.max_age_s == {"/eef_pose": 0.06, "/joint_states": 0.06, "/vision/cube_pose": 0.25}
        node._have = len(node.topics)
        node._recv = {"/eef_pose": 10.0, "/joint_states": 10.0, "/vision/cube_pose": 9.9}
        assert node.stale_topics(10.05) == []
        assert node.stale_topics(10.12) == ["/eef_pose", "/joint_states"]  # the camera's 0.22 s is held
        node._recv = {"/eef_pose": 10.3, "/joint_states": 10.3, "/vision/cube_pose": 10.0}
        assert node.stale_topics(10.3) == ["/vision/cube_pose"]
    finally:
        node.destroy_node()


def test_the_policy_node_deploys_on_the_cell_spec_over_topics(tmp_path, ros_context):
    """The cell's recording replayed over ROS topics (rclpy messages, not the bag's objects) to a policy
    node serving an exported policy that carries the cell spec: at every converted step the node holds
    the converter's observation, and it commands on /cmd with the spec's axes, within bounds."""
    from policy_helpers import train_tiny_policy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.nodes.runtime import spin_until
    from fdq_ros.spec import codec as cv

    gt = rb.write_robot_bag(tmp_path / "cell", episodes=2, seed=4, sensor_lead_s=0.2)
    spec = cell_spec()
    convert_bags(gt.bags, spec, tmp_path / "cell.hdf5")
    data = read(tmp_path / "cell.hdf5")
    converted = dict(zip(data["stamps_ns"].tolist(), data["observations"], strict=True))
    policy_path = train_tiny_policy(spec, tmp_path / "run")

    node = PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), mode="timer", diagnostics_period_s=0.0),
                      context=ros_context)
    set_clock = bag_clock(node)  # the node's clock at the bag's time, as a replay with --clock
    peer = Node("cell", context=ros_context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    topics = list(spec.observation_topics)
    pubs = {t: peer.create_publisher(cv.message_class(spec.observation_topics[t]), t, qos) for t in topics}
    commands: list = []
    peer.create_subscription(JointState, spec.command.topic, commands.append, qos)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer)
    try:
        assert node.spec.fingerprint() == spec.fingerprint()  # the spec travelled inside the policy
        assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                          and node.pub.get_subscription_count())
        names = {"/joint_states": rb.JOINT_NAMES * 2}
        events = []
        for ep in gt.episodes:
            for topic in topics:
                delay = round(spec.timing(topic).delay_s * 1e9)
                for m in ep.messages[topic]:
                    msg = cv.build_message(spec.observation_topics[topic], rb.FIELDS[topic], m.values,
                                           m.stamp_ns, names=names.get(topic))
                    events.append((m.stamp_ns + delay, True, msg, topic))
            events += [(int(t), False, None, None) for t in ep.ticks_ns.tolist()]
        events.sort(key=lambda e: (e[0], not e[1]))
        sent = checked = 0
        last = events[0][0]
        for t, is_obs, msg, topic in events:
            if t - last > 100_000_000:  # a reset between episodes: what was sent arrives before the clock jumps
                assert spin_until(ex, lambda n=sent: node.counts["observations"] == n, 10.0)
            set_clock(t)
            last = t
            if is_obs:
                pubs[topic].publish(msg)
                sent += 1
            elif t in converted:
                assert spin_until(ex, lambda n=sent: node.counts["observations"] == n, 10.0)
                np.testing.assert_array_equal(node.observation(), converted[t])
                checked += 1
        assert checked == len(converted) > 0
        assert node.counts["skipped_observations"] == 0
        assert spin_until(ex, lambda: len(commands) > 0, 10.0), "the node never commanded"
        for c in commands:
            assert list(c.name) == list(spec.command.names)
            action = cv.command_to_array(c, spec)
            assert np.isfinite(action).all() and (action >= -1).all() and (action <= 1).all()
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()
