"""Trainer node: trains off the executor thread, reports progress, services, params files, SIGINT."""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import Trigger

from fdq_core.algos.base import AlgoConfig
from fdq_core.checkpoints import read_checkpoint
from fdq_core.cli import VARIANTS
from fdq_core.data import write_hdf5
from fdq_core.training import TrainConfig
from fdq_ros.nodes.runtime import spin_until
from fdq_ros.nodes.trainer import TrainerNode, TrainerNodeConfig
from helpers import linear_system_dataset


@pytest.fixture(scope="module")
def dataset_path(tmp_path_factory):
    return write_hdf5(tmp_path_factory.mktemp("data") / "d.hdf5", linear_system_dataset(600))


def make_node(ctx, out, steps, **extra):
    """A trainer node from typed configs: `extra` goes to the node's own settings or the run's, by name."""
    own = {f.name for f in dataclasses.fields(TrainerNodeConfig)}
    node = TrainerNodeConfig(dataset=str(out.parent / "d.hdf5"), out_dir=str(out), progress_bar=False,
                             **{k: v for k, v in extra.items() if k in own})
    train = TrainConfig(total_steps=steps, log_interval=10, checkpoint_interval=10**6, batch_size=32,
                        **{k: v for k, v in extra.items() if k not in own and k not in VARIANTS})
    variants = AlgoConfig(**{k: v for k, v in extra.items() if k in VARIANTS})
    return TrainerNode(node, train, variants, context=ctx)




def call(executor, client, timeout=30.0):
    assert client.wait_for_service(timeout_sec=timeout)
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout)
    return future.result()


def test_trains_publishes_progress_and_exports(ros_context, dataset_path, tmp_path):
    os.link(dataset_path, tmp_path / "d.hdf5")
    node = make_node(ros_context, tmp_path / "run", steps=60)
    from rclpy.node import Node

    probe = Node("probe", context=ros_context)
    received = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", received.append, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: node.done and received, 120.0)
        assert node.error is None and node.result.finished
        assert (tmp_path / "run" / "policy.pt2").exists()
        values = {kv.key: kv.value for kv in received[-1].status[0].values}
        assert received[-1].status[0].name == "fdq_trainer"
        assert {"step", "phase", "charts/steps_per_s"} <= set(values)
        assert values["phase"] in {"pretrain", "train"}
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()


def test_save_and_stop_services(ros_context, dataset_path, tmp_path):
    os.link(dataset_path, tmp_path / "d.hdf5")
    node = make_node(ros_context, tmp_path / "run", steps=10**6)
    from rclpy.node import Node

    client_node = Node("client", context=ros_context)
    save = client_node.create_client(Trigger, "/fdq_trainer/save_checkpoint")
    stop = client_node.create_client(Trigger, "/fdq_trainer/stop")
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        assert spin_until(executor, lambda: node.trainer.step > 5, 120.0)
        assert call(executor, save).success
        assert spin_until(executor, lambda: (tmp_path / "run" / "checkpoint.pt").exists(), 120.0)
        response = call(executor, stop)
        assert response.success and "stopping" in response.message
        assert spin_until(executor, lambda: node.done, 120.0)
        assert node.error is None and not node.result.finished
        saved = read_checkpoint(tmp_path / "run" / "checkpoint.pt")
        assert saved["step"] == node.result.step  # stop saves the step it stopped at
        assert not (tmp_path / "run" / "policy.pt2").exists()
    finally:
        executor.shutdown()
        node.destroy_node()
        client_node.destroy_node()


def start_console_script(params_file):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), *sys.path])}
    return subprocess.Popen(
        [sys.executable, "-m", "fdq_ros.nodes.trainer", "--ros-args", "--params-file", str(params_file)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def test_console_script_params_file_sigint_saves_and_resumes(dataset_path, tmp_path):
    out = tmp_path / "run"
    params = tmp_path / "trainer.yaml"

    def write_params(steps):
        # actor_lr written as an int: the node must accept ints for float parameters
        params.write_text(
            "fdq_trainer:\n  ros__parameters:\n"
            f"    dataset: {dataset_path}\n    out_dir: {out}\n    total_steps: {steps}\n"
            "    log_interval: 20\n    batch_size: 32\n    actor_lr: 1\n    progress_bar: false\n"
        )

    def run_until_step_then_sigint(min_step):
        proc = start_console_script(params)
        deadline = time.monotonic() + 120
        while max(logged_steps(), default=-1) <= min_step:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert "stopped (rerun to resume)" in err
        return read_checkpoint(out / "checkpoint.pt")["step"]

    def logged_steps():
        if not (out / "metrics.csv").exists():
            return []
        return [int(line.split(",")[0]) for line in (out / "metrics.csv").read_text().splitlines()[1:]]

    write_params(10**6)
    step = run_until_step_then_sigint(40)
    assert step > 40
    resumed = run_until_step_then_sigint(step + 40)  # the same command resumes, it does not restart
    assert resumed > step + 40
    assert logged_steps() == sorted(logged_steps())

    bad = tmp_path / "bad.yaml"
    bad.write_text(f"fdq_trainer:\n  ros__parameters:\n    dataset: {tmp_path / 'absent.hdf5'}\n    out_dir: {out}\n")
    proc = start_console_script(bad)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "absent.hdf5" in err


def test_the_node_takes_the_evaluation_and_variant_settings_fdq_train_has(ros_context, dataset_path, tmp_path):
    """eval_horizon, eval_workers, eval_metric and the variants (joint_loss_weight, freeze_trunk, dynamics_target),
    as fdq-train's flags."""
    os.link(dataset_path, tmp_path / "d.hdf5")
    node = make_node(ros_context, tmp_path / "run", steps=20, joint_loss_weight=0.5, freeze_trunk=True,
                     dynamics_target="delta", eval_metric="eval/return_mean", eval_horizon=7, eval_workers=1)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        assert node.trainer.algo_config.joint_loss_weight == 0.5 and node.trainer.algo_config.freeze_trunk
        assert node.trainer.algo_config.dynamics_target == "delta"
        assert node.trainer.config.eval_metric == "eval/return_mean" and node.eval_horizon == 7
        assert spin_until(executor, lambda: node.done, 120.0) and node.error is None
    finally:
        executor.shutdown()
        node.destroy_node()
    with pytest.raises(ValueError, match="eval_workers is 0"):
        make_node(ros_context, tmp_path / "run2", steps=20, eval_workers=0)
