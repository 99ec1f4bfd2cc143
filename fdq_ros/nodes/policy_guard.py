"""The policy node's guards for a real cell (fdq_ros.nodes.policy): what the safe command of each part
is, which header stamps are believed, which settings can be changed while it runs, and what the spec
says about lock-step.

Why a module of its own: these are rules on the task spec and the node's clock, kept apart from the
hot path so that each is stated (and tested) once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult

from fdq_ros.spec.message_defs import (
    VELOCITY_TYPES,  # their zero is stand still: held, they would keep moving
)
from fdq_ros.spec.task_spec import TaskSpec

RUNTIME_EXEMPT = ("use_sim_time",)  # rclpy's own parameter: its time source applies a change itself


def explicit_safe_parts(spec: TaskSpec) -> list[bool]:
    """Per command part: True where the spec's own text gives it a `safe_command` (the parser fills 0.0
    for one that does not, which a reader of the parsed spec cannot tell from an explicit 0)."""
    raw = (spec.raw or {}).get("command")
    entries = raw if isinstance(raw, list) else [raw]
    if raw is None or len(entries) != len(spec.command.parts):
        return [True] * len(spec.command.parts)  # no text to read: the parsed values stand
    return [isinstance(e, dict) and "safe_command" in e for e in entries]


class SafeCommand:
    """The command sent when the input cannot be trusted (stale, monitor stop, deactivate), per part:
    the spec's `safe_command` where the spec gives one; else a velocity part (Twist) sends zero (stop)
    and any other part (a gripper, a position) holds: repeats its last command, so a gripper holding a
    lifted cube stays closed; before any command was sent such a part sends nothing (`ready`): a zero
    would be a real position to drive to."""

    def __init__(self, spec: TaskSpec) -> None:
        self.safe = np.asarray(spec.command.safe_command, dtype=np.float64).copy()
        self.hold = np.zeros(self.safe.shape, dtype=bool)
        self.held_parts: list[str] = []  # parts that hold their last command
        self.zero_parts: list[str] = []  # velocity parts without a safe_command: zero
        for part, explicit in zip(spec.command.parts, explicit_safe_parts(spec), strict=True):
            if explicit:
                continue
            if part.type in VELOCITY_TYPES:
                self.zero_parts.append(part.name or part.topic)
            else:
                self.hold[part.slice] = True
                self.held_parts.append(part.name or part.topic)
        self.last: np.ndarray | None = None
        self.part_holds = [bool(self.hold[p.slice].any()) for p in spec.command.parts]

    def sent(self, action: np.ndarray) -> None:
        """The command just published (policy's or safe): what a holding part repeats."""
        self.last = np.array(action, dtype=np.float64)

    def command(self) -> np.ndarray:
        if self.last is None or not self.hold.any():
            return self.safe
        return np.where(self.hold, self.last, self.safe)

    def ready(self) -> list[bool]:
        """Per part: whether it has a safe command to publish now (a holding part: once it sent one)."""
        return [self.last is not None or not holds for holds in self.part_holds]

    def startup_warning(self) -> str | None:
        if not self.held_parts and not self.zero_parts:
            return None
        out = []
        if self.held_parts:
            out.append(f"{', '.join(self.held_parts)} hold(s) its last command")
        if self.zero_parts:
            out.append(f"{', '.join(self.zero_parts)} (velocity) send(s) zero")
        return ("command part(s) without a safe_command in the task spec: when stale / stopped / deactivated "
                + "; ".join(out) + " (give safe_command in the spec to choose)")


def stamp_skew_s(now_s: float, stamp_ns: int, delay_s: float) -> float:
    """How far a header stamp (plus the topic's delay_s) is from the node's clock, in seconds."""
    return abs(now_s - (stamp_ns * 1e-9 + delay_s))


def lockstep_doubts(spec: TaskSpec) -> list[str]:
    """Why the spec's topics may never share one header stamp (lock-step needs every topic stamped with
    each step's stamp): topics with their own hold window or delay (alignment.topics), a tf chain."""
    raw = ((spec.raw or {}).get("alignment") or {}).get("topics") or {}
    out = [f"{t} ({', '.join(k for k in ('max_age_s', 'delay_s') if k in (e or {}))})"
           for t, e in raw.items() if t in spec.observation_layout and any(k in (e or {}) for k in ("max_age_s", "delay_s"))]
    if spec.tf_layout:
        out.append("tf chains (stamped by their transforms)")
    return out


def refuse_runtime_changes(settable: Sequence[str], log: Any) -> Any:
    """An on-set-parameters callback: a change to any parameter but `settable` (and use_sim_time) is
    refused with its reason, since the node reads its settings once at start."""

    def on_set(params: list[Any]) -> SetParametersResult:
        fixed = [p.name for p in params if p.name not in settable and p.name not in RUNTIME_EXEMPT]
        if not fixed:
            return SetParametersResult(successful=True)
        reason = (f"{', '.join(fixed)}: read at start only (the node does not apply a change while it runs); "
                  "restart the node with the new value")
        log.warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=False, reason=reason)

    return on_set
