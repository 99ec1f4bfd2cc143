#!/usr/bin/env bash
# The D4RL-style datasets of one locomotion task (docs/locomotion.md): the expert SAC run
# (DATA_DIR/expert_<task>, resumed if it was stopped), then DATA_DIR/<task>/<task>-<kind>.hdf5 and
# recipe.json from it (skipped once recipe.json exists). Rerun the same command after an interruption.
#
#   scripts/venv.sh scripts/locomotion_data.sh hopper /data/fdq 150000 100000
#
# The run takes one core (--threads 1), so two tasks' runs share a 2-core machine.
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
task="${1:?usage: locomotion_data.sh TASK DATA_DIR [SAC_STEPS] [DATASET_SIZE]}"
data="${2:?usage: locomotion_data.sh TASK DATA_DIR [SAC_STEPS] [DATASET_SIZE]}"
steps="${3:-150000}"
size="${4:-100000}"
mkdir -p "$data"
fdq-train-online --env "$task" --algo sac --steps "$steps" --start-steps 5000 --eval-interval 5000 \
    --eval-episodes 10 --checkpoint-interval 5000 --threads 1 --no-progress --out "$data/expert_$task"
if [ ! -f "$data/$task/recipe.json" ]; then
    fdq-d4rl-data --run "$data/expert_$task" --out "$data/$task" --size "$size"
fi
exit
}
