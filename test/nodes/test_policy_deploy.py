"""The policy node on a real cell's terms: command stamps from the node's clock, header stamps judged
against it, settings fixed while it runs, per-part safe commands, lock-step that cannot happen, sim
time without /clock, the control rate, bad parameters (one line, exit 2)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from policy_helpers import setup_policy_node as _setup
from policy_helpers import teardown_policy_node as _teardown

from fdq_ros.nodes.runtime import child_env, spin_until
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import load_task_spec


def _obs(spec, seed=0):
    return np.random.default_rng(seed).normal(size=spec.obs_dim)


def _now(node) -> int:
    return node.get_clock().now().nanoseconds


def test_timer_commands_carry_the_nodes_clock_not_the_observation_stamp(ros_context, spec, policy_path):
    """Before: the command carried the newest observation stamp (a servo ages a command by now - stamp)."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer")
    try:
        obs_stamp = _now(node) - 100_000_000  # 0.1 s old: within max_stamp_skew_s, within stale_timeout_s
        peer.publish(_obs(spec), obs_stamp)
        assert spin_until(ex, lambda: len(peer.commands) >= 2), "timer mode never commanded"
        stamps = [cv.header_stamp_ns(c) for c in peer.commands]
        assert all(s >= obs_stamp + 100_000_000 for s in stamps), (stamps, obs_stamp)
        assert len(set(stamps)) == len(stamps)
    finally:
        _teardown(node, peer, ex)


@pytest.mark.parametrize("offset_s", [60.0, -3600.0], ids=["future", "past"])
def test_timer_refuses_header_stamps_off_the_nodes_clock(ros_context, spec, policy_path, offset_s):
    """A stamp further than alignment.max_stamp_skew_s from the node's clock: skipped, counted, WARN."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=5.0)
    try:
        for k in range(5):
            peer.publish(_obs(spec, k), _now(node) + int(offset_s * 1e9))
            spin_until(ex, lambda: False, 0.1)
        n = len(spec.observation_topics)
        assert spin_until(ex, lambda: node.counts["skipped_stamp_skew"] == 5 * n, 5.0), node.counts
        assert peer.commands == []
        assert spin_until(ex, lambda: any(d.status[0].level == b"\x01" and "off the node's clock" in d.status[0].message
                                          for d in peer.diagnostics), 3.0)
        peer.publish(_obs(spec), _now(node))  # a believable stamp: commanded again
        assert spin_until(ex, lambda: len(peer.commands) >= 1)
    finally:
        _teardown(node, peer, ex)


def test_timer_a_frozen_header_stamp_goes_stale(ros_context, spec, policy_path):
    """Before: a tracker republishing one stamp was fresh forever (ages counted from receive time)."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=0.3)
    try:
        frozen = _now(node)
        peer.publish(_obs(spec), frozen)
        assert spin_until(ex, lambda: len(peer.commands) >= 1)

        def republish() -> bool:
            peer.publish(_obs(spec), frozen)
            return node.stale

        assert spin_until(ex, republish, 10.0, step_s=0.05), "a frozen stamp never went stale"
    finally:
        _teardown(node, peer, ex)


def test_runtime_parameter_changes_are_refused_with_a_reason(ros_context, spec, policy_path):
    from rclpy.parameter import Parameter

    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer")
    try:
        for name, value in [("on_stale", "safe_command"), ("stale_timeout_s", 2.0), ("mode", "lockstep")]:
            [result] = node.set_parameters([Parameter(name, value=value)])
            assert not result.successful and "read at start only" in result.reason, (name, result)
        assert node.get_parameter("on_stale").value == "stop" and node.on_stale == "stop"
        assert node.get_parameter("mode").value == "timer"
    finally:
        _teardown(node, peer, ex)


def test_parts_without_a_safe_command_hold_and_velocity_parts_stop():
    from fdq_ros.nodes.policy_guard import SafeCommand, explicit_safe_parts

    cell = load_task_spec("cell_lift")  # arm TwistStamped + gripper Float64, neither with a safe_command
    assert explicit_safe_parts(cell) == [False, False]
    safe = SafeCommand(cell)
    assert safe.held_parts == ["gripper"] and safe.zero_parts == ["arm"]
    np.testing.assert_array_equal(safe.command(), np.zeros(7))  # nothing sent yet: the spec's values
    assert safe.ready() == [True, False]  # ... of which the gripper sends none (0 would be a position)
    safe.sent(np.array([0.5, -0.2, 0.1, 0.0, 0.3, 0.0, 0.9]))  # a closed gripper holding the cube
    np.testing.assert_array_equal(safe.command(), [0, 0, 0, 0, 0, 0, 0.9])
    assert safe.ready() == [True, True]
    assert "gripper" in safe.startup_warning() and "arm" in safe.startup_warning()
    lift = SafeCommand(load_task_spec("lift"))  # an explicit safe_command: sent as it is
    lift.sent(np.full(7, 0.7))
    np.testing.assert_array_equal(lift.command(), lift.safe)
    assert lift.startup_warning() is None


def test_lockstep_doubts_name_topics_that_cannot_share_a_stamp(spec):
    from fdq_ros.nodes.policy_guard import lockstep_doubts

    doubts = lockstep_doubts(load_task_spec("cell_lift"))
    assert any("/tracker/object_pose" in d for d in doubts) and any("/joint_states" in d for d in doubts)
    assert lockstep_doubts(spec) == []


def test_lockstep_without_a_shared_stamp_reports_waiting_not_commanding(ros_context, spec, policy_path):
    """Before: every topic delivered, none shared a stamp, and /diagnostics said OK "commanding"."""
    node, peer, ex = _setup(ros_context, spec, policy_path, stale_timeout_s=0.3)
    topics = list(spec.observation_topics)
    try:
        for k in range(8):  # one topic's stamps (odd) never those of the others (even)
            peer.publish(_obs(spec, k), 2 * (k + 1) * 50_000_000, only=topics[1:])
            peer.publish(_obs(spec, k), (2 * k + 1) * 50_000_000, only=topics[:1])
            spin_until(ex, lambda: False, 0.1)
        assert spin_until(ex, lambda: peer.diagnostics and "waiting for a complete stamp" in peer.last_status()[0].message,
                          3.0), [d.status[0].message for d in peer.diagnostics]
        assert peer.last_status()[0].level == b"\x01" and peer.commands == []
    finally:
        _teardown(node, peer, ex)


def test_use_sim_time_without_clock_warns(ros_context, spec, policy_path):
    from rclpy.parameter import Parameter

    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer",
                            overrides=[Parameter("use_sim_time", value=True)])
    try:
        assert spin_until(ex, lambda: node.no_clock and peer.diagnostics, 5.0), "no warning without /clock"
        status, _ = peer.last_status()
        assert status.level == b"\x01" and "no /clock" in status.message
    finally:
        _teardown(node, peer, ex)


def test_a_control_rate_other_than_the_policys_is_refused(ros_context, spec, policy_path):
    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    with pytest.raises(ValueError, match=r"control_rate_hz 50 but the policy was trained at 20 Hz"):
        PolicyNode(config=PolicyNodeConfig(policy=str(policy_path), mode="timer", control_rate_hz=50.0),
                   context=ros_context)


def _run_policy(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", *args], env=child_env(),
                          cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("case", ["float_for_int", "params_file_float_for_int", "missing_params_file", "rate",
                                  "negative_threads"])
def test_bad_parameters_are_one_line_and_exit_2(policy_path, tmp_path, case):
    """Before: rclpy's InvalidParameterTypeException / RCLError tracebacks, exit 1; the rate accepted."""
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"policy": {"ros__parameters": {"policy": str(policy_path), "num_threads": 1.0}}}))
    args = {"float_for_int": ["-p", f"policy:={policy_path}", "-p", "qos_depth:=2.5"],
            "params_file_float_for_int": ["--params-file", str(params)],
            "missing_params_file": ["--params-file", str(tmp_path / "nope.yaml")],
            "rate": ["-p", f"policy:={policy_path}", "-p", "control_rate_hz:=50"],
            "negative_threads": ["-p", f"policy:={policy_path}", "-p", "num_threads:=-3"]}[case]
    proc = _run_policy(*args, cwd=tmp_path)
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 2, out
    assert "Traceback" not in out and len(proc.stderr.strip().splitlines()) == 1, out


def test_a_holding_part_sends_nothing_before_its_first_command(ros_context, monkeypatch):
    """Before: deactivating (or going stale) before any command drove a holding part to the parser's 0.0
    filler (a probe's 6-joint position arm went to the zero pose); now only the parts with a safe
    command of their own (here the arm's velocity zero) are published, and the gripper after it sent one."""
    from real_cell import RecordingPolicy

    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    cell = load_task_spec("cell_lift")
    node = PolicyNode(cell, policy=RecordingPolicy(cell), context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    sent: dict[int, list] = {0: [], 1: []}

    class Recorder:
        def __init__(self, k: int) -> None:
            self.k = k

        def publish(self, msg) -> None:
            sent[self.k].append(msg)

    try:
        node.commands._out = [(k, axes, build, Recorder(k)) for k, axes, build, _pub in node.commands._out]
        node._publish_safe()
        assert (len(sent[0]), len(sent[1])) == (1, 0) and node.counts["safe_commands"] == 1
        node.safe.sent(np.array([0.1, 0, 0, 0, 0, 0, 0.9]))  # the policy's command: the gripper closed
        node._publish_safe()
        assert (len(sent[0]), len(sent[1])) == (2, 1)
        assert sent[1][0].data == pytest.approx(0.9)
    finally:
        node.destroy_node()


def test_timer_keeps_the_newer_of_two_messages_that_arrive_out_of_order(ros_context, spec, policy_path):
    """Before: a message stamped 40 ms before the held one, arriving after it, replaced it (and aged the
    topic from its older stamp); the converter holds the newest stamp at or before each step."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=5.0)
    try:
        now = _now(node)
        newer, older = _obs(spec, 1), _obs(spec, 2)
        peer.publish(newer, now)
        n = len(spec.observation_topics)
        assert spin_until(ex, lambda: node.counts["observations"] >= n)
        peer.publish(older, now - 40_000_000)
        assert spin_until(ex, lambda: node.counts["skipped_out_of_order"] == n), node.counts
        np.testing.assert_allclose(node.observation(), newer, rtol=1e-6)
    finally:
        _teardown(node, peer, ex)


def test_a_value_beyond_float32_is_skipped_as_non_finite(ros_context, spec, policy_path):
    """Before: 1e39 passed the check, became inf in the float32 input and was blamed on the policy."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="timer", stale_timeout_s=5.0)
    try:
        obs = _obs(spec)
        obs[0] = 1e39
        peer.publish(obs, _now(node))
        assert spin_until(ex, lambda: node.counts["skipped_nonfinite"] >= 1), node.counts
        assert node.counts["dropped_nonfinite_actions"] == 0 and peer.commands == []
    finally:
        _teardown(node, peer, ex)


def test_lockstep_on_a_driver_faster_than_the_control_rate_commands_at_the_control_rate(ros_context, spec,
                                                                                        policy_path):
    """Before: every complete stamp of a 100 Hz driver was answered, 100 commands a second for a 20 Hz
    policy; stamps sooner than 0.9 of a period after the last answered one are now skipped and counted."""
    node, peer, ex = _setup(ros_context, spec, policy_path, mode="lockstep")
    try:
        period_ns = round(1e9 / spec.control_rate_hz)
        t0 = _now(node)
        ticks = 5 * 10  # 5 control periods at 10 stamps each
        for i in range(ticks):
            peer.publish(_obs(spec, i), t0 + i * period_ns // 10)
            spin_until(ex, lambda: False, 0.01)
        assert spin_until(ex, lambda: node.counts["commands"] + node.counts["skipped_too_soon"] >= ticks, 5.0), node.counts
        answered = len(range(0, ticks, 9))  # every 9th stamp: 0.9 of a period after the last answered one
        assert node.counts["commands"] == answered and node.counts["skipped_too_soon"] == ticks - answered
    finally:
        _teardown(node, peer, ex)
