# Parameters of the trainer node. Relative paths (bags, out_dir) are taken from the working directory:
# run it from the repository root, or give absolute paths.
#   ros2 run fdq_ros trainer --ros-args --params-file config/trainer.yaml
# Every parameter is described in docs/data_collection.md (the table of TrainerNodeConfig), and by
# `ros2 param describe /fdq_trainer <name>` while the node runs, on a full ROS 2 install.
fdq_trainer:
  ros__parameters:
    bags: ["bags/lift_mg_a", "bags/lift_mg_b"]   # converted with `task` into out_dir/dataset.hdf5 first
    dataset: ""                     # or: an HDF5 dataset (then `bags` is ignored)
    task: lift
    algo: td3_bc
    pretrain_rate: 0.1
    total_steps: 20000
    batch_size: 256
    seed: 0
    dataset_fraction: 1.0
    out_dir: runs/trainer
    checkpoint_interval: 5000
    log_interval: 500
    eval_interval: 0
    eval_horizon: 0                 # control steps per evaluation episode (0: the spec's horizon)
    eval_workers: 1
    eval_episodes: 10
    eval_seed: 1000
    progress_bar: true
    exit_when_done: true
