"""Recorder: raw CDR into rosbag2 MCAP, QoS matching, SIGTERM leaves a valid bag, bad output paths."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_check import metadata, read_mcap, read_rosbags

from fdq_ros.nodes.runtime import child_env, spin_until
from fdq_ros.spec import codec as cv

REPO = Path(__file__).resolve().parents[2]




def test_recorder_writes_what_was_published_with_matching_qos(ros_context, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from fdq_ros.nodes.recorder import RecorderConfig, RecorderNode

    peer = Node("peer", context=ros_context)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pose_pub = peer.create_publisher(PoseStamped, "/fdq/eef_pose", reliable)
    js_pub = peer.create_publisher(JointState, "/fdq/joint_states", best_effort)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer)
    assert spin_until(ex, lambda: peer.count_publishers("/fdq/joint_states") == 1)
    rec = RecorderNode(config=RecorderConfig(task="lift", out=str(tmp_path / "bag")), context=ros_context)
    ex.add_node(rec)
    try:
        assert rec._qos["/fdq/joint_states"].reliability == ReliabilityPolicy.BEST_EFFORT
        assert rec._qos["/fdq/eef_pose"].reliability == ReliabilityPolicy.RELIABLE
        assert spin_until(ex, lambda: pose_pub.get_subscription_count() == 1 and js_pub.get_subscription_count() == 1)
        n = 40
        for k in range(n):
            pose_pub.publish(cv.make_pose_stamped((k + 1) * 50_000_000, "world", [k, 0, 0], [0, 0, 0, 1]))
            js_pub.publish(cv.make_joint_state((k + 1) * 50_000_000, ["a"], [float(k)]))
            ex.spin_once(timeout_sec=0.0)
        assert spin_until(ex, lambda: rec.counts["/fdq/eef_pose"] == n, timeout_s=20)
        spin_until(ex, lambda: rec.counts["/fdq/joint_states"] == n, timeout_s=5)
    finally:
        ex.remove_node(rec)
        rec.destroy_node()  # closes the bag
        ex.shutdown()
        peer.destroy_node()
    msgs, counts = read_rosbags(tmp_path / "bag")
    assert counts["/fdq/eef_pose"] == n
    assert [m.pose.position.x for _t, m in msgs["/fdq/eef_pose"]] == [float(k) for k in range(n)]
    assert 0 < counts["/fdq/joint_states"] <= n  # best effort: may drop, never invents
    assert counts["/fdq/command"] == 0  # every spec topic has a connection, even if silent
    info = metadata(tmp_path / "bag")
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert "best_effort" in str(topics["/fdq/joint_states"]["offered_qos_profiles"])
    assert info["custom_data"]["fdq.task"] == "lift"
    assert read_mcap(tmp_path / "bag")["/fdq/eef_pose"][-1].pose.position.x == float(n - 1)


def test_bag_writer_refuses_to_overwrite(tmp_path):
    from fdq_ros.nodes.recorder import BagWriter, RecorderError

    (tmp_path / "exists").mkdir()
    with pytest.raises(RecorderError, match="exists already"):
        BagWriter(tmp_path / "exists")
    with pytest.raises(RecorderError, match="parent directory"):
        BagWriter(tmp_path / "missing" / "bag")
    w = BagWriter(tmp_path / "ok")
    with pytest.raises(RecorderError, match="unknown message type"):
        w.add_topic("/x", "fdq_msgs/msg/Nope")
    w.close()
    w.close()  # idempotent
    assert (tmp_path / "ok" / "metadata.yaml").is_file()


def test_collect_refuses_existing_output(tmp_path):
    from fdq_ros.tools.collect import main

    (tmp_path / "bag").mkdir()
    assert main(["--task", "lift", "--out", str(tmp_path / "bag"), "--quiet"]) == 2
    assert main(["--task", "no_such_task", "--out", str(tmp_path / "new"), "--quiet"]) == 2
    assert not (tmp_path / "new").exists()




def test_sigterm_recorder_leaves_a_readable_bag(ros_context, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    out = tmp_path / "bag"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fdq_ros.nodes.recorder", "--ros-args", "-p", "task:=lift", "-p", f"out:={out}"],
        env=child_env(), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peer = Node("peer", context=ros_context)
    pub = peer.create_publisher(PoseStamped, "/fdq/eef_pose", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer)
    n = 30
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, timeout_s=60), "recorder never subscribed"
        for k in range(n):
            pub.publish(cv.make_pose_stamped((k + 1) * 50_000_000, "world", [k, 1, 2], [0, 0, 0, 1]))
        spin_until(ex, lambda: False, timeout_s=2.0)  # let reliable delivery finish
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        peer.destroy_node()
    assert proc.returncode == 0, output
    msgs, counts = read_rosbags(out)
    assert counts["/fdq/eef_pose"] == n, output
    np.testing.assert_array_equal([m.pose.position.x for _t, m in msgs["/fdq/eef_pose"]], np.arange(n))
    assert len(read_mcap(out)["/fdq/eef_pose"]) == n
    assert metadata(out)["message_count"] == n


def test_killed_recorder_loses_at_most_the_open_chunk(ros_context, tmp_path):
    """SIGKILL: no summary, no metadata.yaml, but every closed 1 MiB chunk is readable by streaming."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fdq_ros.nodes.recorder", "--ros-args", "-p", "task:=lift", "-p", f"out:={out}",
         "-p", "compress:=false"], env=child_env(), cwd=tmp_path, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    peer = Node("peer", context=ros_context)
    pub = peer.create_publisher(JointState, "/fdq/joint_states", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer)
    n, width = 200, 1000
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, timeout_s=60), "recorder never subscribed"
        for k in range(n):
            pub.publish(cv.make_joint_state((k + 1) * 1000, ["j"] * width, [float(k)] * width))
            ex.spin_once(timeout_sec=0.0)
        spin_until(ex, lambda: False, timeout_s=3.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        peer.destroy_node()
    assert not (out / "metadata.yaml").exists()
    values = []
    with (out / "killed.mcap").open("rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Message):
                    values.append(rec.data)
        except Exception:  # noqa: BLE001 - the stream ends mid-record after a kill
            pass
    per_chunk = 2**20 // (width * 16) + 1  # a message is ~16 bytes per joint (name + position)
    assert n - per_chunk <= len(values) <= n
