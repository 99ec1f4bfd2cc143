rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    fdq.collect: '{"task": "lift", "seed": 2, "levels": [1.0, 0.6], "episodes_per_level":
      50, "epsilon": 0.0, "horizon": 400}'
    fdq.episodes: '[{"episode": 0, "success": false, "steps": 400, "return": 0.0,
      "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 1, "success":
      false, "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0,
      "seed": 2}, {"episode": 2, "success": true, "steps": 205, "return": 1.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 3, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 4, "success": false, "steps": 400, "return": 0.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 5, "success": false, "steps":
      400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode":
      6, "success": false, "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0,
      "epsilon": 0.0, "seed": 2}, {"episode": 7, "success": false, "steps": 400, "return":
      0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 8, "success":
      true, "steps": 162, "return": 1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0,
      "seed": 2}, {"episode": 9, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 10, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 11, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 12, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 13, "success": true, "steps": 278, "return": 1.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 14, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 15, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 16, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 17, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 18, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 19, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 20, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 21, "success": true, "steps": 94, "return": 1.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 22, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 23, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 24, "success": true,
      "steps": 297, "return": 1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 25, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 26, "success": true,
      "steps": 252, "return": 1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 27, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 28, "success": true,
      "steps": 241, "return": 1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 29, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 30, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 31, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 32, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 33, "success": true, "steps": 329, "return": 1.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 34, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 35, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 36, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 37, "success": true, "steps": 252, "return": 1.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 38, "success": true, "steps":
      395, "return": 1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode":
      39, "success": false, "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0,
      "epsilon": 0.0, "seed": 2}, {"episode": 40, "success": true, "steps": 71, "return":
      1.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 41, "success":
      false, "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0,
      "seed": 2}, {"episode": 42, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 43, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 44, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 45, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 46, "success": true, "steps": 205, "return": 1.0, "level": 0,
      "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 47, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 48, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 1.0, "epsilon": 0.0, "seed": 2}, {"episode": 49, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 1.0, "epsilon": 0.0, "seed":
      2}, {"episode": 50, "success": true, "steps": 374, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 51, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 52, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 53, "success": true,
      "steps": 136, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 54, "success": true, "steps": 307, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 55, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 56, "success": true, "steps": 349, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 57, "success": true, "steps":
      184, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      58, "success": false, "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 59, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      60, "success": true, "steps": 163, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 61, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      62, "success": true, "steps": 304, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 63, "success": true, "steps": 237, "return":
      1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 64, "success":
      false, "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0,
      "seed": 2}, {"episode": 65, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 66, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 67, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 68, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 69, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 70, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 71, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 72, "success": true,
      "steps": 190, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 73, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 74, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 75, "success": true, "steps": 162, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 76, "success": true, "steps":
      67, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      77, "success": true, "steps": 172, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 78, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      79, "success": true, "steps": 149, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 80, "success": true, "steps": 159, "return":
      1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 81, "success":
      true, "steps": 79, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0,
      "seed": 2}, {"episode": 82, "success": true, "steps": 302, "return": 1.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 83, "success": true,
      "steps": 99, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 84, "success": true, "steps": 220, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 85, "success": true, "steps":
      196, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      86, "success": true, "steps": 290, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 87, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      88, "success": false, "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 89, "success": true, "steps": 260, "return":
      1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 90, "success":
      true, "steps": 271, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0,
      "seed": 2}, {"episode": 91, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 92, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed":
      2}, {"episode": 93, "success": true, "steps": 397, "return": 1.0, "level": 1,
      "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode": 94, "success": true, "steps":
      183, "return": 1.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      95, "success": false, "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 96, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      97, "success": true, "steps": 314, "return": 1.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}, {"episode": 98, "success": false, "steps": 400,
      "return": 0.0, "level": 1, "sigma": 0.6, "epsilon": 0.0, "seed": 2}, {"episode":
      99, "success": false, "steps": 400, "return": 0.0, "level": 1, "sigma": 0.6,
      "epsilon": 0.0, "seed": 2}]'
    fdq.task: lift
    fdq.task_spec: "schema_version: 1\nname: lift\ndescription: Lift the cube above
      the table (robosuite Lift, Panda, OSC_POSE delta\n  commands).\nenv:\n  suite:
      robosuite\n  name: Lift\n  robot: Panda\n  controller: OSC_POSE\n  reward_shaping:
      true\ncontrol_rate_hz: 20.0\nhorizon: 400\nsuccess_ends_episode: true\nalignment:\n\
      \  stamp: header\n  tolerance_s: 0.025\n  step_source: command\nobservation:\n\
      - name: robot0_eef_pos\n  topic: /fdq/eef_pose\n  type: geometry_msgs/msg/PoseStamped\n\
      \  fields:\n  - pose.position.x\n  - pose.position.y\n  - pose.position.z\n\
      - name: robot0_eef_quat\n  topic: /fdq/eef_pose\n  type: geometry_msgs/msg/PoseStamped\n\
      \  fields:\n  - pose.orientation.x\n  - pose.orientation.y\n  - pose.orientation.z\n\
      \  - pose.orientation.w\n- name: robot0_gripper_qpos\n  topic: /fdq/joint_states\n\
      \  type: sensor_msgs/msg/JointState\n  fields:\n  - position[7]\n  - position[8]\n\
      \  names:\n  - gripper0_right_finger_joint1\n  - gripper0_right_finger_joint2\n\
      - name: cube_pos\n  topic: /fdq/object_pose\n  type: geometry_msgs/msg/PoseStamped\n\
      \  fields:\n  - pose.position.x\n  - pose.position.y\n  - pose.position.z\n\
      - name: cube_quat\n  topic: /fdq/object_pose\n  type: geometry_msgs/msg/PoseStamped\n\
      \  fields:\n  - pose.orientation.x\n  - pose.orientation.y\n  - pose.orientation.z\n\
      \  - pose.orientation.w\n- name: gripper_to_cube_pos\n  topic: /fdq/eef_to_object\n\
      \  type: geometry_msgs/msg/Vector3Stamped\n  fields:\n  - vector.x\n  - vector.y\n\
      \  - vector.z\ncommand:\n  topic: /fdq/command\n  type: sensor_msgs/msg/JointState\n\
      \  fields:\n  - position[0]\n  - position[1]\n  - position[2]\n  - position[3]\n\
      \  - position[4]\n  - position[5]\n  - position[6]\n  names:\n  - dx\n  - dy\n\
      \  - dz\n  - dax\n  - day\n  - daz\n  - gripper\n  low: -1.0\n  high: 1.0\n\
      \  safe_command:\n  - 0.0\n  - 0.0\n  - 0.0\n  - 0.0\n  - 0.0\n  - 0.0\n  -
      0.0\nreward:\n  source: topic\n  topic: /fdq/task_state\n  type: sensor_msgs/msg/JointState\n\
      \  field: position[0]\n  name: reward\nsuccess:\n  topic: /fdq/task_state\n\
      \  type: sensor_msgs/msg/JointState\n  field: position[2]\n  name: success\n\
      episode:\n  topic: /fdq/task_state\n  type: sensor_msgs/msg/JointState\n  field:
      position[3]\n  name: episode\nsignals:\n  shaped_reward:\n    topic: /fdq/task_state\n\
      \    type: sensor_msgs/msg/JointState\n    field: position[1]\n    name: shaped_reward\n\
      \  step:\n    topic: /fdq/task_state\n    type: sensor_msgs/msg/JointState\n\
      \    field: position[4]\n    name: step\n  terminated:\n    topic: /fdq/task_state\n\
      \    type: sensor_msgs/msg/JointState\n    field: position[5]\n    name: terminated\n\
      \  truncated:\n    topic: /fdq/task_state\n    type: sensor_msgs/msg/JointState\n\
      \    field: position[6]\n    name: truncated\nextra_topics:\n- topic: /clock\n\
      \  type: rosgraph_msgs/msg/Clock\n"
  duration:
    nanoseconds: 1308961100487
  files:
  - duration:
      nanoseconds: 1308961100487
    message_count: 235415
    path: lift_mg_b.mcap
    starting_time:
      nanoseconds_since_epoch: 1797437307878277212
  message_count: 235415
  relative_file_paths:
  - lift_mg_b.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797437307878277212
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 33645
    topic_metadata:
      name: /fdq/eef_pose
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 33645
    topic_metadata:
      name: /fdq/joint_states
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 33645
    topic_metadata:
      name: /fdq/object_pose
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 33645
    topic_metadata:
      name: /fdq/eef_to_object
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/Vector3Stamped
      type_description_hash: 
        RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
  - message_count: 33545
    topic_metadata:
      name: /fdq/command
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 33645
    topic_metadata:
      name: /fdq/task_state
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 33645
    topic_metadata:
      name: /clock
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1000
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rosgraph_msgs/msg/Clock
      type_description_hash: 
        RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
  version: 9
