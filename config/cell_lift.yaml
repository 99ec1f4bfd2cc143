# Task spec: robosuite Lift (Panda, OSC_POSE) as a real cell logs it: the sim arm's cell profile
# (fdq_ros/nodes/sim_cell.py). The same 19-D observation as config/lift.yaml, read from a cell's
# interfaces: a 100 Hz driver (/joint_states and its end-effector pose), a 15 Hz object tracker 40 ms
# late with dropped frames, a one-shot success flag, the arm and the gripper commanded on topics of
# their own (a servo TwistStamped, an unstamped Float64), one bag per episode. Schema: docs/task_spec.md.
# The eef pose is the driver's PoseStamped (as franka_robot_state_broadcaster's current_pose), not /tf:
# tf2_msgs is not installable for rclpy from pip, so no node here can publish or subscribe /tf.
schema_version: 1
name: cell_lift
description: Lift the cube above the table, on a cell's interfaces (sim arm, cell profile).
env:
  suite: robosuite
  name: Lift
  robot: Panda
  controller: OSC_POSE
  reward_shaping: true
control_rate_hz: 20.0
horizon: 400
success_ends_episode: true
alignment:
  stamp: header
  tolerance_s: 0.025
  step_source: command
  step_part: arm                                        # the arm's TwistStamped makes the steps
  topics:
    /joint_states: {max_age_s: 0.025}                   # 100 Hz driver
    /franka_robot_state_broadcaster/current_pose: {max_age_s: 0.025}   # 100 Hz, with the joint states
    /tracker/object_pose: {delay_s: 0.04, max_age_s: 0.35}  # 15 Hz, stamped at capture, 40 ms late, 5% dropped
    /gripper/command: {stamp: log, max_age_s: 0.1}      # unstamped: placed at its receive time (sim clock)
    /task/done: {stamp: log}                            # unstamped, once, at the success tick

observation:
  - name: robot0_eef_pos
    topic: /franka_robot_state_broadcaster/current_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: robot0_eef_quat       # x, y, z, w
    topic: /franka_robot_state_broadcaster/current_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
  - name: robot0_gripper_qpos
    topic: /joint_states
    type: sensor_msgs/msg/JointState
    fields: ["position[7]", "position[8]"]
    names: [panda_finger_joint1, panda_finger_joint2]
  - name: cube_pos
    topic: /tracker/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.position.x, pose.position.y, pose.position.z]
  - name: cube_quat
    topic: /tracker/object_pose
    type: geometry_msgs/msg/PoseStamped
    fields: [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
  - name: gripper_to_cube_pos   # derived: cube_pos - robot0_eef_pos, world axes
    difference: [cube_pos, robot0_eef_pos]

command:
  - name: arm                   # MoveIt Servo, unitless: OSC_POSE dx dy dz dax day daz
    topic: /servo_node/delta_twist_cmds
    type: geometry_msgs/msg/TwistStamped
    fields: [twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z]
    axes: [dx, dy, dz, dax, day, daz]
    low: -1.0
    high: 1.0
  - name: gripper               # -1 open, +1 close
    topic: /gripper/command
    type: std_msgs/msg/Float64
    fields: [data]
    low: -1.0
    high: 1.0

reward: {source: success}
success: {topic: /task/done, type: std_msgs/msg/Bool, field: data}
episode: {source: bag}
# No robomimic block: a robomimic Lift file is read onto config/lift.yaml (the spec of the env it names).
