#!/usr/bin/env bash
# The ExoRL tables (results/exorl/README.md): the exploration datasets (scripts/exorl_data.sh, each made
# once), then the study of each benchmark, all resumable: rerun the same command after an interruption.
#
#   scripts/venv.sh scripts/exorl_study.sh walker DATA_DIR [STEPS]   # TD3 on walker walk, SMM/RND/ICM data,
#                                                                    # 1/10/100% from the front, 3 seeds
#   scripts/venv.sh scripts/exorl_study.sh maze DATA_DIR [STEPS]     # CQL on point-mass maze, DIAYN/Proto data,
#                                                                    # the short goal (top right; GOALS for both), 3 seeds,
#                                                                    # ExoRL's CQL settings (agent/cql.yaml)
#
# One worker per study (the 2-core machines here run two commands side by side). STEPS: gradient steps
# per run (default 30000, evaluated every 10000; ExoRL's own: 500000). At 10000 TD3 had not propagated the
# walker's reward yet: vanilla on RND's data scores 43 at 10k and 101-258 from 15k to 40k (one run,
# results/exorl/README.md). Exploration runs are 100,000 environment steps (ExoRL's: 10M),
# the first 4,000 of them uniformly random seed steps: dropped (--dataset-skip), since they are 4% of these
# runs but 0.04% of ExoRL's, and would make every agent's 1% the same random data.
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
bench="${1:?usage: exorl_study.sh walker|maze DATA_DIR [STEPS]}"
data="${2:?usage: exorl_study.sh walker|maze DATA_DIR [STEPS]}"
steps="${3:-30000}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
common=(--rates 0,0.1 --seeds 0,1,2 --steps "$steps" --eval-episodes 10 --eval-interval 10000 --workers 1
        --dataset-skip 4000)
case "$bench" in
walker)
    "$here/exorl_data.sh" walker_walk "$data" 100000 smm,rnd,icm
    fdq-study run --task walker_walk --algos td3 --fractions 0.01,0.1,1 --fraction-order front "${common[@]}" \
        --dataset smm="$data/explore_walker_walk_smm/replay.hdf5" \
        --dataset rnd="$data/explore_walker_walk_rnd/replay.hdf5" \
        --dataset icm="$data/explore_walker_walk_icm/replay.hdf5" --out "$data/walker_walk_td3_${steps}"
    ;;
maze)
    "$here/exorl_data.sh" point_mass_maze_reach_top_right "$data" 100000 diayn,proto
    # Only the short goal by default: neither 100k-step dataset earns any reward of the long one (reach
    # bottom right: 0 transitions above 0.01 after relabelling; results/exorl/README.md), so its table
    # would measure nothing. Pass GOALS="top_right bottom_right" for data that does.
    for goal in ${GOALS:-top_right}; do
        task="point_mass_maze_reach_$goal"
        fdq-study run --task "$task" --reward-task "$task" --algos cql --fractions 1 "${common[@]}" \
            --set cql_alpha=0.01 --set n_action_samples=3 --set critic_lr=1e-4 --set actor_lr=1e-4 --set tau=0.01 \
            --dataset diayn="$data/explore_point_mass_maze_reach_top_right_diayn/replay.hdf5" \
            --dataset proto="$data/explore_point_mass_maze_reach_top_right_proto/replay.hdf5" --out "$data/maze_${goal}_cql_${steps}"
    done
    ;;
*)
    echo "exorl_study.sh: unknown benchmark '$bench': use walker or maze" >&2
    exit 2
    ;;
esac
exit
}
