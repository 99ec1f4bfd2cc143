"""The policy node on a command over two topics: a servo TwistStamped arm and an unstamped Float64
gripper, each on its own topic with its own type, in the same step; the watchdog's safe command on
both."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from policy_helpers import observation_messages, train_tiny_policy

from fdq_ros.nodes.runtime import spin_until
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import load_task_spec, parse_task_spec

DT = 50_000_000
ARM = ["twist.linear.x", "twist.linear.y", "twist.linear.z", "twist.angular.x", "twist.angular.y", "twist.angular.z"]


@pytest.fixture(scope="module")
def split_spec():
    data = copy.deepcopy(load_task_spec("lift").to_dict())
    data["name"] = "lift_split"
    data["command"] = [
        {"name": "arm", "topic": "/servo_node/delta_twist_cmds", "type": "geometry_msgs/msg/TwistStamped",
         "fields": ARM, "low": -1.0, "high": 1.0},
        {"name": "gripper", "topic": "/gripper/command", "type": "std_msgs/msg/Float64", "fields": ["data"],
         "low": -1.0, "high": 1.0, "safe_command": -1.0},
    ]
    return parse_task_spec(yaml.safe_load(yaml.safe_dump(data)), "lift_split (test)")


@pytest.fixture(scope="module")
def split_policy(split_spec, tmp_path_factory):
    return train_tiny_policy(split_spec, tmp_path_factory.mktemp("split_policy"))


def _rig(ros_context, spec, policy, **params):
    from geometry_msgs.msg import TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    node = PolicyNode(config=PolicyNodeConfig(policy=str(policy), **params), context=ros_context)
    peer = Node("cell_peer", context=ros_context)
    pubs = {t: peer.create_publisher(cv.message_class(ty), t, 100) for t, ty in spec.observation_topics.items()}
    got: dict[str, list] = {"arm": [], "gripper": []}
    peer.create_subscription(TwistStamped, "/servo_node/delta_twist_cmds", got["arm"].append, 100)
    peer.create_subscription(Float64, "/gripper/command", got["gripper"].append, 100)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer)
    assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                      and all(p.get_subscription_count() for p in node.commands.publishers.values()))
    return node, peer, ex, pubs, got


def test_every_part_is_published_on_its_topic_in_the_same_step(ros_context, split_spec, split_policy):
    from fdq_core.inference import LoadedPolicy

    ref = LoadedPolicy(split_policy)
    node, peer, ex, pubs, got = _rig(ros_context, split_spec, split_policy)
    try:
        for k in range(3):
            obs = np.random.default_rng(k).normal(size=split_spec.obs_dim)
            for topic, msg in observation_messages(split_spec, obs, (k + 1) * DT).items():
                pubs[topic].publish(msg)
            assert spin_until(ex, lambda k=k: len(got["arm"]) == k + 1 and len(got["gripper"]) == k + 1)
            arm, grip = got["arm"][-1], got["gripper"][-1]
            assert cv.header_stamp_ns(arm) == (k + 1) * DT  # the stamped part answers its observation
            expected = np.clip(ref(obs.astype(np.float32)), -1, 1)
            parts = split_spec.command.parts
            action = np.concatenate([cv.CommandReader(parts[0])(arm), cv.CommandReader(parts[1])(grip)])
            np.testing.assert_allclose(action, expected, rtol=1e-6, atol=1e-7)
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_the_safe_command_goes_out_on_every_part(ros_context, split_spec, split_policy):
    node, peer, ex, pubs, got = _rig(ros_context, split_spec, split_policy, stale_timeout_s=0.3,
                                     on_stale="safe_command")
    try:
        obs = np.zeros(split_spec.obs_dim)
        for topic, msg in observation_messages(split_spec, obs, DT).items():
            pubs[topic].publish(msg)
        assert spin_until(ex, lambda: len(got["arm"]) >= 1)
        assert spin_until(ex, lambda: node.stale and len(got["gripper"]) >= 3, 5.0), "watchdog did not trip"
        assert all(g.data == -1.0 for g in got["gripper"][1:])  # the gripper part's safe command
        assert all(cv.CommandReader(split_spec.command.parts[0])(a).tolist() == [0.0] * 6 for a in got["arm"][1:])
        assert len(got["arm"]) == len(got["gripper"])
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.destroy_node()
