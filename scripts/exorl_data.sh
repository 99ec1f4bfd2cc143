#!/usr/bin/env bash
# ExoRL-style exploration datasets (README "formats", fdq_core/algos/explorers.py): for each intrinsic
# reward, a reward-free TD3 run on a DeepMind Control task (DATA_DIR/explore_<task>_<agent>, resumed if
# it was stopped); its replay.hdf5 is the dataset, in collection order, with the task's own reward and
# each step's simulator state (fdq-train --reward-task relabels it for the domain's other tasks).
# Rerun the same command after an interruption; a finished run is left as it is.
#
#   scripts/venv.sh scripts/exorl_data.sh walker_walk /data/fdq 100000 rnd,icm,smm
#   scripts/venv.sh scripts/exorl_data.sh point_mass_maze_reach_top_right /data/fdq 100000 diayn,proto
#
# Each run takes one core (--threads 1), so two agents' runs share a 2-core machine (run two commands).
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
task="${1:?usage: exorl_data.sh TASK DATA_DIR [STEPS] [AGENTS]}"
data="${2:?usage: exorl_data.sh TASK DATA_DIR [STEPS] [AGENTS]}"
steps="${3:-100000}"
agents="${4:-rnd,icm,smm}"
mkdir -p "$data"
for agent in ${agents//,/ }; do
    fdq-train-online --env "$task" --algo td3 --intrinsic "$agent" --steps "$steps" --start-steps 4000 \
        --eval-interval 10000 --eval-episodes 5 --checkpoint-interval 10000 --threads 1 --no-progress \
        --out "$data/explore_${task}_${agent}"
done
exit
}
