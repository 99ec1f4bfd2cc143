# The sim arm, the policy node and the recorder in one process, without launch:
#   python -m fdq_ros.nodes.bringup sim_arm policy recorder --ros-args --params-file config/bringup.yaml
# (or `ros2 run fdq_ros bringup ...` after colcon build). Each section is one node's parameters; `/**`
# is shared. Set `policy` to an exported policy.pt2 first. Relative paths are taken from the working
# directory. Every parameter: docs/data_collection.md (sim arm, recorder), docs/policy_and_evaluation.md.
/**:
  ros__parameters:
    task: lift
sim_arm:
  ros__parameters:
    mode: lockstep
    seed: 1000                # other episodes than the data's (fdq-collect seeds 1, 2)
    max_episodes: 5           # then the whole bring-up ends (the recorder closes its bag)
policy:
  ros__parameters:
    policy: runs/main/pretrained/train/policy.pt2
    mode: lockstep
recorder:
  ros__parameters:
    out: bags/bringup_run
