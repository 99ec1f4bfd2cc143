"""The command on topics: one publisher per command part for the nodes that send actions (policy,
behaviour), one subscription per part for the node that executes them (the sim arm).

A real cell commands its arm and its gripper on topics of their own, each of its own type (a servo
TwistStamped and a Float64, a forward controller's Float64MultiArray, a one-point JointTrajectory);
the task spec lists them as command parts and the action is the parts concatenated. Messages are
built and read by the codec (`fdq_ros.spec.codec`); this module only owns the topics.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile

from fdq_ros.spec import codec as cv
from fdq_ros.spec.task_spec import TaskSpec


class CommandPublisher:
    """`publish(action, stamp_ns)`: every part's message in one step, the stamped ones carrying
    `stamp_ns` (the observation answered). The step part goes last, so a receiver that acts on it (a
    lock-step sim) already holds the other parts of the same step."""

    def __init__(self, node: Node, spec: TaskSpec, qos: QoSProfile | int) -> None:
        parts = spec.command.parts
        self.publishers = {p.topic: node.create_publisher(cv.message_class(p.type), p.topic, qos) for p in parts}
        self.step_publisher = self.publishers[spec.command.topic]  # the step part's (discovery checks)
        order = sorted(range(len(parts)), key=lambda k: k == spec.command.step_part)
        self._out = [(k, parts[k].slice, cv.CommandBuilder(parts[k], reuse=True, period_s=spec.dt),
                      self.publishers[parts[k].topic]) for k in order]

    def publish(self, action: np.ndarray, stamp_ns: int, parts: list[bool] | None = None) -> None:
        """`parts`: per command part, whether to publish it (default: all)."""
        for k, axes, build, pub in self._out:
            if parts is None or parts[k]:
                pub.publish(build(action[axes], stamp_ns))


class CommandSubscriber:
    """Assembles the action from the parts' topics: every part but the step part is held (its latest
    message); a message of the step part completes a step and calls `on_action(action, stamp_ns)`
    with the whole action, stamped by the step part's header (None for an unstamped step part).

    A part that has not arrived yet, or a message that cannot be read, calls `on_reject(why)`
    instead: the step is not executed with a made-up value.
    """

    def __init__(self, node: Node, spec: TaskSpec, qos: QoSProfile | int,
                 on_action: Callable[[np.ndarray, int | None], None], on_reject: Callable[[str], None]) -> None:
        self.spec = spec
        self.on_action = on_action
        self.on_reject = on_reject
        parts = spec.command.parts
        self._readers = [cv.CommandReader(p) for p in parts]
        self._held: list[np.ndarray | None] = [None] * len(parts)
        self.received = 0
        # the held parts first: rclpy's executor serves ready subscriptions in creation order
        for k in sorted(range(len(parts)), key=lambda k: k == spec.command.step_part):
            node.create_subscription(cv.message_class(parts[k].type), parts[k].topic, self._callback(k), qos)

    def _callback(self, k: int) -> Callable[[Any], None]:
        step = k == self.spec.command.step_part
        read = self._readers[k]
        topic = self.spec.command.parts[k].topic

        def on_message(msg: Any) -> None:
            self.received += 1
            try:
                value = read(msg)
            except cv.InvalidCommand as err:
                self.on_reject(str(err))
                return
            self._held[k] = value
            if not step:
                return
            missing = [p.topic for p, v in zip(self.spec.command.parts, self._held, strict=True) if v is None]
            if missing:
                self.on_reject(f"{topic}: no message yet on the other command part(s) {missing}")
                return
            stamp = cv.header_stamp_ns(msg) if hasattr(msg, "header") else None
            self.on_action(np.concatenate(self._held), stamp)  # type: ignore[arg-type]

        return on_message

    def clear(self) -> None:
        """Forget the held parts (an episode reset: the next step needs every part anew)."""
        self._held = [None] * len(self._held)
