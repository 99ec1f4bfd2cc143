#!/usr/bin/env bash
# The study's mixed-quality ("MG") data for one task, collected through the real sim -> recorder path
# and converted: DATA_DIR/<task>_mg_{a,b} (bags), DATA_DIR/<task>_mg_sparse.hdf5 and
# DATA_DIR/<task>_mg_shaped.hdf5 (the same transitions labelled with the simulator's dense reward).
#
#   scripts/venv.sh scripts/study_data.sh lift /data/fdq 100
#   scripts/venv.sh scripts/study_data.sh lift bags 50 --bags-only   # the default bags (bags/README.md)
#
# --bags-only: collect the two bags and stop (no datasets).
#
# The noise levels are split over two collectors that run side by side (one per core), each on its
# own ROS domain and seed; the same command reproduces identical messages. A finished half is kept
# on a rerun, so an interrupted collection only redoes the half that did not finish.
# The body is one { ...; exit; } block, read whole before it runs: editing this file while it runs
# cannot change what the running command does.
{
set -euo pipefail
task="${1:?usage: study_data.sh TASK DATA_DIR [EPISODES_PER_LEVEL]}"
data="${2:?usage: study_data.sh TASK DATA_DIR [EPISODES_PER_LEVEL]}"
episodes="${3:-100}"
bags_only=0
if [ "${4:-}" = "--bags-only" ]; then bags_only=1; fi
case "$task" in
    lift) halves=("a 1 2.0,0.3,0.1" "b 2 1.0,0.6") ;;
    can) halves=("a 1 1.0,0.6,0.3" "b 2 0.8,0.45,0.1") ;;
    *) echo "study_data.sh: unknown task '$task' (lift or can)" >&2; exit 2 ;;
esac
mkdir -p "$data"
domain=$(( (RANDOM % 50) + 40 ))
pids=()
for half in "${halves[@]}"; do
    read -r name seed levels <<< "$half"
    bag="$data/${task}_mg_$name"
    if [ -f "$data/${task}_mg_$name.json" ]; then
        echo "[study_data] $bag already collected" >&2
        continue
    fi
    rm -rf "$bag"
    ROS_DOMAIN_ID=$(( domain + seed )) fdq-collect --task "$task" --episodes-per-level "$episodes" \
        --levels "$levels" --seed "$seed" --out "$bag" --json "$bag.json.tmp" --quiet \
        > "$data/collect_${task}_$name.log" 2>&1 && mv "$bag.json.tmp" "$bag.json" &
    pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
if [ "$status" != 0 ]; then
    echo "study_data.sh: a collector failed; see $data/collect_${task}_*.log" >&2
    exit 1
fi
if [ "$bags_only" = 1 ]; then exit 0; fi
fdq-convert "$data/${task}_mg_a" "$data/${task}_mg_b" --spec "$task" --out "$data/${task}_mg_sparse.hdf5" \
    --report-json "$data/${task}_mg_sparse.report.json" --no-progress
fdq-convert "$data/${task}_mg_a" "$data/${task}_mg_b" --spec "$task" --reward-signal shaped_reward \
    --out "$data/${task}_mg_shaped.hdf5" --report-json "$data/${task}_mg_shaped.report.json" --no-progress
exit
}
