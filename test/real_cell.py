"""The cell-shaped task spec and the ground truth its bags are checked against, shared by the converter,
spec and policy-node tests: the spec (CELL_SPEC, cell_spec), what the hold rule must give at each tick
(expected_observations), a stand-in policy that records what the node assembled (RecordingPolicy) and a
replay of a bag's messages to the policy node in live order (replay_to_node); for tf-chain bags, the
composed ground-truth poses per tick (truth_by_tick)."""

from __future__ import annotations

import numpy as np
import robot_bags as rb
import yaml

from fdq_ros.spec.task_spec import parse_task_spec

CELL_SPEC = """
schema_version: 1
name: cell_lift
env: {suite: none, name: CellLift}
control_rate_hz: 20.0
horizon: 80
success_ends_episode: true
alignment:
  stamp: header
  tolerance_s: 0.025
  step_source: command
  topics:
    /joint_states: {max_age_s: 0.06}                    # 2 ms jitter: the previous sample may be held
    /eef_pose: {max_age_s: 0.06}
    /vision/cube_pose: {delay_s: 0.03, max_age_s: 0.25} # 10 Hz, 30 ms late, 3% dropped
    /success: {delay_s: -0.01}                          # unstamped, logged ~3 ms after its tick
observation:
  - {name: eef_pos, topic: /eef_pose, type: geometry_msgs/msg/PoseStamped,
     fields: [pose.position.x, pose.position.y, pose.position.z]}
  - {name: gripper_qpos, topic: /joint_states, type: sensor_msgs/msg/JointState,
     fields: ["position[7]", "position[8]"], names: [panda_finger_joint1, panda_finger_joint2]}
  - {name: cube_pos, topic: /vision/cube_pose, type: geometry_msgs/msg/PoseStamped,
     fields: [pose.position.x, pose.position.y, pose.position.z]}
command:
  topic: /cmd
  type: sensor_msgs/msg/JointState
  fields: ["position[0]", "position[1]", "position[2]", "position[3]", "position[4]", "position[5]", "position[6]"]
  names: [dx, dy, dz, dax, day, daz, gripper]
  low: -1.0
  high: 1.0
reward: {source: success}
success: {topic: /success, type: std_msgs/msg/Bool, field: data}
episode: {topic: /episode, type: std_msgs/msg/UInt32, field: data, held: true}
"""


# (topic, the spec's field paths, the topic's delay): the observation's blocks in order.
BLOCKS = [("/eef_pose", ["pose.position.x", "pose.position.y", "pose.position.z"], 0),
          ("/joint_states", ["position[7]", "position[8]"], 0),
          ("/vision/cube_pose", ["pose.position.x", "pose.position.y", "pose.position.z"], 30_000_000)]


def cell_spec(**episode):
    data = yaml.safe_load(CELL_SPEC)
    if episode:
        data["episode"] = episode
    return parse_task_spec(data, "cell_lift (test)")


def expected_observations(ep: rb.EpisodeTruth) -> np.ndarray:
    """(ticks, 8): what the hold rule must give at each tick, from the messages as written: the latest
    message of each topic with stamp + delay <= tick (a live policy would have had nothing newer)."""
    cols = []
    for topic, paths, delay in BLOCKS:
        held = ep.zoh(topic, lag_ns=-delay)
        cols.append(held[:, [rb.FIELDS[topic].index(p) for p in paths]])
    return np.concatenate(cols, axis=1).astype(np.float32)


class RecordingPolicy:
    """Stands in for a loaded policy: the policy node writes observations into `obs`."""

    path, backend = "stub", "stub"

    def __init__(self, spec):
        self.metadata = {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "feature_names": spec.feature_names}
        self.obs = np.zeros(spec.obs_dim, dtype=np.float32)
        self.action = np.zeros(spec.act_dim)

    def infer(self):
        return self.action


def bag_clock(node):
    """The node's clock set to a bag's time, as `ros2 bag play --clock` with `use_sim_time` does: the
    node judges stamps against its clock, and a bag's stamps are from when it was recorded. Returns
    set(t_ns)."""
    from rclpy.parameter import Parameter
    from rclpy.time import Time

    node.set_parameters([Parameter("use_sim_time", value=True)])
    clock = node.get_clock()
    return lambda t: clock.set_ros_time_override(Time(nanoseconds=int(t), clock_type=clock.clock_type))


def replay_to_node(node, bags, spec, converted: dict) -> int:
    """Deliver the bags' messages to the policy node's subscriptions in the order a live node would
    receive them (each at its stamp + the topic's declared delay; /tf at its transforms' stamp,
    /tf_static latched, there from the start), the node's clock at each arrival time (bag_clock), and
    check, at every converted step, that the node holds exactly the converter's observation. Returns
    the steps checked."""
    from rosbags.highlevel import AnyReader

    deliver = {s.topic_name: s.callback for s in node.subscriptions}
    set_clock = bag_clock(node)
    events = []
    with AnyReader(bags) as reader:
        for conn, log, raw in reader.messages():
            if conn.topic not in deliver and conn.topic != spec.command.topic:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf_static":
                arrives = log
            else:
                st = (msg.transforms[0] if conn.topic == "/tf" else msg).header.stamp
                arrives = st.sec * 1_000_000_000 + st.nanosec + round(spec.timing(conn.topic).delay_s * 1e9)
            events.append((arrives, conn.topic != spec.command.topic, conn.topic, msg))
    events.sort(key=lambda e: (e[0], not e[1]))  # at equal times a message arrives before the step
    checked = 0
    for t, is_obs, topic, msg in events:
        set_clock(max(t, 1))  # (a clock at 0 reads as "not started")
        if is_obs:
            deliver[topic](msg)
        elif t in converted:
            np.testing.assert_array_equal(node.observation(), converted[t])
            checked += 1
    return checked


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of an (x, y, z, w) unit quaternion, written out (independent of scipy)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def truth_by_tick(gt: rb.GroundTruth) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """tick -> (the 8 topic columns of test_real_logs, world hand position, world hand rotation matrix)
    as the hold rule must give them (float64, from the messages as written)."""
    out = {}
    for ep in gt.episodes:
        base = expected_observations(ep)
        tf = ep.zoh("/tf")  # panda_link0 -> panda_hand, (x y z qx qy qz qw)
        for k, t in enumerate(ep.ticks_ns.tolist()):
            out[t] = (base[k], tf[k, :3] + rb.BASE_POS, quat_matrix(tf[k, 3:]))
    return out


def stand_in_for_tf2_msgs(monkeypatch):
    """tf2_msgs is part of every ROS install but not of the pip packages this suite runs on: let the
    node's /tf subscriptions carry an installed type. The test calls their callbacks with the bag's
    own TFMessages, so the node's tf code runs unchanged; only the transport type is stood in."""
    from geometry_msgs.msg import TransformStamped

    from fdq_ros.nodes import policy as policy_module
    from fdq_ros.spec.task_spec import TF_TYPE

    real = policy_module.cv.message_class
    try:
        real(TF_TYPE)
        return  # a ROS install: the real type
    except ValueError:
        pass
    monkeypatch.setattr(policy_module.cv, "message_class", lambda t: TransformStamped if t == TF_TYPE else real(t))
