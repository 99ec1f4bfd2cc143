"""The policy node's reports (fdq_ros.nodes.policy): its start-up log lines and the dynamics monitor's
/diagnostics status, kept apart from the node's hot path."""

from __future__ import annotations

from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from fdq_ros.nodes.monitoring import LEVELS
from fdq_ros.nodes.policy_guard import lockstep_doubts


def log_start(node: Any) -> None:
    """The start-up lines: what is served how, and the warnings on the spec's settings."""
    spec, meta = node.spec, node.policy.metadata
    node.get_logger().info(
        f"policy {node.policy.path} ({meta.get('algo', '?')}, step {meta.get('step', '?')}) on task {spec.name}: "
        f"{spec.obs_dim}-D observation from {len(node.topics)} topics -> {', '.join(p.topic for p in spec.command.parts)}, mode {node.mode}, "
        f"{node.rate_hz:g} Hz, stale after {node.stale_timeout_s:g} s ({node.on_stale})")
    if (warning := node.safe.startup_warning()) is not None:
        node.get_logger().warning(warning)
    if node.mode == "lockstep" and (doubts := lockstep_doubts(spec)):
        node.get_logger().warning(
            f"mode lockstep commands only on a header stamp every topic shares, but the task spec times "
            f"{', '.join(doubts)} on their own: such a cell never shares one -> use mode timer")
    if node.mode == "timer" and (own := sorted(t for t in spec.alignment.topics if t in node.max_age_s)):
        node.get_logger().info(f"stale after the spec's max_age_s for {', '.join(own)} (alignment.topics; "
                               f"stale_timeout_s {node.stale_timeout_s:g} s for the others)")
    if node.monitor is not None:
        m = node.monitor
        node.get_logger().info(
            f"dynamics monitor {m.source or '(given)'}: mean of {m.window} steps, WARN above {m.warn:.4g} "
            f"({m.threshold_sources[0]}), ERROR above {m.error:.4g} ({m.threshold_sources[1]})"
            + (f", safe command after {m.stop_after} ERROR steps" if m.stop_after else ""))
    elif node.config.monitor == "auto":
        node.get_logger().info("dynamics monitor off: no monitor.pt2 beside the policy (monitor: auto)")


def monitor_status(node: Any) -> DiagnosticStatus:
    """The "fdq dynamics monitor" status: the running mean's level, thresholds and counts."""
    m = node.monitor
    assert m is not None
    status = DiagnosticStatus(name="fdq dynamics monitor", hardware_id=node.get_fully_qualified_name())
    status.level = bytes([m.last.level])
    if m.stopped:
        status.level = DiagnosticStatus.ERROR
        status.message = f"stopped after {m.stop_after} consecutive ERROR steps: sending the safe command"
    elif not m.counts["scored"]:
        status.message = "no transition scored yet"
    else:
        status.message = f"{LEVELS[m.last.level]}: running mean {m.last.mean:.4g} (WARN > {m.warn:.4g}, " \
                         f"ERROR > {m.error:.4g})"
    status.values = [KeyValue(key=k, value=(f"{v:.4g}" if isinstance(v, float) else str(v)))
                     for k, v in m.diagnostics().items()]
    return status


class InferenceStats:
    """Fixed-size ring of inference times (seconds) and publish times (for the rate)."""

    def __init__(self, n: int = 2048) -> None:
        self.infer = np.zeros(n)
        self.n = n
        self.count = 0

    def add(self, dt: float) -> None:
        self.infer[self.count % self.n] = dt
        self.count += 1

    def recent(self) -> np.ndarray:
        return self.infer[: min(self.count, self.n)]
