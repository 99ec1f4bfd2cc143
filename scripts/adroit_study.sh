#!/usr/bin/env bash
# The Adroit table (results/adroit/README.md): one task's made-here data (scripts/locomotion_data.sh: a
# SAC run on the dense reward, then D4RL-style datasets and the normalised score's references), then
# AWAC, IQL and TD3+BC on its expert and medium-replay datasets, vanilla against pretrained, 3 seeds.
# Resumable: rerun the same command after an interruption.
#
#   scripts/venv.sh scripts/adroit_study.sh pen DATA_DIR [STEPS]
#
# One worker (a 2-core machine runs two commands side by side). STEPS: gradient steps per run (default
# 10000; the paper's Adroit runs: D4RL's 1M). 100 evaluation episodes: pen's returns spread by about
# 1,600 per episode (it is dropped or it is not), so 10 episodes leave about 80 normalised points of noise.
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
task="${1:?usage: adroit_study.sh TASK DATA_DIR [STEPS]}"
data="${2:?usage: adroit_study.sh TASK DATA_DIR [STEPS]}"
steps="${3:-10000}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
"$here/locomotion_data.sh" "$task" "$data" 150000 100000
fdq-study run --task "$task" --algos awac,iql,td3_bc --rates 0,0.1 --fractions 1 --seeds 0,1,2 \
    --steps "$steps" --eval-episodes 100 --eval-interval 5000 --workers 1 \
    --dataset expert="$data/$task/$task-expert.hdf5" --dataset medium-replay="$data/$task/$task-medium-replay.hdf5" \
    --out "$data/${task}_study"
exit
}
