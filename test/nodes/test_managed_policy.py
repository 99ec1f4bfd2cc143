"""The managed (lifecycle) policy node, driven by lifecycle service calls in one process: inactive means
no commands, activate starts them on fresh inputs, deactivate sends the safe command, a swap changes
the served policy (refused while active and for another task's policy), cleanup lets go of the topics."""

from __future__ import annotations

import numpy as np
import pytest
from policy_helpers import Peer, train_tiny_policy

from fdq_ros.nodes.runtime import spin_until
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import load_task_spec

DT = 50_000_000


@pytest.fixture(scope="module")
def other_policies(spec, tmp_path_factory):
    """Another Lift policy (other weights) and a Can policy (another task's features)."""
    return (train_tiny_policy(spec, tmp_path_factory.mktemp("lift_b"), seed=1),
            train_tiny_policy(load_task_spec("can"), tmp_path_factory.mktemp("can")))


def _obs(spec, seed):
    return np.random.default_rng(seed).normal(size=spec.obs_dim)


def test_lifecycle_transitions_gate_commands_and_a_swap_changes_the_policy(ros_context, spec, policy_path,
                                                                          other_policies):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from fdq_core.inference import LoadedPolicy
    from fdq_ros.nodes.managed_policy import ManagedPolicyNode
    from fdq_ros.nodes.policy import PolicyNodeConfig

    lift_b, can = other_policies
    node = ManagedPolicyNode(config=PolicyNodeConfig(policy=str(policy_path), diagnostics_period_s=0.1, managed=True),
                             context=ros_context)
    peer = Peer(spec, ros_context)
    change = peer.node.create_client(ChangeState, "/policy/change_state")
    get = peer.node.create_client(GetState, "/policy/get_state")
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)

    def call(client, request):
        future = client.call_async(request)
        assert spin_until(ex, future.done, 10.0), "no answer from the lifecycle service"
        return future.result()

    def transition(tid):
        return call(change, ChangeState.Request(transition=Transition(id=tid))).success

    def state():
        return call(get, GetState.Request()).current_state.label

    def commands_for(obs, stamp, expect):
        n = len(peer.commands)
        peer.publish(obs, stamp)
        if expect:
            assert spin_until(ex, lambda: len(peer.commands) > n, 5.0), "no command"
        else:
            spin_until(ex, lambda: False, 0.4)
        return [cv.command_to_array(c, spec) for c in peer.commands[n:]]

    stamp = iter(range(DT, 100 * DT, DT))
    try:
        assert spin_until(ex, lambda: change.service_is_ready() and get.service_is_ready(), 10.0)
        assert state() == "unconfigured" and node.policy is None
        assert transition(Transition.TRANSITION_CONFIGURE) and state() == "inactive"
        assert spin_until(ex, lambda: peer.connected(node), 10.0)
        assert commands_for(_obs(spec, 0), next(stamp), expect=False) == []  # inactive: nothing commanded
        assert spin_until(ex, lambda: peer.diagnostics and peer.last_status()[1].get("lifecycle_state") == "inactive")
        status, values = peer.last_status()
        assert values["policy"] == str(policy_path) and "inactive" in status.message

        assert transition(Transition.TRANSITION_ACTIVATE) and state() == "active"
        obs = _obs(spec, 1)
        [got] = commands_for(obs, next(stamp), expect=True)
        np.testing.assert_allclose(got, LoadedPolicy(policy_path)(obs.astype(np.float32)), rtol=1e-6, atol=1e-7)
        assert spin_until(ex, lambda: peer.last_status()[1].get("lifecycle_state") == "active")

        [result] = node.set_parameters([Parameter("policy", value=str(lift_b))])  # as `ros2 param set` does
        assert not result.successful and "deactivate" in result.reason  # refused while active
        assert str(node.policy.path) == str(policy_path)

        n = len(peer.commands)
        assert transition(Transition.TRANSITION_DEACTIVATE) and state() == "inactive"
        assert spin_until(ex, lambda: len(peer.commands) > n)
        np.testing.assert_array_equal(cv.command_to_array(peer.commands[-1], spec), spec.command.safe_command)
        assert commands_for(_obs(spec, 2), next(stamp), expect=False) == []

        [result] = node.set_parameters([Parameter("policy", value=str(can))])
        assert not result.successful and str(node.policy.path) == str(policy_path)  # another task's: refused
        [result] = node.set_parameters([Parameter("policy", value=str(lift_b))])
        assert result.successful and str(node.policy.path) == str(lift_b)
        assert transition(Transition.TRANSITION_ACTIVATE)
        obs = _obs(spec, 3)
        [got] = commands_for(obs, next(stamp), expect=True)
        np.testing.assert_allclose(got, LoadedPolicy(lift_b)(obs.astype(np.float32)), rtol=1e-6, atol=1e-7)
        assert not np.allclose(got, LoadedPolicy(policy_path)(obs.astype(np.float32)), atol=1e-4)  # swapped

        assert transition(Transition.TRANSITION_DEACTIVATE) and transition(Transition.TRANSITION_CLEANUP)
        assert state() == "unconfigured" and node.policy is None
        assert spin_until(ex, lambda: all(p.get_subscription_count() == 0 for p in peer.pubs.values()), 10.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.node.destroy_node()


def test_a_bad_policy_fails_configure_and_leaves_nothing_held(ros_context, spec, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.lifecycle import TransitionCallbackReturn

    from fdq_ros.nodes.managed_policy import ManagedPolicyNode
    from fdq_ros.nodes.policy import PolicyNodeConfig

    bad = tmp_path / "broken.pt2"
    bad.write_bytes(b"not a policy")
    node = ManagedPolicyNode(config=PolicyNodeConfig(policy=str(bad), managed=True), context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        def held():
            return tuple(len(list(e)) for e in (node.subscriptions, node.publishers, node.timers))

        before = held()
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE and node.lifecycle_state == "unconfigured"
        assert held() == before
        assert node.policy is None
    finally:
        ex.shutdown()
        node.destroy_node()
