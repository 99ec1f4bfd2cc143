"""The executor every node and tool spins on, and the spin loop that must stop on shutdown."""

from __future__ import annotations

import threading
import time

import pytest
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from fdq_ros.nodes.runtime import EXECUTOR_ENV, make_executor, spin


def test_default_is_the_events_executor(ros_context, monkeypatch):
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    executor = make_executor(ros_context)
    assert not isinstance(executor, SingleThreadedExecutor)
    assert type(executor).__name__ == "EventsExecutor"
    executor.shutdown()


def test_environment_and_argument_choose_the_single_threaded_one(ros_context, monkeypatch):
    monkeypatch.setenv(EXECUTOR_ENV, "single")
    assert isinstance(make_executor(ros_context), SingleThreadedExecutor)
    monkeypatch.delenv(EXECUTOR_ENV)
    assert isinstance(make_executor(ros_context, "single"), SingleThreadedExecutor)


def test_unknown_executor_names_the_variable(ros_context, monkeypatch):
    monkeypatch.setenv(EXECUTOR_ENV, "multi")
    with pytest.raises(ValueError, match=f"'multi'.*{EXECUTOR_ENV}.*events"):
        make_executor(ros_context)


@pytest.mark.parametrize("kind", ["events", "single"])
def test_spin_runs_callbacks_and_stops_when_the_context_shuts_down(ros_context, kind):
    """The events executor's own spin() never returns after a shutdown; fdq's spin() must."""
    executor = make_executor(ros_context, kind)
    node = Node("spin_probe", context=ros_context)
    ticks = []
    node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    executor.add_node(node)
    outcome: list[str] = []

    def run() -> None:
        try:
            spin(executor, period_s=0.05)
            outcome.append("returned")
        except ExternalShutdownException:
            outcome.append("external shutdown")

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while len(ticks) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    ros_context.shutdown()
    thread.join(timeout=10.0)
    assert not thread.is_alive(), f"{kind}: spin() kept running after the context was shut down"
    assert len(ticks) >= 5, f"{kind}: the timer ran {len(ticks)} times"
    assert outcome, f"{kind}: spin() raised something other than ExternalShutdownException"
    node.destroy_node()


def test_a_bad_executor_setting_stops_the_tools_before_they_create_anything(
        monkeypatch, tmp_path, policy_path):
    import tempfile

    from fdq_ros.tools.collect import CollectConfig, collect
    from fdq_ros.tools.evaluate import EvalConfig, evaluate_policy

    monkeypatch.setenv(EXECUTOR_ENV, "bogus")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    with pytest.raises(ValueError, match=EXECUTOR_ENV):
        evaluate_policy(EvalConfig(str(policy_path), episodes=1, out=str(tmp_path / "eval"),
                                   record_bag=str(tmp_path / "bags" / "eval")))
    with pytest.raises(ValueError, match=EXECUTOR_ENV):
        collect(CollectConfig(task="lift", episodes_per_level=1, out=str(tmp_path / "bags" / "collected"), quiet=True))
    assert not (tmp_path / "eval").exists()
    assert not (tmp_path / "bags").exists() or not any((tmp_path / "bags").iterdir())
    assert not any((tmp_path / "tmp").iterdir()), "a temporary folder was left behind"


def test_bringup_runs_sim_arm_policy_and_recorder_from_one_params_file(policy_path, tmp_path):
    """The launch-free bring-up: one process, one params file with a section per node; it ends once the
    sim arm's max_episodes are done, the recorder having written the closed loop to its bag."""
    import subprocess
    import sys

    import yaml
    from bag_check import metadata

    from fdq_ros.nodes.runtime import child_env

    bag = tmp_path / "bag"
    params = tmp_path / "bringup.yaml"
    params.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"task": "lift"}},
        "sim_arm": {"ros__parameters": {"mode": "lockstep", "seed": 1000, "max_episodes": 1, "horizon": 5}},
        "policy": {"ros__parameters": {"policy": str(policy_path), "mode": "lockstep"}},
        "recorder": {"ros__parameters": {"out": str(bag)}},
    }))
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.bringup", "sim_arm", "policy", "recorder",
                           "--ros-args", "--params-file", str(params), "--log-level", "warn"],
                          env=child_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "sim_arm: 1 episodes done" in proc.stderr and "recorder: wrote" in proc.stderr, proc.stderr
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in metadata(bag)["topics_with_message_count"]}
    # 6 states (the first and one per step); the policy answers each, the last answer the sim arm ignores
    assert counts["/fdq/task_state"] == 6 and counts["/fdq/command"] == 6, counts
    bad = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.bringup", "sim_arm", "planner"], env=child_env(),
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown node(s) ['planner']" in bad.stderr
