# Task spec: robosuite PickPlaceCan (Panda, OSC_POSE), 23-D observation = robomimic low-dim
# [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object] (object in robosuite 1.5's order; robomimic's
# files: see `robomimic` below). Schema: docs/task_spec.md.
schema_version: 1
name: can
description: Pick the can and place it in its bin (robosuite PickPlaceCan, Panda, OSC_POSE delta commands).
env:
  suite: robosuite
  name: PickPlaceCan
  robot: Panda
  controller: OSC_POSE
  reward_shaping: true          # the sim publishes both sparse and shaped reward; `reward` picks one
control_rate_hz: 20.0
horizon: 400
success_ends_episode: true
alignment:
  stamp: header                 # align on header.stamp (sim time), not on receive time
  tolerance_s: 0.025            # half a control period
  step_source: command          # one transition per command message (lock-step data)

observation:                    # concatenated in this order -> the policy's feature vector
  - name: robot0_eef_pos
    topic: /fdq/eef_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: robot0_eef_quat       # x, y, z, w (robosuite and ROS share this order)
    topic: /fdq/eef_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
  - name: robot0_gripper_qpos
    topic: /fdq/joint_states
    type: sensor_msgs/msg/JointState
    fields: ["position[7]", "position[8]"]
    names: [gripper0_right_finger_joint1, gripper0_right_finger_joint2]
  - name: Can_to_robot0_eef_pos   # robomimic object[7:10]: can position in the end-effector frame
    topic: /fdq/object_in_eef
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: Can_to_robot0_eef_quat  # robomimic object[10:14]: can orientation in the end-effector frame
    topic: /fdq/object_in_eef
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
  - name: Can_pos                 # robomimic object[0:3]
    topic: /fdq/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: Can_quat                # robomimic object[3:7]
    topic: /fdq/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]

command:
  topic: /fdq/command
  type: sensor_msgs/msg/JointState   # named axes, one atomic stamped message per control step
  fields: ["position[0]", "position[1]", "position[2]", "position[3]", "position[4]", "position[5]", "position[6]"]
  names: [dx, dy, dz, dax, day, daz, gripper]
  low: -1.0
  high: 1.0
  safe_command: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

reward:                         # sparse success reward (robomimic); shaped: field "position[1]", name shaped_reward
  source: topic
  topic: /fdq/task_state
  type: sensor_msgs/msg/JointState
  field: position[0]
  name: reward
success:
  topic: /fdq/task_state
  type: sensor_msgs/msg/JointState
  field: position[2]
  name: success
episode:                        # episode index; the converter splits where it changes
  topic: /fdq/task_state
  type: sensor_msgs/msg/JointState
  field: position[3]
  name: episode
signals:
  shaped_reward: {topic: /fdq/task_state, type: sensor_msgs/msg/JointState, field: "position[1]", name: shaped_reward}
  step: {topic: /fdq/task_state, type: sensor_msgs/msg/JointState, field: "position[4]", name: step}
  terminated: {topic: /fdq/task_state, type: sensor_msgs/msg/JointState, field: "position[5]", name: terminated}
  truncated: {topic: /fdq/task_state, type: sensor_msgs/msg/JointState, field: "position[6]", name: truncated}
extra_topics:
  - {topic: /clock, type: rosgraph_msgs/msg/Clock}

# robomimic's low-dim keys -> this observation's features (fdq-train on a robomimic file). Each key's
# width is split into the features listed, in that order, and placed where the spec puts them.
# robomimic's Can files were made with robosuite <= 1.4, whose PickPlace object-state is pos, quat,
# to_eef_pos, to_eef_quat; robosuite 1.5 (this spec's order, the sim's) puts the eef-relative pair first.
robomimic:
  robot0_eef_pos: [robot0_eef_pos]
  robot0_eef_quat: [robot0_eef_quat]
  robot0_gripper_qpos: [robot0_gripper_qpos]
  object: [Can_pos, Can_quat, Can_to_robot0_eef_pos, Can_to_robot0_eef_quat]
