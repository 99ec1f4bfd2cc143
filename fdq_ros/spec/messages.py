"""Building common stamped messages (rclpy classes, imported lazily): the make_* helpers and header
stamping. Kept apart from fdq_ros.spec.codec (which re-exports them) to keep that module readable."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["Floats", "make_clock", "make_joint_state", "make_pose_stamped", "make_vector3_stamped"]

Floats = Sequence[float] | np.ndarray  # numbers for a message: a list, a tuple or a numpy array


def _set_stamp(stamp: Any, stamp_ns: int) -> None:
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f"negative time stamp {stamp_ns} ns")
    stamp.sec, stamp.nanosec = divmod(stamp_ns, 1_000_000_000)


def _set_header(msg: Any, stamp_ns: int, frame_id: str) -> None:
    _set_stamp(msg.header.stamp, stamp_ns)
    if msg.header.frame_id != frame_id:
        msg.header.frame_id = frame_id



# The make_* helpers take `out=`: a message from an earlier call to fill in again instead of
# building a new one (constructing a PoseStamped costs ~5x setting its fields). Safe for a publisher
# (rclpy serialises the message inside publish), not for a message something else keeps.


def _floats(values: Any) -> list[float]:
    """Python floats (what rclpy's float fields accept) from an array or a sequence."""
    if isinstance(values, np.ndarray):
        return values.astype(np.float64, copy=False).reshape(-1).tolist()
    return [float(v) for v in values]


def make_pose_stamped(stamp_ns: int, frame_id: str, position: Floats, quat_xyzw: Floats,
                      out: Any = None) -> Any:
    from geometry_msgs.msg import PoseStamped

    msg = out if out is not None else PoseStamped()
    _set_header(msg, stamp_ns, frame_id)
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = _floats(position)
    q.x, q.y, q.z, q.w = _floats(quat_xyzw)
    return msg


def make_vector3_stamped(stamp_ns: int, frame_id: str, vector: Floats, out: Any = None) -> Any:
    from geometry_msgs.msg import Vector3Stamped

    msg = out if out is not None else Vector3Stamped()
    _set_header(msg, stamp_ns, frame_id)
    msg.vector.x, msg.vector.y, msg.vector.z = _floats(vector)
    return msg


def make_joint_state(stamp_ns: int, names: Sequence[str], position: Floats,
                     velocity: Floats | None = None, effort: Floats | None = None,
                     frame_id: str = "", out: Any = None) -> Any:
    from sensor_msgs.msg import JointState

    msg = out if out is not None else JointState()
    _set_header(msg, stamp_ns, frame_id)
    names = list(names)
    if msg.name != names:
        msg.name = names
    msg.position = _floats(position)
    msg.velocity = _floats(velocity) if velocity is not None else []
    msg.effort = _floats(effort) if effort is not None else []
    return msg


def make_clock(stamp_ns: int, out: Any = None) -> Any:
    from rosgraph_msgs.msg import Clock

    msg = out if out is not None else Clock()
    _set_stamp(msg.clock, stamp_ns)
    return msg
