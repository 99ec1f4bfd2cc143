"""The sim arm's cell profile (fdq_ros/nodes/sim_cell.py, issue 37): a 100 Hz driver, a 15 Hz tracker
40 ms late, /task/done once, the arm (TwistStamped) and the gripper (Float64) commanded on topics of
their own, one bag per episode; and the data it gives is exact: every converted step is the command
the cell executed next, from the observation the controller saw, terminal where the cell said success.

Toy budgets: short episodes, one collection shared by the module (its own context, closed before
the tests read what it left), one fresh context per live test.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from fdq_ros.nodes.sim_cell import CLOCK, DONE, EEF_POSE, JOINT_STATES, TRACKER
from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import load_task_spec

ARM, GRIPPER = "/servo_node/delta_twist_cmds", "/gripper/command"
HORIZON = 60


@pytest.fixture(scope="module")
def cell_spec():
    return load_task_spec("cell_lift")


@pytest.fixture(scope="module")
def collected(cell_spec, tmp_path_factory):
    """fdq-collect in the cell profile, 2 episodes of 60 steps (seed 1, episodes 100 and 101: sigma 0.1
    succeeds, sigma 2.0 runs to the horizon), with the cell's executed log and what the controller saw."""
    from fdq_ros.tools.collect import CollectConfig, collect_cell

    out = tmp_path_factory.mktemp("cell") / "bags"
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []  # (stamp, observation, action) per command sent
    nodes: dict[str, object] = {}

    def watch(sim, controller, recorder):
        sim.record_executed = True
        nodes["sim"] = sim
        publish = controller.commands.publish

        def logged(action, stamp):
            seen.append((stamp, controller.policy.obs.copy(), np.array(action)))
            publish(action, stamp)

        controller.commands.publish = logged

    config = CollectConfig(out=str(out), task="cell_lift", episodes_per_level=1, levels=[0.1, 2.0], seed=1,
                           first_episode=100, horizon=HORIZON, quiet=True, index=False)
    result = collect_cell(config, cell_spec, domain_id=int(os.environ["ROS_DOMAIN_ID"]), watch=watch)
    return result, nodes["sim"], seen


@pytest.fixture(scope="module")
def converted(collected, cell_spec, tmp_path_factory):
    from fdq_ros.convert.converter import convert_bags

    result = collected[0]
    out = tmp_path_factory.mktemp("cell_data") / "cell.hdf5"
    report = convert_bags([result.path], cell_spec, out)
    with h5py.File(out, "r") as f:
        data = {k: f[k][:] for k in ("observations", "actions", "terminals", "timeouts", "stamps_ns")}
    return report, data


def test_rates_per_topic(collected):
    """Per tick one joint state, eef pose and clock; the tracker at 15 Hz less its drops; one command per
    step (plus the answer to each episode's final state); one /task/done per success."""
    result, sim, _seen = collected
    ticks = sim.tick - 1
    pub = sim.published
    assert pub[JOINT_STATES] == pub[EEF_POSE] == pub[CLOCK] == ticks
    seconds = ticks * sim.tick_ns / 1e9
    captures = sim.counts["tracker_frames"] + sim.counts["tracker_dropped"]
    assert abs(captures / seconds - 15.0) < 1.5
    assert 0 < sim.counts["tracker_dropped"] < 0.15 * captures
    assert sim.counts["tracker_frames"] - 1 <= pub[TRACKER] <= sim.counts["tracker_frames"]  # one may be in flight
    assert pub[DONE] == sim.successes == 1
    steps = sum(e["steps"] for e in result.episodes)
    assert sim.counts["steps"] == sim.counts["applied"] == steps
    assert result.recorded[ARM] == result.recorded[GRIPPER] == steps + len(result.episodes)
    assert sim.counts["late"] == sim.counts["held"] == sim.counts["ignored"] == 0
    assert result.recorded[JOINT_STATES] == ticks  # the recorder lost nothing


def test_one_bag_per_episode_split_at_the_resets(collected):
    """Each episode's bag holds the stamped messages from its reset to the next one, and its commands."""
    from rosbags.highlevel import AnyReader

    result, sim, _seen = collected
    bags = sorted(p for p in result.path.iterdir() if p.is_dir())
    assert [b.name for b in bags] == ["episode_000100", "episode_000101"]
    ends = [e["end_ns"] for e in result.episodes]
    starts = [None] * len(bags)
    for k, bag in enumerate(bags):
        with AnyReader([bag]) as reader:
            stamps = {c.topic: [] for c in reader.connections}
            for conn, _t, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                if hasattr(msg, "header"):
                    stamps[conn.topic].append(cv.header_stamp_ns(msg))
        starts[k] = min(stamps[JOINT_STATES])
        assert max(stamps[JOINT_STATES]) <= ends[k] < starts[k] + (HORIZON + 2) * 50_000_000
        assert min(stamps[TRACKER]) == starts[k]  # the first frame: at the reset, never dropped
        assert len(stamps[ARM]) == result.episodes[k]["steps"] + 1  # + the answer to the final state
        assert starts[k] < min(stamps[ARM]) and max(stamps[ARM]) == ends[k]
    assert ends[0] < starts[1]


def test_converted_steps_are_exactly_what_the_cell_executed(collected, converted):
    """Stamp by stamp: the dataset's action is the command the cell executed from that instant (float32),
    its observation what the controller saw; no step was never executed; terminal where the cell said
    success, at that episode's last step."""
    result, sim, seen = collected
    report, data = converted
    executed = {e.stamp_ns: e for e in sim.executed}
    assert None not in executed and len(executed) == len(sim.executed) == sim.counts["steps"]
    stamps = [int(s) for s in data["stamps_ns"]]
    assert set(stamps) == set(executed)  # every executed step is in the data, and nothing else
    for row, stamp in enumerate(stamps):
        np.testing.assert_array_equal(data["actions"][row], executed[stamp].action.astype(np.float32))
    observed = {s: obs for s, obs, _a in seen}
    for row, stamp in enumerate(stamps):
        np.testing.assert_array_equal(data["observations"][row], observed[stamp].astype(np.float32))
    last = {}
    for e in sim.executed:
        last[e.episode] = e.stamp_ns
    success = {e["episode"]: e["success"] for e in result.episodes}
    terminal = {stamps[row] for row in np.flatnonzero(data["terminals"])}
    assert terminal == {last[ep] for ep, ok in success.items() if ok}
    assert sum(success.values()) == 1 and report.successes == 1


def _rig(ros_context, spec, **config):
    """A cell in lock-step and a test node answering each /clock with the command parts it is told to send."""
    from geometry_msgs.msg import TwistStamped
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from fdq_ros.nodes.runtime import NodeGraph
    from fdq_ros.nodes.sim_arm import SimArmConfig
    from fdq_ros.nodes.sim_cell import SimCellNode

    graph = NodeGraph(context=ros_context)
    sim = graph.add(SimCellNode(spec, SimArmConfig(task="cell_lift", mode="lockstep", wait_for_subscribers=0, seed=3,
                                                   profile="cell", horizon=400, **config), context=ros_context))
    peer = graph.add(Node("cell_peer", context=ros_context))
    arm_pub = peer.create_publisher(TwistStamped, ARM, 100)
    grip_pub = peer.create_publisher(Float64, GRIPPER, 100)
    send = {"arm": np.zeros(6), "gripper": None, "on": True, "phase": None}

    def answer(msg):
        stamp = cv.stamp_to_ns(msg.clock)
        if not send["on"] or (send["phase"] is not None and stamp // sim.tick_ns % sim.tps != send["phase"]):
            return
        if send["gripper"] is not None:
            grip_pub.publish(Float64(data=float(send["gripper"])))
        twist = TwistStamped()
        twist.header.stamp = cv.ns_to_stamp(stamp)
        twist.twist.linear.x, twist.twist.linear.y, twist.twist.linear.z = map(float, send["arm"][:3])
        arm_pub.publish(twist)

    peer.create_subscription(Clock, CLOCK, answer, 100)
    assert graph.spin_until(lambda: arm_pub.get_subscription_count() and grip_pub.get_subscription_count()
                            and sim._pubs[CLOCK].get_subscription_count(), 20.0)
    return graph, sim, send


def test_each_part_moves_its_own_joints(ros_context, cell_spec):
    """The gripper part closes the fingers and leaves the hand where it is; the arm part lifts the hand."""
    graph, sim, send = _rig(ros_context, cell_spec)
    try:
        sim.start()
        assert graph.spin_until(lambda: sim.state is not None, 10.0)
        fingers0, eef0 = sim.state.joint_pos[7:9].copy(), sim.state.eef_pos.copy()
        send["gripper"] = 1.0  # close; the arm part zero
        assert graph.spin_until(lambda: sim.counts["steps"] >= 8, 30.0)
        fingers1, eef1 = sim.state.joint_pos[7:9].copy(), sim.state.eef_pos.copy()
        assert np.abs(fingers1 - fingers0).min() > 0.005
        assert np.linalg.norm(eef1 - eef0) < 0.01
        send["arm"] = np.array([0.0, 0.0, 1.0, 0, 0, 0])  # up; the gripper stays closed
        n = sim.counts["steps"]
        assert graph.spin_until(lambda: sim.counts["steps"] >= n + 8, 30.0)
        assert sim.state.eef_pos[2] - eef1[2] > 0.02
        assert np.abs(sim.state.joint_pos[7:9] - fingers1).max() < 0.005
    finally:
        graph.close()


def test_a_missing_part_refuses_the_step_and_a_missing_command_holds_it(ros_context, cell_spec):
    """Arm messages without any gripper message are refused: sim time runs on, nothing is executed. Once
    both parts come, steps run; an instant without a command holds the last one (after stale_command_s)."""
    graph, sim, send = _rig(ros_context, cell_spec, stale_command_s=0.2)
    try:
        sim.start()
        assert graph.spin_until(lambda: sim.counts["rejected"] >= 5, 20.0)
        assert sim.counts["steps"] == 0 and sim.tick > 5
        send["gripper"] = -1.0
        assert graph.spin_until(lambda: sim.counts["applied"] >= 3, 20.0)
        send["on"] = False  # the controller falls silent
        assert graph.spin_until(lambda: sim.counts["held"] >= 2, 20.0)
        assert sim.counts["late"] >= 2
        send["on"] = True
        n = sim.counts["applied"]
        assert graph.spin_until(lambda: sim.counts["applied"] >= n + 3, 20.0)
    finally:
        graph.close()


def test_the_control_instants_are_the_controllers(ros_context, cell_spec):
    """A controller on any phase of the driver's ticks (here 20 ms past the 50 ms grid): every step runs
    from the instant its command answers, none waits for a command that never comes, and each step's
    result is what the controller reads at its next instant."""
    graph, sim, send = _rig(ros_context, cell_spec)
    try:
        send["gripper"], send["phase"] = 1.0, 2
        sim.record_executed = True
        sim.start()
        assert graph.spin_until(lambda: sim.counts["applied"] >= 6, 30.0)
        stamps = [e.stamp_ns for e in sim.executed]
        assert all(s is not None and s // sim.tick_ns % sim.tps == 2 for s in stamps)
        assert np.diff(stamps).tolist() == [50_000_000] * (len(stamps) - 1)
        assert sim.phase == 2 and sim.counts["late"] == sim.counts["held"] == 0
    finally:
        graph.close()


def test_the_cell_profile_is_chosen_by_the_spec(cell_spec):
    from fdq_ros.nodes.sim_arm import uses_cell_profile

    assert uses_cell_profile(cell_spec, None)
    assert not uses_cell_profile(load_task_spec("lift"), None)
    assert Path(cell_spec.source).name == "cell_lift.yaml"


def test_fdq_evaluate_deploys_a_policy_over_the_split_topics(cell_spec, tmp_path):
    """`fdq-evaluate --policy P --task cell_lift --episodes N`: the policy node publishes both parts, the
    cell executes them, the episodes are the cell's own results."""
    import json

    from policy_helpers import train_tiny_policy

    from fdq_ros.tools.evaluate import main

    policy = train_tiny_policy(cell_spec, tmp_path / "policy")
    out = tmp_path / "eval"
    assert main(["--policy", str(policy), "--task", "cell_lift", "--episodes", "2", "--horizon", "12",
                 "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "eval_info.json").read_text())
    assert info["profile"] == "cell" and [e["episode"] for e in info["per_episode"]] == [0, 1]
    assert all(e["length"] == 12 or e["success"] for e in info["per_episode"])
    counts = info["sim_counts"]
    assert counts["steps"] == info["aggregated"]["steps"] == sum(e["length"] for e in info["per_episode"])
    assert counts["applied"] == counts["steps"] and counts["late"] == 0
    assert int(info["policy_diagnostics"]["commands"]) >= counts["steps"]  # (+ the final states' answers)


def test_the_cell_job_reads_the_draft_roles_and_keeps_make_mains_budget(cell_spec, tmp_path):
    """fdq_experiments/cell_job.py: the draft's roles are compared with the spec's, part by part; the runs
    get make main's budget on the shipped folder's five parts."""
    import yaml

    from fdq_experiments.cell_job import PARTS, CellConfig, compare_roles
    from fdq_experiments.main_job import MainConfig

    draft = {"command": [{"topic": ARM, "type": "geometry_msgs/msg/TwistStamped"},
                         {"topic": GRIPPER, "type": "std_msgs/msg/Float64"}],
             "success": {"topic": DONE}, "episode": {"source": "bag"}, "env": {"suite": "none"},
             "observation": [{"topic": JOINT_STATES}, {"topic": TRACKER}]}
    (tmp_path / "draft.yaml").write_text(yaml.safe_dump(draft))
    roles = compare_roles(tmp_path / "draft.yaml", cell_spec)
    assert roles["command_parts"]["same"] and roles["success"]["same"] and roles["episode_source"]["same"]
    draft["command"].reverse()
    (tmp_path / "draft.yaml").write_text(yaml.safe_dump(draft))
    assert not compare_roles(tmp_path / "draft.yaml", cell_spec)["command_parts"]["same"]
    mc = CellConfig(bags=str(tmp_path)).main_config()
    ref = MainConfig()
    assert (mc.steps, mc.pretrain_rate, mc.seed, mc.episodes, mc.eval_seed, mc.algo) == \
        (ref.steps, ref.pretrain_rate, ref.seed, ref.episodes, ref.eval_seed, ref.algo)
    assert [Path(b).name for b in mc.bags] == [p[0] for p in PARTS] and mc.task == "cell_lift"
