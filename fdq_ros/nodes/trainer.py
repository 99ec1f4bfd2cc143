"""Trainer node: a dataset (or bags + task spec, converted first) -> pretrained, trained, exported policy.

`ros2 run fdq_ros trainer --ros-args --params-file config/trainer.yaml`

Training runs on its own thread so the node keeps answering services and publishing progress while
it trains; every ROS call stays on the executor thread (the training thread only hands numbers over),
so a shutdown mid-run can never fail the training loop. Progress goes to `/diagnostics` (diagnostic_msgs/DiagnosticArray: step, phase, losses,
steps/s) and a tqdm bar. Services (std_srvs/Trigger): `~/save_checkpoint` writes a checkpoint now,
`~/stop` saves, exports nothing unfinished and exits cleanly. SIGINT/SIGTERM save before exit. An
existing checkpoint in the output directory is resumed.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_srvs.srv import Trigger

from fdq_core.algos import ALGORITHMS
from fdq_core.algos.base import DYNAMICS_TARGETS, AlgoConfig
from fdq_core.cli import VARIANTS, parse_overrides, variant_overrides
from fdq_core.data.hdf5 import read_hdf5
from fdq_core.errors import EXPECTED, FdqError, error_exit
from fdq_core.training import ACTOR_LR_SCHEDULES, TrainConfig, Trainer, TrainResult
from fdq_ros.convert.converter import convert_bags
from fdq_ros.nodes.params import declare_config, node_kwargs, reject_unknown_parameters
from fdq_ros.nodes.runtime import spin_once_unless_shut_down
from fdq_ros.sim.rollout import make_trainer_evaluator
from fdq_ros.spec.task_spec import load_task_spec


@dataclass
class TrainerNodeConfig:
    """The trainer node's own parameters; the run's settings are TrainConfig's fields, under their names."""

    dataset: str = ""  # HDF5 dataset to train on; empty: convert `bags` with `task` first
    bags: list[str] = field(default_factory=list)  # rosbag2 directories or .mcap/.db3 files to convert
    task: str = ""  # task spec name (lift, can) or YAML path; needed with `bags`, recorded in the policy
    out_dir: str = "runs/trainer"  # run directory: checkpoints, metrics, policy.pt2; resumed if it holds a checkpoint
    algo_settings: list[str] = field(default_factory=list)  # algorithm settings KEY=VALUE (as fdq-train --set)
    actor_lr: float = 0.0  # actor learning rate (0: the algorithm's default)
    critic_lr: float = 0.0  # critic learning rate (0: the algorithm's default)
    pretrain_lr: float = 0.0  # pretraining learning rate (0: the algorithm's default)
    eval_episodes: int = 0  # sim episodes per evaluation (0: no evaluation)
    eval_seed: int = 1000  # seed of the first evaluation episode (never a training seed)
    eval_horizon: int = 0  # control steps per evaluation episode (0: the task spec's horizon)
    # processes an evaluation's episodes are spread over (1: the training process); same numbers either way
    eval_workers: int = 1
    # what "best" means for policy_best.pt2; empty: eval/success_rate with evaluation, else eval/return_mean
    eval_metric: str = ""
    progress_bar: bool = True  # the earlier name of `progress`: false also turns progress off
    exit_when_done: bool = True  # shut the node down once training has finished


class TrainerNode(Node):
    """Owns one `Trainer`; the ROS side only starts it, reports on it and forwards requests."""

    def __init__(self, node_config: TrainerNodeConfig | None = None, train_config: TrainConfig | None = None,
                 variants: AlgoConfig | None = None, **kwargs: Any) -> None:
        """`node_config` / `train_config` / `variants`: typed settings for a node built in-process (the node's
        own, the run's, the method's variants; other algorithm settings go in algo_settings), read as
        parameters like any others."""
        if train_config is not None and train_config.algo_params:
            raise ValueError("trainer: give algorithm settings as TrainerNodeConfig.algo_settings (KEY=VALUE), "
                             "not TrainConfig.algo_params")
        kwargs = node_kwargs(variants, node_kwargs(train_config, kwargs))  # an AlgoConfig field not a variant is refused
        super().__init__("fdq_trainer", **node_kwargs(node_config, kwargs))
        p = self._declare_parameters()
        self.out_dir = Path(p["out_dir"])
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.task_name = p["task"]
        self.eval_episodes = p["eval_episodes"]
        self.eval_seed = p["eval_seed"]
        dataset_path = self._dataset_path(p)
        dataset = read_hdf5(dataset_path)
        algo_params: dict[str, Any] = {key: p[key] for key in ("actor_lr", "critic_lr", "pretrain_lr") if p[key] > 0}
        algo_params.update(variant_overrides(argparse.Namespace(**p)))
        algo_params.update(parse_overrides(p["algo_settings"]))
        self.eval_horizon, self.eval_workers = p["eval_horizon"], p["eval_workers"]
        if self.eval_workers < 1:
            raise ValueError(f"trainer: eval_workers is {self.eval_workers}: use 1 (the training process) or more")
        train = {f.name: p[f.name] for f in dataclasses.fields(TrainConfig) if f.name in p}
        config = TrainConfig(**{**train, "progress": p["progress"] and p["progress_bar"], "algo_params": algo_params,
                                "eval_metric": p["eval_metric"] or ("eval/success_rate" if self.eval_episodes > 0
                                                                    else "eval/return_mean")})
        metadata: dict[str, Any] = {"dataset": str(dataset_path)}
        spec = self._task_spec()
        if spec is not None:
            if list(spec.feature_names) != list(dataset.feature_names):
                raise ValueError(
                    f"dataset {dataset_path} has features {dataset.feature_names[:3]}... "
                    f"({dataset.obs_dim}), task '{self.task_name}' expects {spec.feature_names[:3]}... "
                    f"({spec.obs_dim}): convert the bags with this task spec"
                )
            metadata.update(task=spec.name, task_spec=spec.to_yaml(), task_spec_fingerprint=spec.fingerprint())
        bounds = (spec.command.low, spec.command.high) if spec is not None else (-1.0, 1.0)  # per axis
        self.trainer = Trainer(
            config, dataset, self.out_dir, evaluator=self._make_evaluator(spec), action_bounds=bounds,
            metadata=metadata, on_progress=self._on_progress,
        )
        self.result: TrainResult | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._pending_progress: dict[str, Any] | None = None
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.create_service(Trigger, "~/save_checkpoint", self._on_save)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.create_timer(0.2, self._publish_progress)
        self._thread = threading.Thread(target=self._train, name="fdq-training", daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"training {config.algo} for {config.total_steps} steps ({config.pretrain_steps} pretraining) "
            f"on {len(dataset)} transitions from {dataset_path}; output in {self.out_dir}"
        )

    def _declare_parameters(self) -> dict[str, Any]:
        """The node's own settings and the training run's (TrainConfig's fields, same names), declared
        from their dataclasses; a parameter the node does not know is an error, not ignored."""
        p = declare_config(self, TrainerNodeConfig)
        # the method's variants (joint loss, frozen trunk, dynamics target): AlgoConfig's fields, as fdq-train's
        p.update(declare_config(self, AlgoConfig, skip=tuple(f.name for f in dataclasses.fields(AlgoConfig)
                                                             if f.name not in VARIANTS),
                                choices={"dynamics_target": DYNAMICS_TARGETS}))
        p.update(declare_config(self, TrainConfig, skip=("algo_params", "eval_metric"),
                                choices={"algo": sorted(ALGORITHMS), "actor_lr_schedule": ACTOR_LR_SCHEDULES}))
        reject_unknown_parameters(self)
        return p

    def _task_spec(self):
        if not self.task_name:
            return None

        return load_task_spec(self.task_name)

    def _dataset_path(self, p: dict[str, Any]) -> Path:
        if p["dataset"]:
            return Path(p["dataset"])
        if not p["bags"] or not p["task"]:
            raise ValueError("set `dataset`, or `bags` and `task` to convert them first")

        out = self.out_dir / "dataset.hdf5"
        if not out.exists():  # converting is deterministic: a resumed run reuses its dataset
            report = convert_bags(p["bags"], p["task"], out, progress=p["progress"] and p["progress_bar"])
            self.get_logger().info(f"converted {p['bags']} -> {out}\n{report.format()}")
        return out

    def _make_evaluator(self, spec):
        if self.eval_episodes <= 0 or spec is None:
            return None

        return make_trainer_evaluator(spec, episodes=self.eval_episodes, seed=self.eval_seed,
                                      horizon=self.eval_horizon, workers=self.eval_workers)

    # --- training thread --------------------------------------------------------------------------
    def _train(self) -> None:
        try:
            self.result = self.trainer.run()
        except BaseException as e:  # reported by the main thread, which exits non-zero
            self.error = e

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def stop_and_wait(self, timeout: float | None = None) -> None:
        """Ask the loop to save and stop; wait for it (SIGINT, the stop service, shutdown)."""
        self.trainer.request_stop()
        self._thread.join(timeout)

    def _on_progress(self, progress: dict[str, Any]) -> None:
        """Called on the training thread: only hand the numbers over; ROS calls stay on the executor."""
        with self._lock:
            self._pending_progress = dict(progress)

    def _publish_progress(self) -> None:
        with self._lock:
            progress, self._pending_progress = self._pending_progress, None
        if progress is None:
            return
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK, name="fdq_trainer", hardware_id=str(self.out_dir),
            message=f"{progress['phase']} step {progress['step']}/{self.trainer.config.total_steps}",
            values=[KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in progress.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics.publish(msg)

    def _on_save(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.done:
            response.success, response.message = False, "training has finished; the final checkpoint is saved"
            return response
        self.trainer.request_checkpoint()
        response.success = True
        response.message = f"checkpoint requested at step {self.trainer.step}: {self.trainer.checkpoint_path}"
        return response

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.trainer.request_stop()
        response.success = True
        response.message = f"stopping at step {self.trainer.step}: saving {self.trainer.checkpoint_path}"
        return response


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node: TrainerNode | None = None
    code = 0
    try:
        node = TrainerNode()
        while rclpy.ok() and not (node.done and node.get_parameter("exit_when_done").value):
            spin_once_unless_shut_down(lambda: rclpy.spin_once(node, timeout_sec=0.2), rclpy.ok)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FdqError, *EXPECTED) as e:  # bad parameters, dataset, bags or spec
        code = error_exit("trainer", e)
    finally:
        if node is not None:
            node.stop_and_wait()
            if node.error is not None:
                # a fault it detected (a damaged checkpoint, a diverged run): 2, as every tool; a crash: 1
                if isinstance(node.error, FdqError):
                    code = error_exit("trainer", node.error)
                else:
                    print(f"trainer: error: {node.error}", file=sys.stderr)
                    code = 1
            elif node.result is not None:
                r = node.result
                state = "finished" if r.finished else "stopped (rerun to resume)"
                print(f"trainer: {state} at step {r.step}; output in {r.out_dir}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
