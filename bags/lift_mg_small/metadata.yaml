rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    fdq.collect: '{"task": "lift", "seed": 0, "levels": [2.0, 1.0, 0.6, 0.3, 0.1],
      "episodes_per_level": 8, "epsilon": 0.0, "horizon": 400}'
    fdq.episodes: '[{"episode": 0, "success": false, "steps": 400, "return": 0.0,
      "level": 0, "sigma": 2.0, "epsilon": 0.0, "seed": 0}, {"episode": 1, "success":
      false, "steps": 400, "return": 0.0, "level": 0, "sigma": 2.0, "epsilon": 0.0,
      "seed": 0}, {"episode": 2, "success": false, "steps": 400, "return": 0.0, "level":
      0, "sigma": 2.0, "epsilon": 0.0, "seed": 0}, {"episode": 3, "success": false,
      "steps": 400, "return": 0.0, "level": 0, "sigma": 2.0, "epsilon": 0.0, "seed":
      0}, {"episode": 4, "success": false, "steps": 400, "return": 0.0, "level": 0,
      "sigma": 2.0, "epsilon": 0.0, "seed": 0}, {"episode": 5, "success": true, "steps":
      100, "return": 1.0, "level": 0, "sigma": 2.0, "epsilon": 0.0, "seed": 0}, {"episode":
      6, "success": false, "steps": 400, "return": 0.0, "level": 0, "sigma": 2.0,
      "epsilon": 0.0, "seed": 0}, {"episode": 7, "success": false, "steps": 400, "return":
      0.0, "level": 0, "sigma": 2.0, "epsilon": 0.0, "seed": 0}, {"episode": 8, "success":
      true, "steps": 311, "return": 1.0, "level": 1, "sigma": 1.0, "epsilon": 0.0,
      "seed": 0}, {"episode": 9, "success": true, "steps": 385, "return": 1.0, "level":
      1, "sigma": 1.0, "epsilon": 0.0, "seed": 0}, {"episode": 10, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 1.0, "epsilon": 0.0, "seed":
      0}, {"episode": 11, "success": true, "steps": 175, "return": 1.0, "level": 1,
      "sigma": 1.0, "epsilon": 0.0, "seed": 0}, {"episode": 12, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 1.0, "epsilon": 0.0, "seed":
      0}, {"episode": 13, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 1.0, "epsilon": 0.0, "seed": 0}, {"episode": 14, "success": false,
      "steps": 400, "return": 0.0, "level": 1, "sigma": 1.0, "epsilon": 0.0, "seed":
      0}, {"episode": 15, "success": false, "steps": 400, "return": 0.0, "level":
      1, "sigma": 1.0, "epsilon": 0.0, "seed": 0}, {"episode": 16, "success": true,
      "steps": 140, "return": 1.0, "level": 2, "sigma": 0.6, "epsilon": 0.0, "seed":
      0}, {"episode": 17, "success": true, "steps": 227, "return": 1.0, "level": 2,
      "sigma": 0.6, "epsilon": 0.0, "seed": 0}, {"episode": 18, "success": false,
      "steps": 400, "return": 0.0, "level": 2, "sigma": 0.6, "epsilon": 0.0, "seed":
      0}, {"episode": 19, "success": false, "steps": 400, "return": 0.0, "level":
      2, "sigma": 0.6, "epsilon": 0.0, "seed": 0}, {"episode": 20, "success": true,
      "steps": 93, "return": 1.0, "level": 2, "sigma": 0.6, "epsilon": 0.0, "seed":
      0}, {"episode": 21, "success": true, "steps": 311, "return": 1.0, "level": 2,
      "sigma": 0.6, "epsilon": 0.0, "seed": 0}, {"episode": 22, "success": true, "steps":
      120, "return": 1.0, "level": 2, "sigma": 0.6, "epsilon": 0.0, "seed": 0}, {"episode":
      23, "success": false, "steps": 400, "return": 0.0, "level": 2, "sigma": 0.6,
      "epsilon": 0.0, "seed": 0}, {"episode": 24, "success": true, "steps": 70, "return":
      1.0, "level": 3, "sigma": 0.3, "epsilon": 0.0, "seed": 0}, {"episode": 25, "success":
      true, "steps": 138, "return": 1.0, "level": 3, "sigma": 0.3, "epsilon": 0.0,
      "seed": 0}, {"episode": 26, "success": true, "steps": 288, "return": 1.0, "level":
      3, "sigma": 0.3, "epsilon": 0.0, "seed": 0}, {"episode": 27, "success": false,
      "steps": 400, "return": 0.0, "level": 3, "sigma": 0.3, "epsilon": 0.0, "seed":
      0}, {"episode": 28, "success": true, "steps": 131, "return": 1.0, "level": 3,
      "sigma": 0.3, "epsilon": 0.0, "seed": 0}, {"episode": 29, "success": true, "steps":
      234, "return": 1.0, "level": 3, "sigma": 0.3, "epsilon": 0.0, "seed": 0}, {"episode":
      30, "success": true, "steps": 69, "return": 1.0, "level": 3, "sigma": 0.3, "epsilon":
      0.0, "seed": 0}, {"episode": 31, "success": true, "steps": 59, "return": 1.0,
      "level": 3, "sigma": 0.3, "epsilon": 0.0, "seed": 0}, {"episode": 32, "success":
      true, "steps": 47, "return": 1.0, "level": 4, "sigma": 0.1, "epsilon": 0.0,
      "seed": 0}, {"episode": 33, "success": true, "steps": 48, "return": 1.0, "level":
      4, "sigma": 0.1, "epsilon": 0.0, "seed": 0}, {"episode": 34, "success": true,
      "steps": 57, "return": 1.0, "level": 4, "sigma": 0.1, "epsilon": 0.0, "seed":
      0}, {"episode": 35, "success": true, "steps": 60, "return": 1.0, "level": 4,
      "sigma": 0.1, "epsilon": 0.0, "seed": 0}, {"episode": 36, "success": true, "steps":
      45, "return": 1.0, "level": 4, "sigma": 0.1, "epsilon": 0.0, "seed": 0}, {"episode":
      37, "success": true, "steps": 49, "return": 1.0, "level": 4, "sigma": 0.1, "epsilon":
      0.0, "seed": 0}, {"episode": 38, "success": true, "steps": 41, "return": 1.0,
      "level": 4, "sigma": 0.1, "epsilon": 0.0, "seed": 0}, {"episode": 39, "success":
      true, "steps": 44, "return": 1.0, "level": 4, "sigma": 0.1, "epsilon": 0.0,
      "seed": 0}]'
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
    nanoseconds: 411378668077
  files:
  - duration:
      nanoseconds: 411378668077
    message_count: 67734
    path: lift_mg_small.mcap
    starting_time:
      nanoseconds_since_epoch: 1797180405266429947
  message_count: 67734
  relative_file_paths:
  - lift_mg_small.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797180405266429947
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 9682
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
  - message_count: 9682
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
  - message_count: 9682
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
  - message_count: 9682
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
  - message_count: 9642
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
  - message_count: 9682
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
  - message_count: 9682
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
