"""Sim arm + behaviour + recorder over real topics, in one process, without launch."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from bag_check import metadata, read_mcap, read_rosbags

from fdq_ros.nodes.runtime import spin_until
from fdq_ros.spec import codec as cv
from fdq_ros.spec.observation import ObservationReader
from fdq_ros.spec.task_spec import load_task_spec

LOW_DIM_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object-state"]
SEED = 7
HORIZON = 25
LEVELS = [0.1, 2.0]


def _collect(out: Path, **kw):
    from fdq_ros.tools.collect import CollectConfig, collect

    args = dict(task="lift", episodes_per_level=1, levels=LEVELS, seed=SEED, horizon=HORIZON, quiet=True)
    args.update(kw)
    return collect(CollectConfig(out=str(out), **args), domain_id=int(os.environ["ROS_DOMAIN_ID"]))


@pytest.fixture(scope="module")
def lift_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect") / "lift_bag"
    res = _collect(out)
    return res, read_rosbags(out), out


def _plain(obj):
    """A deserialised message as plain Python data, for equality across runs."""
    if hasattr(obj, "__msgtype__") or hasattr(obj, "__dataclass_fields__"):
        return tuple((k, _plain(getattr(obj, k))) for k in obj.__dataclass_fields__ if k != "__msgtype__")
    if isinstance(obj, np.ndarray):
        return tuple(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return tuple(_plain(v) for v in obj)
    return obj


def _by_stamp(msgs):
    return {cv.header_stamp_ns(m): m for _t, m in msgs}


# ------------------------------------------------------------------------------------------


def test_arm_episodes_are_reproducible_on_their_own():
    from fdq_ros.sim.arm import RobosuiteArm

    arm = RobosuiteArm(load_task_spec("lift"), horizon=20, seed=3)
    a = arm.reset(3, 5)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (10, 7))
    traj_a = [arm.step(x).low_dim(LOW_DIM_KEYS) for x in actions]
    arm.reset(3, 6)  # another episode in between must not matter
    arm.step(actions[0])
    b = arm.reset(3, 5)
    traj_b = [arm.step(x).low_dim(LOW_DIM_KEYS) for x in actions]
    np.testing.assert_array_equal(a.obj_pos, b.obj_pos)
    np.testing.assert_array_equal(np.array(traj_a), np.array(traj_b))
    assert not np.array_equal(arm.reset(3, 6).obj_pos, a.obj_pos)
    assert not np.array_equal(arm.reset(4, 5).obj_pos, a.obj_pos)
    # A fresh simulator (same run seed) reproduces episode 5 without running anything before it.
    fresh = RobosuiteArm(load_task_spec("lift"), horizon=20, seed=3)
    c = fresh.reset(3, 5)
    np.testing.assert_array_equal(c.low_dim(LOW_DIM_KEYS), a.low_dim(LOW_DIM_KEYS))
    np.testing.assert_array_equal(fresh.step(actions[0]).low_dim(LOW_DIM_KEYS), traj_a[0])


def test_can_first_observation_is_not_zero():
    from fdq_ros.sim.arm import RobosuiteArm

    arm = RobosuiteArm(load_task_spec("can"), horizon=10)
    s = arm.reset(0, 0)
    assert np.linalg.norm(s.obj_in_eef_pos) > 0.05 and np.linalg.norm(s.obj_in_eef_quat) > 0.5
    assert s.low_dim(LOW_DIM_KEYS).shape == (23,)


def test_short_collection_counts_match_both_readers(lift_run):
    res, (msgs, meta_counts), path = lift_run
    assert len(res.episodes) == 2 and [e["level"] for e in res.episodes] == [0, 1]
    published = res.published
    assert published["/fdq/command"] == res.steps > 0
    for topic, n in published.items():
        assert n > 0
        assert len(msgs[topic]) == n, topic
        assert meta_counts[topic] == n, topic
    info = metadata(path)
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == sum(published.values())
    independent = read_mcap(path)
    assert {t: len(v) for t, v in independent.items()} == published
    a = [m.pose.position.x for m in independent["/fdq/eef_pose"]]
    b = [m.pose.position.x for _t, m in msgs["/fdq/eef_pose"]]
    assert a == b
    assert (path / "episodes.json").is_file()


def test_bag_values_match_the_simulator_state(lift_run):
    """Replay the recorded commands in a fresh env: every recorded state must be what the sim had."""
    from fdq_ros.sim.arm import RobosuiteArm

    res, (msgs, _), _ = lift_run
    spec = load_task_spec("lift")
    ex = ObservationReader(spec)
    state_at = {t: _by_stamp(msgs[t]) for t in ex.topics}
    task_at = _by_stamp(msgs["/fdq/task_state"])
    commands = sorted(msgs["/fdq/command"], key=lambda tm: cv.header_stamp_ns(tm[1]))
    arm = RobosuiteArm(spec, horizon=HORIZON, seed=SEED)
    dt = int(round(1e9 / spec.control_rate_hz))
    checked = 0
    for ep in res.episodes:
        ep_cmds = [m for _t, m in commands
                   if int(cv.extract_signal(task_at[cv.header_stamp_ns(m)], spec.episode)) == ep["episode"]]
        assert len(ep_cmds) == ep["steps"]
        t0 = cv.header_stamp_ns(ep_cmds[0])
        state = arm.reset(SEED, ep["episode"])
        assert cv.extract_signal(task_at[t0], spec.signals["step"]) == 0
        for k, cmd in enumerate(ep_cmds):
            t = cv.header_stamp_ns(cmd)
            assert t == t0 + k * dt
            obs = ex.assemble({topic: state_at[topic][t] for topic in ex.topics})
            np.testing.assert_array_equal(obs, state.low_dim(LOW_DIM_KEYS))
            state = arm.step(cv.command_to_array(cmd, spec))
            checked += 1
        t_end = t0 + len(ep_cmds) * dt
        obs = ex.assemble({topic: state_at[topic][t_end] for topic in ex.topics})
        np.testing.assert_array_equal(obs, state.low_dim(LOW_DIM_KEYS))
        last = task_at[t_end]
        assert cv.extract_signal(last, spec.success) == float(state.success) == float(ep["success"])
        ended = cv.extract_signal(last, spec.signals["terminated"]) + cv.extract_signal(last, spec.signals["truncated"])
        assert ended == 1.0
        assert cv.extract_signal(last, spec.signals["shaped_reward"]) == pytest.approx(state.shaped_reward)
    assert checked == res.steps
    stamps = [cv.header_stamp_ns(m) for _t, m in msgs["/fdq/task_state"]]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_lockstep_runs_with_the_same_seed_are_identical(lift_run, tmp_path):
    res, (msgs, _), _ = lift_run
    res2 = _collect(tmp_path / "again")
    msgs2, _ = read_rosbags(tmp_path / "again")
    assert res2.published == res.published
    for topic in res.published:
        assert [_plain(m) for _t, m in msgs[topic]] == [_plain(m) for _t, m in msgs2[topic]], topic




def _sim_with_commander(ros_context, spec, horizon):
    """A lock-step sim arm and a peer node that publishes commands and collects task states."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from fdq_ros.nodes.sim_arm import SimArmConfig, SimArmNode

    sim = SimArmNode(spec, SimArmConfig(horizon=horizon, wait_for_subscribers=0), context=ros_context)
    peer = Node("peer", context=ros_context)
    pub = peer.create_publisher(JointState, spec.command.topic, sim.qos)
    states = []
    peer.create_subscription(JointState, "/fdq/task_state", states.append, sim.qos)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(peer)
    return sim, peer, pub, states, ex


def test_bad_commands_are_rejected_without_a_crash(ros_context):
    spec = load_task_spec("lift")
    sim, peer, pub, states, ex = _sim_with_commander(ros_context, spec, horizon=50)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1)
        sim.start()
        assert spin_until(ex, lambda: len(states) == 1)
        t = sim.stamp_ns
        good = np.array([0.1, 0, 0, 0, 0, 0, -1])
        bad = [
            cv.make_joint_state(t, ["dx"], [0.1]),                               # wrong length
            cv.make_command(spec, np.full(7, np.nan), t),                        # NaN
            cv.make_command(spec, np.array([np.inf, 0, 0, 0, 0, 0, 0]), t),      # inf
            cv.make_command(spec, good, t + 1),                                  # answers no state
            cv.make_joint_state(t, [*spec.action_names[:-1], "grip"], good),  # an axis the spec lacks
        ]
        for m in bad:
            pub.publish(m)
        assert spin_until(ex, lambda: sim.counts["received"] == len(bad))
        assert sim.counts["rejected"] == 4 and sim.counts["stale"] == 1 and sim.counts["steps"] == 0
        pub.publish(cv.make_command(spec, good * 5, t))  # out of bounds: clipped and applied
        assert spin_until(ex, lambda: sim.counts["steps"] == 1 and len(states) == 2)
        assert sim.counts["clipped"] == 1
        sim.out_of_bounds = "reject"
        pub.publish(cv.make_command(spec, good * 5, sim.stamp_ns))
        pub.publish(cv.make_command(spec, good, sim.stamp_ns))
        assert spin_until(ex, lambda: sim.counts["received"] == len(bad) + 3 and len(states) == 3)
        assert sim.counts["rejected"] == 5 and sim.counts["steps"] == 2
        assert cv.extract_signal(states[-1], spec.signals["step"]) == 2.0
    finally:
        ex.shutdown()
        sim.destroy_node()
        peer.destroy_node()


def test_a_command_answering_an_episodes_last_state_is_not_stale(ros_context):
    """The policy answers every state, the last one of an episode too; that answer arrives after the
    reset. It is counted apart (after_end), while a command for a state that never ended stays stale."""
    spec = load_task_spec("lift")
    sim, peer, pub, states, ex = _sim_with_commander(ros_context, spec, horizon=2)
    zero = np.zeros(7)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1)
        sim.start()
        assert spin_until(ex, lambda: len(states) == 1)
        for n in (2, 3):  # two steps: the second ends the episode (horizon 2) and the sim resets
            pub.publish(cv.make_command(spec, zero, sim.stamp_ns))
            assert spin_until(ex, lambda n=n: sim.counts["steps"] == n - 1 and len(states) >= n)
        assert spin_until(ex, lambda: len(states) == 4)  # the last state, then the next episode's first
        last_stamp = cv.header_stamp_ns(states[2])
        assert cv.extract_signal(states[2], spec.signals["truncated"]) == 1.0
        pub.publish(cv.make_command(spec, zero, last_stamp))       # answers the ended episode's last state
        pub.publish(cv.make_command(spec, zero, last_stamp - 1))   # answers no state at all
        assert spin_until(ex, lambda: sim.counts["received"] == 4)
        assert sim.counts["after_end"] == 1 and sim.counts["stale"] == 1 and sim.counts["steps"] == 2
    finally:
        ex.shutdown()
        sim.destroy_node()
        peer.destroy_node()


def test_realtime_mode_and_reset_service(ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from fdq_ros.nodes.sim_arm import SimArmNode
    from fdq_ros.sim.arm import RESET_SERVICE

    spec = load_task_spec("lift")
    sim = SimArmNode(spec, context=ros_context, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("control_rate_hz", value=50),  # an int: accepted
        Parameter("horizon", value=400), Parameter("wait_for_subscribers", value=0), Parameter("seed", value=3)])
    assert sim.arm.control_rate_hz == 50.0
    peer = Node("peer", context=ros_context)
    states = []
    peer.create_subscription(JointState, "/fdq/task_state", states.append, sim.qos)
    client = peer.create_client(Trigger, RESET_SERVICE)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(peer)
    try:
        assert spin_until(ex, lambda: client.service_is_ready())
        assert not sim.started
        fut = client.call_async(Trigger.Request())
        assert spin_until(ex, fut.done)
        assert fut.result().success and "episode 0" in fut.result().message
        # No command at all: the timer keeps stepping with the safe command.
        assert spin_until(ex, lambda: sim.counts["steps"] >= 5)
        assert sim.counts["received"] == 0
        fut = client.call_async(Trigger.Request())
        assert spin_until(ex, fut.done) and "episode 1" in fut.result().message
        assert spin_until(ex, lambda: any(cv.extract_signal(m, spec.episode) == 1.0 for m in states))
        first = next(m for m in states if cv.extract_signal(m, spec.episode) == 1.0)
        assert cv.extract_signal(first, spec.signals["step"]) == 0.0
    finally:
        ex.shutdown()
        sim.destroy_node()
        peer.destroy_node()


def test_sim_refuses_a_spec_it_cannot_serve(ros_context, tmp_path):
    import yaml

    from fdq_ros.nodes.sim_arm import SimArmNode
    from fdq_ros.spec.task_spec import parse_task_spec

    data = load_task_spec("lift").to_dict()
    data["observation"][0]["topic"] = "/elsewhere/eef_pose"
    spec = parse_task_spec(yaml.safe_load(yaml.safe_dump(data)), source="moved.yaml")
    with pytest.raises(ValueError, match="/elsewhere/eef_pose.*not published by the sim arm"):
        SimArmNode(spec, context=ros_context)


def test_sim_starts_once_a_controller_and_the_listeners_are_up(ros_context):
    """Run as a program, the sim waited for a listener on every state topic, /fdq/task_state included,
    which a policy node never subscribes to: sim arm and policy alone never started. Now: every
    observation topic listened to, every command topic published, and the graph unchanged for
    start_settle_s; the first state then reaches every listener."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from fdq_ros.nodes.sim_arm import SimArmConfig, SimArmNode

    spec = load_task_spec("lift")
    sim = SimArmNode(spec, SimArmConfig(start_settle_s=0.3), context=ros_context)  # wait_for_subscribers: 1
    peer = Node("peer", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(peer)
    got = []
    try:
        spin_until(ex, lambda: False, timeout_s=0.5)
        assert not sim.started  # nobody listens yet
        for t in spec.observation_topics:  # what a policy node reads: not /fdq/task_state, not /clock
            peer.create_subscription(cv.message_class(spec.topics()[t]), t, got.append, sim.qos)
        spin_until(ex, lambda: False, timeout_s=1.0)
        assert not sim.started and not got  # listeners, but no controller: a first state would go unanswered
        peer.create_publisher(JointState, spec.command.topic, sim.qos)
        assert spin_until(ex, lambda: sim.started and len(got) == len(spec.observation_topics))
        assert {cv.header_stamp_ns(m) for m in got} == {sim.stamp_ns}
    finally:
        ex.shutdown()
        sim.destroy_node()
        peer.destroy_node()


@pytest.mark.parametrize("sim_first", [True, False])
def test_sim_arm_and_policy_node_as_two_programs_run_the_loop(policy_path, sim_first):
    """`ros2 run fdq_ros sim_arm` and `ros2 run fdq_ros policy` in two terminals, in either order: the
    loop runs its episodes and the sim arm ends; the policy node stops on SIGINT with exit 0."""
    import signal
    import subprocess
    import sys
    import time

    from fdq_ros.nodes.runtime import child_env

    sim = [sys.executable, "-m", "fdq_ros.nodes.sim_arm", "--ros-args", "-p", "task:=lift", "-p", "max_episodes:=1",
           "-p", "horizon:=6", "-p", "start_settle_s:=0.5"]
    policy = [sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p", f"policy:={policy_path}"]
    first, second = (sim, policy) if sim_first else (policy, sim)
    procs = [subprocess.Popen(first, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    time.sleep(2.0)  # the second started a while after the first, as by hand
    procs.append(subprocess.Popen(second, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True))
    sim_proc, policy_proc = procs if sim_first else procs[::-1]
    try:
        sim_out, _ = sim_proc.communicate(timeout=180)
        policy_proc.send_signal(signal.SIGINT)
        policy_out, _ = policy_proc.communicate(timeout=60)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    assert sim_proc.returncode == 0, sim_out
    assert "sim_arm: 1 episodes done" in sim_out, sim_out
    assert policy_proc.returncode == 0, policy_out


def test_the_console_node_ends_once_max_episodes_are_done(ros_context):
    """`sim_arm -p max_episodes:=2` finished its episodes, then idled until killed; now it exits 0."""
    import subprocess
    import sys

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    from fdq_ros.nodes.runtime import child_env
    from fdq_ros.sim.arm import RESET_SERVICE

    proc = subprocess.Popen(
        [sys.executable, "-m", "fdq_ros.nodes.sim_arm", "--ros-args", "-p", "task:=lift", "-p", "mode:=realtime",
         "-p", "max_episodes:=2", "-p", "horizon:=5", "-p", "wait_for_subscribers:=0"],
        env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peer = Node("starter", context=ros_context)
    client = peer.create_client(Trigger, RESET_SERVICE)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer)
    try:
        assert spin_until(ex, client.service_is_ready, 120.0), "the sim arm's reset service never appeared"
        fut = client.call_async(Trigger.Request())
        assert spin_until(ex, fut.done, 60.0) and fut.result().success
        _, stderr = proc.communicate(timeout=120)
    finally:
        ex.shutdown()
        peer.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "sim_arm: 2 episodes done (0 successes)" in stderr
