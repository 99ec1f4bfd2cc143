"""Policy node over real topics, in one process: answers, skips bad input, watchdog, spec checks, CLI."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from policy_helpers import Peer, observation_messages
from policy_helpers import setup_policy_node as _setup
from policy_helpers import teardown_policy_node as _teardown

from fdq_ros.nodes.runtime import child_env, spin_until
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import load_task_spec, parse_task_spec

REPO = Path(__file__).resolve().parents[2]
DT = 50_000_000


def _random_obs(spec, seed=0):
    return np.random.default_rng(seed).normal(size=spec.obs_dim)


def test_answers_each_observation_with_the_policys_command(ros_context, spec, policy_path):
    from fdq_core.inference import LoadedPolicy

    ref = LoadedPolicy(policy_path)
    node, peer, ex = _setup(ros_context, spec, policy_path, control_rate_hz=20)  # an int where a float is expected
    try:
        assert node.spec.fingerprint() == spec.fingerprint()  # the spec embedded in the policy file
        for k in range(3):
            obs = _random_obs(spec, k)
            peer.publish(obs, (k + 1) * DT)
            assert spin_until(ex, lambda k=k: len(peer.commands) == k + 1), f"no command for observation {k}"
            cmd = peer.commands[-1]
            assert cv.header_stamp_ns(cmd) == (k + 1) * DT
            assert list(cmd.name) == list(spec.command.names)
            expected = ref(obs.astype(np.float32))
            np.testing.assert_allclose(cv.command_to_array(cmd, spec), expected, rtol=1e-6, atol=1e-7)
        # The same stamp again is not answered twice.
        peer.publish(_random_obs(spec, 9), 3 * DT)
        spin_until(ex, lambda: False, 0.3)
        assert len(peer.commands) == 3
        assert spin_until(ex, lambda: len(peer.diagnostics) > 0, 3.0), "no /diagnostics"
        status, values = peer.last_status()
        assert status.level == b"\x00" and status.message == "commanding"
        assert int(values["commands"]) == 3 and int(values["skipped_observations"]) == 0
        assert float(values["inference_ms_p50"]) > 0
    finally:
        _teardown(node, peer, ex)


def test_skips_wrong_size_and_nan_observations_and_counts_them(ros_context, spec, policy_path):
    from sensor_msgs.msg import JointState

    node, peer, ex = _setup(ros_context, spec, policy_path)
    try:
        obs = _random_obs(spec)
        # Wrong size: a JointState with too few positions for the spec's position[7], position[8].
        short = JointState(name=["a", "b"], position=[0.1, 0.2])
        short.header.stamp = cv.ns_to_stamp(DT)
        peer.publish(obs, DT, only=[t for t in spec.observation_topics if t != "/fdq/joint_states"])
        peer.pubs["/fdq/joint_states"].publish(short)
        assert spin_until(ex, lambda: node.counts["skipped_wrong_size"] == 1)
        # NaN in one feature of the next stamp.
        bad = obs.copy()
        bad[0] = np.nan
        peer.publish(bad, 2 * DT)
        assert spin_until(ex, lambda: node.counts["skipped_nonfinite"] == 1)
        spin_until(ex, lambda: False, 0.3)
        assert peer.commands == [], "a command was published for an invalid observation"
        assert node.counts["skipped_observations"] == 2
        # A valid observation set is answered again.
        peer.publish(obs, 3 * DT)
        assert spin_until(ex, lambda: len(peer.commands) == 1)
        assert cv.header_stamp_ns(peer.commands[0]) == 3 * DT
        assert np.all(np.isfinite(cv.command_to_array(peer.commands[0], spec)))
        assert spin_until(ex, lambda: any(int({kv.key: kv.value for kv in d.status[0].values}["skipped_observations"])
                                          == 2 for d in peer.diagnostics), 3.0)
    finally:
        _teardown(node, peer, ex)


@pytest.mark.parametrize("on_stale", ["safe_command", "stop"])
def test_watchdog_trips_on_stale_observations(ros_context, spec, policy_path, on_stale):
    node, peer, ex = _setup(ros_context, spec, policy_path, stale_timeout_s=0.3, on_stale=on_stale)
    try:
        peer.publish(_random_obs(spec), DT)
        assert spin_until(ex, lambda: len(peer.commands) == 1)
        assert spin_until(ex, lambda: node.stale, 5.0), "watchdog did not trip"
        spin_until(ex, lambda: False, 0.5)
        assert node.counts["stale_periods"] == 1
        after = peer.commands[1:]
        if on_stale == "safe_command":
            assert len(after) >= 2 and node.counts["safe_commands"] >= len(after)  # some may be in flight
            for c in after:
                np.testing.assert_array_equal(cv.command_to_array(c, spec), spec.command.safe_command)
        else:
            assert after == [] and node.counts["safe_commands"] == 0
        assert spin_until(ex, lambda: peer.diagnostics and peer.last_status()[1]["stale"] == "True", 3.0)
        status, _ = peer.last_status()
        assert status.level == b"\x01" and "stale" in status.message
        # Fresh observations end the stale period.
        n = len(peer.commands)
        peer.publish(_random_obs(spec, 1), 2 * DT)
        assert spin_until(ex, lambda: not node.stale and any(cv.header_stamp_ns(c) == 2 * DT for c in peer.commands[n:]))
    finally:
        _teardown(node, peer, ex)


class _FakePolicy:
    """Stands in for LoadedPolicy: returns whatever action it is told to."""

    fast_path = False

    def __init__(self, spec, action):
        self.path = "fake.pt2"
        self.metadata = {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "feature_names": spec.feature_names}
        self.obs = np.zeros(spec.obs_dim, dtype=np.float32)
        self.action = np.asarray(action, dtype=np.float64)

    def infer(self):
        return self.action


@pytest.mark.parametrize("kind", ["nan", "out_of_bounds"])
def test_never_publishes_nan_or_out_of_bounds_commands(ros_context, spec, kind):
    from rclpy.executors import SingleThreadedExecutor

    from fdq_ros.nodes.policy import PolicyNode

    action = np.full(spec.act_dim, np.nan) if kind == "nan" else np.linspace(-5, 5, spec.act_dim)
    node = PolicyNode(spec, policy=_FakePolicy(spec, action), context=ros_context)
    peer = Peer(spec, ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert spin_until(ex, lambda: peer.connected(node))
        peer.publish(_random_obs(spec), DT)
        if kind == "nan":
            assert spin_until(ex, lambda: node.counts["dropped_nonfinite_actions"] == 1)
            spin_until(ex, lambda: False, 0.3)
            assert peer.commands == []
        else:
            assert spin_until(ex, lambda: len(peer.commands) == 1)
            got = cv.command_to_array(peer.commands[0], spec)
            np.testing.assert_array_equal(got, np.clip(action, spec.command.low, spec.command.high))
            assert node.counts["clipped_actions"] == 1
    finally:
        _teardown(node, peer, ex)


def test_refuses_a_task_spec_that_does_not_match_the_policy(ros_context, spec, policy_path):

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.spec.contract import PolicyMismatchError

    with pytest.raises(PolicyMismatchError, match=r"(?s)policy .*policy\.pt2.*task spec .*can\.yaml.*23 in the spec"):
        PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), task="can"), context=ros_context)
    # Same sizes, features reordered: the names differ.
    data = spec.to_dict()
    data["observation"] = [data["observation"][1], data["observation"][0], *data["observation"][2:]]
    swapped = parse_task_spec(data, source="swapped.yaml")
    with pytest.raises(PolicyMismatchError, match=r"feature names differ.*robot0_eef_pos\[0\].*robot0_eef_quat\[0\]"):
        PolicyNode(swapped, config=PolicyNodeConfig(policy=str(policy_path)), context=ros_context)
    # Same features, another control rate: the fingerprint differs.
    data = spec.to_dict()
    data["control_rate_hz"] = 10.0
    with pytest.raises(PolicyMismatchError, match="fingerprint"):
        PolicyNode(parse_task_spec(data, source="slow.yaml"), config=PolicyNodeConfig(policy=str(policy_path)),
                   context=ros_context)


def test_topics_timed_by_receive_time_are_refused_in_lockstep_and_served_in_timer_mode(ros_context, spec, policy_path):
    """The node times each topic as the spec told the converter to: a stamped topic the spec times by
    `log` counts by its receive time, which lockstep cannot match across topics."""

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    data = spec.to_dict()
    data["alignment"]["stamp"] = "log"
    by_receive = parse_task_spec(data, source="log.yaml")
    with pytest.raises(ValueError, match=r"lockstep .*receive time.*-> use mode timer"):
        PolicyNode(by_receive, config=PolicyNodeConfig(policy=str(policy_path)), context=ros_context)
    node = PolicyNode(by_receive, config=PolicyNodeConfig(policy=str(policy_path), mode="timer"), context=ros_context)
    node.destroy_node()


@pytest.mark.parametrize("backend", ["torch", "numpy"])
def test_flat_inference_paths_reproduce_the_exported_module(spec, policy_path, backend):
    import torch

    from fdq_core.inference import LoadedPolicy

    p = LoadedPolicy(policy_path, backend=backend)
    assert p.backend == backend and p.fast_path
    x = np.random.default_rng(3).normal(size=(20, spec.obs_dim)).astype(np.float32) * 5
    with torch.inference_mode():  # one row at a time, as the node calls it (batched matmuls round differently)
        ref = np.stack([p.module(torch.as_tensor(row[None])).numpy()[0] for row in x]).astype(np.float64)
    got = np.stack([p(row) for row in x])
    if backend == "torch":  # the same aten kernels in the same order
        np.testing.assert_array_equal(got, ref)
    else:  # numpy sums the matmuls in another order: float32 rounding only
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    assert LoadedPolicy(policy_path).backend == "numpy"  # auto: the fastest one that reproduces the module


def test_console_script_with_params_file_answers_and_stops_on_sigint(ros_context, spec, policy_path, tmp_path):
    from rclpy.executors import SingleThreadedExecutor

    params = tmp_path / "policy.yaml"
    params.write_text(yaml.safe_dump({"policy": {"ros__parameters": {
        "policy": str(policy_path), "task": "lift", "mode": "lockstep", "stale_timeout_s": 2, "num_threads": 1}}}))
    proc = subprocess.Popen([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "--params-file", str(params)],
                            env=child_env(), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peer = Peer(spec, ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer.node)
    try:
        ok = spin_until(ex, lambda: proc.poll() is not None or (
            all(p.get_subscription_count() >= 1 for p in peer.pubs.values())
            and peer.node.count_publishers(spec.command.topic) >= 1), 90)
        assert ok and proc.poll() is None, proc.communicate(timeout=5)[0] if proc.poll() is not None else "timeout"
        spin_until(ex, lambda: False, 0.5)  # the child's publisher matches our subscription too
        peer.publish(_random_obs(spec), DT)
        assert spin_until(ex, lambda: len(peer.commands) >= 1, 20), "the policy process never answered"
        assert cv.header_stamp_ns(peer.commands[0]) == DT
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        ex.shutdown()
        peer.node.destroy_node()
    assert proc.returncode == 0, output
    assert "Traceback" not in output, output


def test_console_script_exits_2_on_a_missing_policy(tmp_path):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p",
                           f"policy:={tmp_path / 'nope.pt2'}"], env=child_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "nope.pt2 does not exist" in proc.stderr and "Traceback" not in proc.stderr
    assert time.monotonic() - t0 < 120


def test_timer_mode_commands_at_the_control_rate_from_the_latest_observation(ros_context, spec, policy_path):
    """Timer mode stamps each command with the node's clock at publish time (a servo ages it by that)."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=0.4)
    try:
        spin_until(ex, lambda: False, 0.2)
        assert peer.commands == [], "commanded before any observation"
        t0 = node.get_clock().now().nanoseconds
        peer.publish(_random_obs(spec), t0)
        assert spin_until(ex, lambda: len(peer.commands) >= 3), "timer mode did not command repeatedly"
        stamps = [cv.header_stamp_ns(c) for c in peer.commands]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps) and stamps[0] >= t0
        first = cv.command_to_array(peer.commands[-1], spec)
        peer.publish(_random_obs(spec, 1), node.get_clock().now().nanoseconds)
        assert spin_until(ex, lambda: not np.allclose(cv.command_to_array(peer.commands[-1], spec), first))
        assert spin_until(ex, lambda: node.stale, 5.0)  # no new observations: the watchdog stops it
        n = len(peer.commands)
        spin_until(ex, lambda: False, 0.3)
        assert len(peer.commands) <= n + 1  # at most one in flight when it tripped
    finally:
        _teardown(node, peer, ex)


def test_the_watchdog_ages_inputs_on_the_nodes_clock_sim_time_included(ros_context, spec, policy_path):
    """Under use_sim_time the watchdog ages on /clock: inputs that came before the first /clock are as old
    as the clock's start, a clock standing still (a lock-step sim on a busy machine) ages nothing however
    long the wall clock runs, and sim time moving on past stale_timeout_s makes them stale."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    node = PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), stale_timeout_s=0.3, diagnostics_period_s=0.0),
                      context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    peer = Peer(spec, ros_context)
    clock = peer.node.create_publisher(Clock, "/clock", 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)

    def tick(t_s: float) -> None:
        clock.publish(Clock(clock=cv.ns_to_stamp(int(t_s * 1e9))))
        spin_until(ex, lambda: node.get_clock().now().nanoseconds == int(t_s * 1e9), 5.0)

    try:
        assert spin_until(ex, lambda: peer.connected(node) and clock.get_subscription_count() >= 1)
        peer.publish(_random_obs(spec), DT)  # before any /clock: the node's clock reads 0
        assert spin_until(ex, lambda: len(peer.commands) == 1)
        tick(100.0)
        spin_until(ex, lambda: False, 1.0)  # one wall second, sim time standing at 100 s
        assert not node.stale and node.counts["stale_periods"] == 0
        tick(100.2)
        spin_until(ex, lambda: False, 0.2)
        assert not node.stale  # 0.2 sim seconds: within stale_timeout_s
        tick(100.5)
        assert spin_until(ex, lambda: node.stale, 5.0), "0.5 sim seconds without an observation did not trip it"
    finally:
        _teardown(node, peer, ex)


@pytest.mark.parametrize("task", ["lift", "can"])
def test_command_builder_builds_make_commands_message(task):
    s = load_task_spec(task)
    build = cv.CommandBuilder(s)
    for action in (np.linspace(-1, 1, s.act_dim), s.command.safe_command):
        assert build(action, 1_234_567_890_123) == cv.make_command(s, action, 1_234_567_890_123)


def test_command_builder_reusing_its_message_still_builds_each_command():
    s = load_task_spec("lift")
    build = cv.CommandBuilder(s, reuse=True)
    for k, action in enumerate((np.linspace(-1, 1, s.act_dim), s.command.safe_command, -np.ones(s.act_dim))):
        stamp = 3_000_000_007 * (k + 1)
        assert build(action, stamp) == cv.make_command(s, action, stamp)


def test_diagnostics_recover_to_ok_after_a_dropped_nonfinite_action(ros_context, spec):
    """The level is the current state (ERROR while the last action was non-finite, OK once it commands
    again); the counters keep the history."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    policy = _FakePolicy(spec, np.full(spec.act_dim, np.nan))  # its action is changed below
    node = PolicyNode(spec, policy=policy, config=PolicyNodeConfig(diagnostics_period_s=0.1), context=ros_context)
    peer = Peer(spec, ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        assert spin_until(ex, lambda: peer.connected(node))
        peer.publish(_random_obs(spec), DT)
        assert spin_until(ex, lambda: node.counts["dropped_nonfinite_actions"] == 1)
        peer.diagnostics.clear()
        assert spin_until(ex, lambda: len(peer.diagnostics) >= 1)
        status, values = peer.last_status()
        assert status.level == DiagnosticStatus.ERROR and "non-finite" in status.message

        policy.action = np.zeros(spec.act_dim)
        peer.publish(_random_obs(spec, 1), 2 * DT)
        assert spin_until(ex, lambda: len(peer.commands) == 1)
        peer.diagnostics.clear()
        assert spin_until(ex, lambda: len(peer.diagnostics) >= 1)
        status, values = peer.last_status()
        assert status.level == DiagnosticStatus.OK and "1 non-finite actions dropped earlier" in status.message
        assert values["dropped_nonfinite_actions"] == "1" and values["commands"] == "1"
    finally:
        _teardown(node, peer, ex)


@pytest.fixture(scope="module")
def fdq_train_policy(spec, tmp_path_factory):
    """A policy made by fdq-train from a dataset that carries its task spec as the converter writes it."""
    from fdq_core.cli import train_main
    from fdq_core.data import TransitionDataset, write_hdf5

    root = tmp_path_factory.mktemp("fdq_train")
    rng = np.random.default_rng(0)
    n = 300
    ds = TransitionDataset(rng.normal(size=(n, spec.obs_dim)), rng.uniform(-1, 1, (n, spec.act_dim)),
                           rng.normal(size=n), rng.normal(size=(n, spec.obs_dim)), np.zeros(n, bool),
                           np.zeros(n, bool), feature_names=spec.feature_names)
    data = write_hdf5(root / "lift.hdf5", ds, attrs={"task_spec": spec.to_yaml(), "task_spec_dict": spec.to_dict(),
                                                    "task_fingerprint": spec.fingerprint()})
    assert train_main(["--dataset", str(data), "--out", str(root / "run"), "--steps", "4", "--batch-size", "32",
                       "--set", "hidden_sizes=[16, 16]", "--no-progress"]) == 0
    return root / "run" / "policy.pt2"


def test_an_fdq_train_policy_deploys_without_task_and_refuses_a_changed_spec(ros_context, spec, fdq_train_policy):

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
    from fdq_ros.spec.contract import PolicyMismatchError

    params = PolicyNodeConfig(policy=str(fdq_train_policy))
    node = PolicyNode(config=params, context=ros_context)  # no `task`: the embedded spec
    try:
        assert node.spec.name == spec.name and node.spec.fingerprint() == spec.fingerprint()
        assert node.policy.metadata["task_spec_fingerprint"] == spec.fingerprint()
    finally:
        node.destroy_node()

    def changed(edit):
        data = spec.to_dict()
        edit(data)
        return parse_task_spec(data, source="changed.yaml")

    cases = {
        "control rate 20 Hz in the policy, 10 Hz in the spec": lambda d: d.update(control_rate_hz=10.0),
        "command topic /fdq/command in the policy, /other/command in the spec":
            lambda d: d["command"].update(topic="/other/command"),
        "command bounds [-1, 1] in the policy, [-0.5, 0.5] in the spec":
            lambda d: d["command"].update(low=-0.5, high=0.5),
    }
    for message, edit in cases.items():
        with pytest.raises(PolicyMismatchError, match=re.escape(message)):
            PolicyNode(changed(edit), config=params, context=ros_context)


def test_lockstep_answers_each_stamp_once_whatever_order_it_comes_in(ros_context, spec, policy_path):
    """Out-of-order and repeated stamps (1, 2, 1, 2, 3, 1) get one command each: 3, not 6."""
    node, peer, ex = _setup(ros_context, spec, policy_path)
    try:
        for k, stamp in enumerate((1, 2, 1, 2, 3, 1)):
            peer.publish(_random_obs(spec, k), stamp * DT)
            spin_until(ex, lambda: False, 0.15)
        spin_until(ex, lambda: False, 0.3)
        assert [cv.header_stamp_ns(c) // DT for c in peer.commands] == [1, 2, 3]
    finally:
        _teardown(node, peer, ex)


@pytest.mark.parametrize("sec", [-1, 0, 2**31 - 1], ids=["negative", "zero", "future"])
def test_timer_mode_keeps_commanding_after_an_observation_with_a_negative_zero_or_future_stamp(
        ros_context, spec, policy_path, sec):
    """Before: one negative header stamp was taken for the -1 "never received" sentinel, the node
    counted a stream twice and stopped commanding for good while /diagnostics said OK."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=5.0)
    now = node.get_clock().now
    try:
        peer.publish(_random_obs(spec, 0), now().nanoseconds)
        assert spin_until(ex, lambda: len(peer.commands) >= 2), "timer mode never commanded"
        for topic, msg in observation_messages(spec, _random_obs(spec, 1), 0).items():
            if hasattr(msg, "header"):
                msg.header.stamp.sec = sec  # a clock step, or a driver that stamps before its clock is set
            peer.pubs[topic].publish(msg)
        spin_until(ex, lambda: False, 0.2)
        peer.publish(_random_obs(spec, 2), now().nanoseconds)
        spin_until(ex, lambda: False, 0.2)
        seen = len(peer.commands)
        assert spin_until(ex, lambda: len(peer.commands) >= seen + 3), "the node stopped commanding"
        n = len(spec.observation_topics)
        assert node.counts["skipped_bad_stamp"] == (n if sec < 0 else 0)
        assert node.counts["skipped_stamp_skew"] == (0 if sec < 0 else n)  # 1970 / 2038: off the node's clock
        assert all(cv.header_stamp_ns(c) >= 0 for c in peer.commands)
    finally:
        _teardown(node, peer, ex)


@pytest.fixture(scope="module")
def onnx_policy_path(policy_path, tmp_path_factory):
    """The tiny run's policy as ONNX (`fdq-export RUN --format onnx`)."""
    from fdq_core.cli import export_main

    out = tmp_path_factory.mktemp("onnx") / "policy.onnx"
    assert export_main([str(policy_path.parent), "--format", "onnx", "--out", str(out)]) == 0
    return out


def test_serves_an_onnx_policy_with_the_pt2s_commands(ros_context, spec, policy_path, onnx_policy_path):
    """`-p policy:=run/policy.onnx`: onnxruntime (auto's only choice for an .onnx), the embedded spec,
    the .pt2's commands to float32 rounding."""
    from fdq_core.inference import LoadedPolicy

    ref = LoadedPolicy(policy_path)
    node, peer, ex = _setup(ros_context, spec, onnx_policy_path)
    try:
        assert node.policy.backend == "onnxruntime" and node.spec.fingerprint() == spec.fingerprint()
        for k in range(3):
            obs = _random_obs(spec, k) * (1 if k < 2 else 50)  # the last one far out of range
            peer.publish(obs, (k + 1) * DT)
            assert spin_until(ex, lambda k=k: len(peer.commands) == k + 1), f"no command for observation {k}"
            np.testing.assert_allclose(cv.command_to_array(peer.commands[-1], spec), ref(obs.astype(np.float32)),
                                       rtol=1e-5, atol=1e-5)
        assert spin_until(ex, lambda: len(peer.diagnostics) > 0, 3.0), "no /diagnostics"
        status, values = peer.last_status()
        assert status.message == "commanding" and values["inference_backend"] == "onnxruntime"
    finally:
        _teardown(node, peer, ex)


def test_console_script_exits_2_on_a_damaged_onnx_policy(onnx_policy_path, tmp_path):
    data = bytearray(onnx_policy_path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the weights
    bad = tmp_path / "policy.onnx"
    bad.write_bytes(bytes(data))
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p", f"policy:={bad}"],
                          env=child_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert f"{bad} is damaged" in proc.stderr and "Traceback" not in proc.stderr
    assert len([line for line in proc.stderr.splitlines() if "damaged" in line]) == 1
