"""The policy node's parameters (fdq_ros.nodes.policy, and its managed form fdq_ros.nodes.managed_policy):
one dataclass, each field a ROS parameter with its description (fdq_ros.nodes.params), checked on load.
Kept apart from the node so that the node's module holds its behaviour only."""

from __future__ import annotations

from dataclasses import dataclass, field

from fdq_core.config_cli import check_finite
from fdq_core.inference import LoadedPolicy

MODES = ("lockstep", "timer")
ON_STALE = ("stop", "safe_command")


@dataclass
class PolicyNodeConfig:
    """The policy node's parameters (`ros2 run fdq_ros policy --ros-args -p name:=value`)."""

    policy: str = ""  # exported policy file to serve (required): .pt2, or .onnx (fdq-export --format onnx)
    task: str = ""  # task name (config/<task>.yaml) or spec path; empty: the spec embedded in the policy file
    # lockstep: answer each complete new observation stamp; timer: command at the control rate from the
    # latest message of each topic (each topic timed as the spec times it for the converter)
    mode: str = field(default="lockstep", metadata={"choices": MODES})
    # command rate in Hz: 0 or the spec's (the policy's) rate; another is refused (a policy trained at 20 Hz
    # outputs per-period deltas: at 50 Hz it would move 2.5x as far per second)
    control_rate_hz: float = 0.0
    # observations older than this are stale: the watchdog stops commanding or sends the safe command
    # (lockstep: the newest complete observation; timer: each topic the spec's alignment.topics leaves out)
    stale_timeout_s: float = 0.5
    # what to do while observations are stale: stop (publish nothing) or safe_command (the spec's safe
    # command at the control rate; a part without one holds its last command, a velocity part sends zero)
    on_stale: str = field(default="stop", metadata={"choices": ON_STALE})
    diagnostics_period_s: float = 1.0  # seconds between /diagnostics reports (0: none)
    num_threads: int = 1  # torch intra-op threads for inference (process-wide)
    # numpy: the exported graph as flat numpy code (float32 rounding of the module, checked at load);
    # torch: as flat torch code (bit-identical); module: the exported module as loaded; auto: the first of
    # numpy, torch, module that reproduces the module at load (torch first for graphs of over 1M
    # multiply-adds per action: BCQ's); onnxruntime: an .onnx policy on ONNX Runtime (the only backend
    # for one, and auto's choice)
    inference_backend: str = field(default="auto", metadata={"choices": LoadedPolicy.BACKENDS})
    # queue depth of the observation subscriptions and the command publisher (reliable, volatile)
    qos_depth: int = 10
    log_throttle_s: float = 2.0  # minimum seconds between repeated warnings
    # dynamics monitor file (monitor.pt2) scoring each transition; auto: monitor.pt2 beside the policy if
    # there is one; empty: off
    monitor: str = ""
    monitor_window: int = 10  # steps in the monitor's running mean (the level is the mean's)
    monitor_warn_quantile: float = 0.99  # calibration quantile of the score above which the running mean is WARN
    monitor_error_quantile: float = 0.999  # calibration quantile of the score above which the running mean is ERROR
    # running-mean score above which the level is WARN, as given (e.g. measured on nominal episodes with
    # fdq-monitor-study); 0: the warn quantile's
    monitor_warn_score: float = 0.0
    monitor_error_score: float = 0.0  # running-mean score above which the level is ERROR, as given; 0: the error quantile's
    # after this many consecutive ERROR steps send the spec's safe command instead of the policy's until
    # restarted (0: never)
    monitor_stop_after: int = 0
    # a managed (lifecycle) node: configure loads the policy, activate starts commanding, deactivate sends
    # the safe command (fdq_ros.nodes.managed_policy); false: commands as soon as it runs
    managed: bool = False
    # managed: setting `policy` while active swaps it at once (false: refused until deactivated)
    swap_while_active: bool = False

    def __post_init__(self) -> None:
        check_finite(self)
        if self.control_rate_hz < 0 or self.stale_timeout_s <= 0 or self.diagnostics_period_s < 0 or self.qos_depth < 1 \
                or self.num_threads < 1 or self.log_throttle_s < 0:
            raise ValueError("policy: control_rate_hz must be >= 0, stale_timeout_s > 0, diagnostics_period_s >= 0, "
                             "qos_depth >= 1, num_threads >= 1, log_throttle_s >= 0")
