"""The policy node's dynamics monitor: a stub monitor fed a scripted score stream through the node's real
scoring path (observation -> command -> next observation), over real topics in one process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from policy_helpers import observation_messages

from fdq_ros.nodes.monitoring import TransitionMonitor, calibrated_threshold, resolve_monitor_path
from fdq_ros.nodes.runtime import spin_until
from fdq_ros.spec import codec as cv

DT = 50_000_000
CALIBRATION = {"quantiles": {"0.5": 1.0, "0.9": 2.0, "0.95": 3.0, "0.99": 4.0, "0.999": 8.0},
               "heldout_mse": 0.01, "score": "stub: scripted"}
SCORE_TOPIC = "/policy/dynamics_score"


class StubMonitor:
    """Returns scripted scores in order and records the transitions it was asked to score."""

    calibration = CALIBRATION

    def __init__(self, scores):
        self.scores = list(scores)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def score(self, obs, action, next_obs):
        self.calls.append((obs.copy(), action.copy(), next_obs.copy()))
        return self.scores[len(self.calls) - 1]


class FakePolicy:
    """Stands in for LoadedPolicy: a constant in-bounds action, unlike the spec's safe command."""

    path = "fake.pt2"

    def __init__(self, spec):
        self.metadata = {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "feature_names": spec.feature_names}
        self.obs = np.zeros(spec.obs_dim, dtype=np.float32)
        self.action = np.linspace(-0.5, 0.5, spec.act_dim)

    def infer(self):
        return self.action


class Rig:
    """Policy node (fake policy, optional stub monitor) and the sim's side on one executor."""

    def __init__(self, ros_context, spec, monitor=None, **params):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

        self.spec = spec
        self.node = PolicyNode(spec, policy=FakePolicy(spec), monitor=monitor, context=ros_context,
                               config=PolicyNodeConfig(**{"diagnostics_period_s": 0.1, **params}))
        self.peer = Node("peer", context=ros_context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {t: self.peer.create_publisher(cv.message_class(ty), t, qos)
                     for t, ty in spec.observation_topics.items()}
        self.commands, self.scores, self.diagnostics = [], [], []
        self.peer.create_subscription(JointState, spec.command.topic, self.commands.append, qos)
        self.peer.create_subscription(Vector3Stamped, SCORE_TOPIC, self.scores.append, qos)
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        self.ex = SingleThreadedExecutor(context=ros_context)
        self.ex.add_node(self.node)
        self.ex.add_node(self.peer)
        assert spin_until(self.ex, lambda: all(p.get_subscription_count() >= 1 for p in self.pubs.values())
                          and self.node.pub.get_subscription_count() >= 1), "policy node and peer did not connect"
        if monitor is not None:
            assert spin_until(self.ex, lambda: self.node.score_pub.get_subscription_count() >= 1)

    def publish(self, obs, stamp_ns):
        for topic, msg in observation_messages(self.spec, obs, stamp_ns).items():
            self.pubs[topic].publish(msg)

    def step(self, obs, k):
        """Publish observation k and wait for its command (the lock-step sim's loop)."""
        self.publish(obs, k * DT)
        assert spin_until(self.ex, lambda: any(cv.header_stamp_ns(c) == k * DT for c in self.commands)), \
            f"no command for observation {k}"

    def monitor_status(self, scored):
        """The "fdq dynamics monitor" status of a /diagnostics report made after `scored` transitions."""

        def status():
            for report in reversed(self.diagnostics):
                (s,) = [s for s in report.status if s.name == "fdq dynamics monitor"]
                values = {kv.key: kv.value for kv in s.values}
                if values["scored"] == str(scored):
                    return s, values
            return None

        assert spin_until(self.ex, lambda: status() is not None, 3.0), f"no /diagnostics after {scored} scores"
        return status()

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


def _observations(spec, n):
    return [np.random.default_rng(k).normal(size=spec.obs_dim) for k in range(n)]


def test_levels_go_ok_warn_error_and_back_to_ok(ros_context, spec):
    from diagnostic_msgs.msg import DiagnosticStatus

    # WARN above 4 (0.99 quantile), ERROR above 8 (0.999); window 1: the level is the step's own.
    scripted = [1.0, 1.5, 5.0, 6.0, 9.0, 12.0, 0.5, 1.0]
    stub = StubMonitor(scripted)
    rig = Rig(ros_context, spec, stub, monitor_window=1)
    try:
        obs = _observations(spec, len(scripted) + 1)
        rig.step(obs[0], 1)
        assert stub.calls == []  # nothing to score before a command went out
        status, values = rig.monitor_status(0)
        assert status.level == DiagnosticStatus.OK
        expected_levels = [0, 0, 1, 1, 2, 2, 0, 0]
        for k in range(6):
            rig.step(obs[k + 1], k + 2)
        assert spin_until(rig.ex, lambda: len(rig.scores) == 6)
        status, values = rig.monitor_status(6)
        assert status.level == DiagnosticStatus.ERROR and "ERROR" in status.message
        assert values["warn_threshold"] == "4" and values["error_threshold"] == "8"
        assert values["warn_steps"] == "2" and values["error_steps"] == "2" and values["stopped"] == "False"
        for k in range(6, 8):
            rig.step(obs[k + 1], k + 2)
        assert spin_until(rig.ex, lambda: len(rig.scores) == 8)
        assert [m.vector.z for m in rig.scores] == expected_levels
        assert [m.vector.x for m in rig.scores] == scripted
        assert [cv.header_stamp_ns(m) for m in rig.scores] == [(k + 2) * DT for k in range(8)]  # the next obs
        status, values = rig.monitor_status(8)
        assert status.level == DiagnosticStatus.OK and values["consecutive_error_steps"] == "0"
        # The node's real path: each transition is (observation acted on, command sent, next observation).
        for k, (o, a, nxt) in enumerate(stub.calls):
            np.testing.assert_allclose(o, obs[k].astype(np.float32))
            np.testing.assert_allclose(a, cv.command_to_array(rig.commands[k], spec), atol=1e-6)
            np.testing.assert_allclose(nxt, obs[k + 1].astype(np.float32))
        assert all(np.any(c[1] != 0) for c in stub.calls)  # the policy's action, never the safe command
    finally:
        rig.close()


def test_running_mean_sets_the_level(ros_context, spec):
    """Window 3: one spike above ERROR only reaches WARN in the mean; it needs company to be ERROR."""
    stub = StubMonitor([1.0, 1.0, 13.0, 1.0, 1.0, 13.0, 13.0])
    rig = Rig(ros_context, spec, stub, monitor_window=3)
    try:
        obs = _observations(spec, 8)
        for k in range(8):
            rig.step(obs[k], k + 1)
        assert spin_until(rig.ex, lambda: len(rig.scores) == 7)
        np.testing.assert_allclose([m.vector.y for m in rig.scores], [1, 1, 5, 5, 5, 5, 9])
        assert [m.vector.z for m in rig.scores] == [0, 0, 1, 1, 1, 1, 2]
    finally:
        rig.close()


def test_stop_after_n_error_steps_sends_the_safe_command(ros_context, spec):
    from diagnostic_msgs.msg import DiagnosticStatus

    stub = StubMonitor([9.0, 1.0, 9.0, 9.0, 9.0, 1.0, 1.0])  # a lone ERROR, then three in a row
    rig = Rig(ros_context, spec, stub, monitor_window=1, monitor_stop_after=3)
    try:
        obs = _observations(spec, 8)
        for k in range(8):
            rig.step(obs[k], k + 1)
        got = [cv.command_to_array(c, spec) for c in rig.commands]
        policy_action = rig.node.policy.action
        # Commands 1..5 are the policy's (the lone ERROR and the first two of the run do not stop it); the
        # 3rd consecutive ERROR is scored at observation 6, whose command is already the safe one; it stays.
        for k in range(5):
            np.testing.assert_allclose(got[k], policy_action, atol=1e-6)
        for k in range(5, 8):
            np.testing.assert_array_equal(got[k], spec.command.safe_command)
        assert len(got) == 8 and rig.node.counts["safe_commands"] == 3 and rig.node.counts["commands"] == 5
        # Latched: later OK scores do not restart the policy; the transitions are still scored.
        assert spin_until(rig.ex, lambda: len(rig.scores) == 7)
        assert [m.vector.z for m in rig.scores][-2:] == [0, 0]
        np.testing.assert_array_equal(stub.calls[-1][1], spec.command.safe_command)
        status, values = rig.monitor_status(7)
        assert status.level == DiagnosticStatus.ERROR and "safe command" in status.message
        assert values["stopped"] == "True" and values["stop_after"] == "3"
    finally:
        rig.close()


def test_off_by_default_no_score_topic(ros_context, spec):
    rig = Rig(ros_context, spec)
    try:
        obs = _observations(spec, 3)
        for k in range(3):
            rig.step(obs[k], k + 1)
        spin_until(rig.ex, lambda: False, 0.3)
        assert rig.node.monitor is None and rig.node.score_pub is None
        assert rig.peer.count_publishers(SCORE_TOPIC) == 0 and rig.scores == []
        rig.diagnostics.clear()
        assert spin_until(rig.ex, lambda: len(rig.diagnostics) >= 1, 3.0)
        assert [s.name for s in rig.diagnostics[-1].status] == [f"fdq policy: {spec.name}"]
    finally:
        rig.close()


def test_timer_mode_scores_each_tick_against_the_next(ros_context, spec):
    """Timer mode: the transition closes at the next tick, with whatever observation is held then (stamps
    near the node's clock: timer mode refuses header stamps off it)."""
    stub = StubMonitor([1.0] * 1000)
    rig = Rig(ros_context, spec, stub, mode="timer", stale_timeout_s=2.0)
    try:
        obs = _observations(spec, 2)
        base = rig.node.get_clock().now().nanoseconds
        rig.publish(obs[0], base)
        assert spin_until(rig.ex, lambda: len(rig.scores) >= 2)
        rig.publish(obs[1], base + DT)
        assert spin_until(rig.ex, lambda: any(cv.header_stamp_ns(m) == base + DT for m in rig.scores))
        first = obs[0].astype(np.float32)
        assert all(np.allclose(c[0], first) for c in stub.calls[:2])  # a held observation scores against itself
        changed = [k for k, c in enumerate(stub.calls) if np.allclose(c[2], obs[1].astype(np.float32))]
        k = changed[0]
        np.testing.assert_allclose(stub.calls[k][0], first)  # the tick before the new one acted on the old one
    finally:
        rig.close()


def test_stale_observations_break_the_transition(ros_context, spec):
    """After a stale period the next observation is not one step after the last command: not scored."""
    stub = StubMonitor([1.0, 1.0, 1.0])
    rig = Rig(ros_context, spec, stub, stale_timeout_s=0.2)
    try:
        obs = _observations(spec, 4)
        rig.step(obs[0], 1)
        rig.step(obs[1], 2)
        assert len(stub.calls) == 1
        assert spin_until(rig.ex, lambda: rig.node.stale, 5.0)
        rig.step(obs[2], 3)
        assert len(stub.calls) == 1
        rig.step(obs[3], 4)
        assert len(stub.calls) == 2
        np.testing.assert_allclose(stub.calls[1][0], obs[2].astype(np.float32))
    finally:
        rig.close()


def test_thresholds_come_from_the_calibration():
    assert calibrated_threshold({"quantiles": {"0.990": 4.0}}, 0.99) == 4.0
    with pytest.raises(ValueError, match=r"no 0\.995 quantile.*0\.5, 0\.9, 0\.95, 0\.99, 0\.999"):
        TransitionMonitor(StubMonitor([]), 10, 0.995, 0.999)
    with pytest.raises(ValueError, match="monitor_warn_quantile < monitor_error_quantile"):
        TransitionMonitor(StubMonitor([]), 10, 0.999, 0.99)
    bad = StubMonitor([])
    bad.calibration = {"quantiles": {"0.99": 5.0, "0.999": 3.0}}
    with pytest.raises(ValueError, match="not increasing"):
        TransitionMonitor(bad, 10, 0.99, 0.999)


def test_monitor_parameter_resolves_to_a_file(tmp_path):
    policy = tmp_path / "policy.pt2"
    assert resolve_monitor_path("", policy) is None
    assert resolve_monitor_path("auto", policy) is None  # none beside it: off
    (tmp_path / "monitor.pt2").write_bytes(b"x")
    assert resolve_monitor_path("auto", policy) == tmp_path / "monitor.pt2"
    with pytest.raises(FileNotFoundError, match=r"nope\.pt2 does not exist"):
        resolve_monitor_path(str(tmp_path / "nope.pt2"), policy)


def test_a_trained_runs_monitor_is_served_with_auto(ros_context, spec, tmp_path):
    """End to end: a run writes monitor.pt2 beside policy.pt2; the policy node started with
    `monitor:=auto` loads it (fdq_core.monitor.LoadedMonitor) and publishes its score of each
    transition, equal to the monitor's own score of (observation, command, next observation)."""
    from geometry_msgs.msg import Vector3Stamped
    from policy_helpers import Peer, train_tiny_policy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from fdq_core.monitor import LoadedMonitor
    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    policy_path = train_tiny_policy(spec, tmp_path / "run", steps=20)
    assert (policy_path.parent / "monitor.pt2").is_file()
    node = PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), monitor="auto", monitor_window=1,
                                              diagnostics_period_s=0.0), context=ros_context)
    peer = Peer(spec, ros_context)
    scores: list = []
    peer.node.create_subscription(Vector3Stamped, SCORE_TOPIC, scores.append,
                                  QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert spin_until(ex, lambda: peer.connected(node) and node.score_pub.get_subscription_count() >= 1)
        obs = _observations(spec, 3)
        for k in range(3):
            peer.publish(obs[k], (k + 1) * DT)
            assert spin_until(ex, lambda k=k: len(peer.commands) == k + 1), f"no command for observation {k}"
        assert spin_until(ex, lambda: len(scores) == 2)
        monitor = LoadedMonitor(policy_path.parent / "monitor.pt2")
        for k, msg in enumerate(scores):
            action = cv.command_to_array(peer.commands[k], spec)
            expected = monitor.score(obs[k].astype(np.float32), action.astype(np.float32),
                                     obs[k + 1].astype(np.float32))
            assert np.isfinite(msg.vector.x)
            np.testing.assert_allclose(msg.vector.x, expected, rtol=1e-4)
    finally:
        ex.shutdown()
        node.destroy_node()
        peer.node.destroy_node()


def test_given_scores_set_the_levels_instead_of_the_quantiles(ros_context, spec):
    """monitor_warn_score / monitor_error_score: thresholds measured elsewhere (nominal episodes) replace
    the calibration's quantiles (WARN 4, ERROR 8 here); a WARN above the ERROR is refused."""
    stub = StubMonitor([0.5, 1.5, 2.5, 0.5])
    rig = Rig(ros_context, spec, stub, monitor_window=1, monitor_warn_score=1.0, monitor_error_score=2.0)
    try:
        obs = _observations(spec, 5)
        for k in range(5):
            rig.step(obs[k], k + 1)
        assert spin_until(rig.ex, lambda: len(rig.scores) == 4)
        assert [m.vector.z for m in rig.scores] == [0, 1, 2, 0]
        _status, values = rig.monitor_status(4)
        assert (values["warn_threshold"], values["warn_from"]) == ("1", "given")
        assert (values["error_threshold"], values["error_from"]) == ("2", "given")
    finally:
        rig.close()
    half = TransitionMonitor(StubMonitor([]), 10, 0.99, 0.999, warn_score=6.0)  # ERROR stays the quantile's 8
    assert (half.warn, half.error, half.threshold_sources) == (6.0, 8.0, ("given", "0.999 quantile"))
    with pytest.raises(ValueError, match="WARN threshold 9 .given. is above the ERROR threshold 8"):
        TransitionMonitor(StubMonitor([]), 10, 0.99, 0.999, warn_score=9.0)
    with pytest.raises(ValueError, match=">= 0"):
        TransitionMonitor(StubMonitor([]), 10, 0.99, 0.999, error_score=float("nan"))


def test_a_monitor_of_another_observation_is_refused_at_start(ros_context, spec, tmp_path):
    """Before: a 16-D monitor beside a 19-D policy was accepted, and the node crashed at its second
    observation ("cannot reshape array"). Now the node refuses it in one line when it starts."""
    from policy_helpers import train_tiny_policy

    from fdq_core.training import TrainConfig, Trainer
    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from helpers import linear_system_dataset

    policy_path = train_tiny_policy(spec, tmp_path / "run", steps=20)
    other = Trainer(TrainConfig(total_steps=20, batch_size=32, log_interval=20, checkpoint_interval=20, progress=False),
                    linear_system_dataset(200), tmp_path / "other").run()
    foreign = Path(other.out_dir) / "monitor.pt2"
    assert foreign.is_file()
    with pytest.raises(ValueError, match=r"monitor .*monitor\.pt2 does not fit the policy: it scores \d+-D observations"):
        PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), monitor=str(foreign)), context=ros_context)
